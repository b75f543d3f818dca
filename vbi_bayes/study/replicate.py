"""One replicate of a noise study: simulate, point estimate, posterior summary per likelihood.

`posterior_summary` is the one place that calls a posterior engine; when the engine registry
(`vbi_bayes.inference.engines.ENGINES`) has its engines, it is the only function to switch.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from ..config import Model
from ..errors import ConvergenceError, VBIError
from ..identify.fit import fit
from ..identify.inverse import InverseProblem, Measurement
from ..inference.calibration import _weighted_quantiles, grid_intervals
from ..inference.posterior import (
    InferenceSettings,
    build_posterior,
    sample_posterior,
    sampler_settings,
)
from ..io import atomic_path
from ..physics.vehicle import build_vehicle
from ..simulate import simulate
from .design import QUANTILES, StudyDesign, level_key, replicate_seeds
from .modes import marginal_modes

#: Per-parameter entries of a posterior summary, besides "quantiles".
SUMMARY_KEYS = ("mean", "median", "sd", "covers_50", "covers_90", "truth_cdf", "n_modes",
                "mass_outside_main")  # fmt: skip

__all__ = ["point_estimate", "posterior_summary", "run_replicate", "weighted_summary"]


def weighted_summary(
    values: np.ndarray,
    weights: np.ndarray,
    truth: np.ndarray,
    resolution: np.ndarray | None = None,
) -> dict[str, Any]:
    """Mean, median, sd, QUANTILES, 50 / 90 % coverage, the posterior CDF at the truth and the
    modes of a weighted sample `values` (n, d) (equal weights for draws); lists per parameter.
    resolution: a grid's cell extent per parameter (for the mode count)."""
    w = np.asarray(weights, dtype=float)
    w = w / w.sum()
    mean = w @ values
    sd = np.sqrt(w @ (values - mean) ** 2)
    q = np.array([_weighted_quantiles(values[:, i], w, QUANTILES) for i in range(values.shape[1])])
    q05, q25, q50, q75, q95 = (q[:, QUANTILES.index(p)] for p in QUANTILES)
    # Posterior mass below the truth (ties count half): uniform over replicates when calibrated.
    below = w @ (values < truth) + 0.5 * (w @ (values == truth))
    n_modes, outside = marginal_modes(values, w, resolution)
    return {
        "mean": mean.tolist(),
        "median": q50.tolist(),
        "sd": sd.tolist(),
        "quantiles": q.tolist(),
        "covers_50": ((q25 <= truth) & (truth <= q75)).astype(float).tolist(),
        "covers_90": ((q05 <= truth) & (truth <= q95)).astype(float).tolist(),
        "truth_cdf": below.tolist(),
        "n_modes": n_modes.tolist(),
        "mass_outside_main": outside.tolist(),
    }


class _Counted:
    """A likelihood that counts the parameter sets it evaluates."""

    def __init__(self, likelihood) -> None:
        self._likelihood = likelihood
        self.evaluations = 0

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        self.evaluations += len(theta)
        return self._likelihood(theta)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._likelihood, name)


#: Share of the posterior mass that the prior-box grid finds away from the rotated grid of
#: the main mode, above which the verdict says so (the mode count sees it either way).
OUTSIDE_TOLERANCE = 1e-3


def _cell_edges(grids: list[np.ndarray]) -> np.ndarray:
    """(d, d): column k is the step between neighbouring grid points along grid axis k."""
    d = len(grids)
    first = (0,) * d
    steps = [tuple(1 if j == k else 0 for j in range(d)) for k in range(d)]
    return np.array([[g[s] - g[first] for s in steps] for g in grids])


def _box_grid(post, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """log posterior on an axis-aligned grid of n points per axis over the (bounded) prior
    box: points, log densities, cell size per parameter."""
    lo, hi = post.priors.support
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ConvergenceError("grid posterior: needs bounded priors (the prior-box grid)")
    axes = [np.linspace(a, b, n) for a, b in zip(lo, hi, strict=True)]
    X = np.stack([m.ravel() for m in np.meshgrid(*axes, indexing="ij")], axis=-1)
    logp = np.concatenate([post.log_posterior(X[i : i + 4096]) for i in range(0, len(X), 4096)])
    return X, logp, (hi - lo) / (n - 1)


def _grid_posterior(post, seed: int, grid_points: int, keep: Path | None):
    """The exact posterior on two grids: the rotated grid of `inference.calibration` around
    the main mode (fine, follows the ridge), and a coarse axis-aligned grid over the prior box
    (as many points per axis) for what lies away from it (other modes; one narrower than a
    box cell is weighted only roughly). Where the rotated grid is undefined (the mode on a
    prior bound) a finer box grid alone is used."""
    counted = _Counted(post.likelihood)
    post = dataclasses.replace(post, likelihood=counted)
    # A global search first: the iid posterior peaks far from the truth.
    start = post.fit(seed=seed, maxiter=30)
    try:
        grid = grid_intervals(post, start, prob=0.9, n=grid_points)
    except ConvergenceError:
        grid = None
    if grid is None:
        values, log_w, resolution = _box_grid(post, 2 * grid_points + 1)
        verdict = "prior-box grid (mode on a prior bound)"
    else:
        # A check, as coarse as the rotated grid: does mass lie away from the main mode?
        box, box_logp, box_cell = _box_grid(post, grid_points)
        rotated = np.stack([g.ravel() for g in grid.grids], axis=-1)
        edges = _cell_edges(grid.grids)
        with np.errstate(divide="ignore"):  # zero density outside the prior
            log_rot = np.log(grid.density.ravel()) + post.log_posterior(grid.mode[None, :])[0]
        # Box points inside the rotated lattice are represented by its finer cells.
        t = np.linalg.solve(edges, (box - rotated[0]).T).T
        away = ~np.all((t >= -0.5) & (t <= grid_points - 0.5), axis=1)
        values = np.concatenate([rotated, box[away]])
        log_w = np.concatenate([log_rot + np.log(abs(np.linalg.det(edges))),
                                box_logp[away] + np.log(np.prod(box_cell))])  # fmt: skip
        w = np.exp(log_w - np.max(log_w))
        outside = float(w[rotated.shape[0] :].sum() / w.sum())
        resolution = np.abs(edges).sum(axis=1)
        verdict = "exact grid (mass captured)"
        if outside > OUTSIDE_TOLERANCE:
            resolution = np.maximum(resolution, box_cell)
            verdict = f"grid + prior box ({outside:.1%} of the mass away from the main mode)"
    weights = np.exp(log_w - np.max(log_w))
    if keep is not None:
        points = xr.Dataset(
            {name: ("point", values[:, i]) for i, name in enumerate(post.names)}
            | {"weight": ("point", weights / weights.sum())},
            attrs={"engine": "grid", "likelihood": post.likelihood.describe()},
        )
        with atomic_path(keep) as tmp:
            points.to_netcdf(tmp, engine="h5netcdf")
    return values, weights, resolution, verdict, counted.evaluations


def _emcee_posterior(post, model: Model, seed: int, sampler: Mapping[str, Any], keep: Path | None):
    from ..inference.result import save_posterior

    settings = sampler_settings(post.settings, seed=seed, progress=False, **dict(sampler))
    tree = sample_posterior(post, settings, model=model)
    draws = np.stack([tree["posterior"][name].values.reshape(-1) for name in post.names], axis=-1)
    verdict = "converged" if int(tree.attrs["converged"]) else "not converged"
    if keep is not None:
        save_posterior(tree, keep)
    return draws, np.ones(draws.shape[0]), None, verdict, int(tree.attrs["evaluations"])


def posterior_summary(
    ds: xr.Dataset,
    model: Model,
    settings: InferenceSettings,
    engine: str,
    *,
    seed: int = 0,
    sampler: Mapping[str, Any] | None = None,
    grid_points: int = 41,
    keep: Path | None = None,
) -> dict[str, Any]:
    """The posterior of `settings` on one dataset, summarised (see `weighted_summary`), with
    its verdict, wall time and likelihood evaluations.

    engine: "grid" (the exact posterior on a rotated grid, `inference.calibration`) or "emcee"
    (`inference.posterior.sample_posterior`; `sampler`: SamplerSettings overrides). keep: a
    file for the draws (emcee: the posterior DataTree) or grid points and weights (grid).
    """
    start = time.perf_counter()
    post = build_posterior(ds, model, settings)
    # Overflow in the grid's finite differences far from the mode is expected at high noise;
    # what matters (a failed grid) is in the verdict.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        if engine == "grid":
            result = _grid_posterior(post, seed, grid_points, keep)
        else:
            result = _emcee_posterior(post, model, seed, sampler or {}, keep)
    values, weights, resolution, verdict, evaluations = result
    truth = np.array([post.truths.get(n, 1.0) for n in post.names])
    out = weighted_summary(values, weights, truth, resolution)
    out.update(verdict=verdict, evaluations=int(evaluations),
               wall_s=time.perf_counter() - start)  # fmt: skip
    return out


def failed_summary(n_free: int, verdict: str) -> dict[str, Any]:
    """The summary of a posterior that could not be computed: NaN, with the reason."""
    nan = [float("nan")] * n_free
    out: dict[str, Any] = {k: list(nan) for k in SUMMARY_KEYS}
    out["quantiles"] = [[float("nan")] * len(QUANTILES) for _ in range(n_free)]
    out.update(verdict=" ".join(verdict.split()), evaluations=0, wall_s=float("nan"))
    return out


def point_estimate(ds: xr.Dataset, model: Model, free, method: str, seed: int) -> dict[str, Any]:
    """The paper's estimate: the minimum of J over the default bounds, by `identify.fit`."""
    start = time.perf_counter()
    measurement = Measurement.from_dataset(ds, build_vehicle(model.vehicle).dof_names)
    problem = InverseProblem(measurement, model, tuple(free))
    res = fit(problem, tuple(free), method=method, seed=seed)
    return {
        "estimate": res.estimate.tolist(),
        "objective": float(res.objective),
        "evaluations": int(res.evaluations),
        "converged": float(res.converged),
        "wall_s": time.perf_counter() - start,
    }


def replicate_name(level: float, replicate: int) -> str:
    """The file stem of one replicate: noise level key (1e-6 %) and replicate number."""
    return f"L{level_key(level):09d}_R{replicate:05d}"


def run_replicate(
    design: StudyDesign, level: float, replicate: int, keep_posteriors: Path | None = None
) -> dict[str, Any]:
    """Simulate replicate `replicate` at noise level `level` (percent) and analyse it."""
    start = time.perf_counter()
    seeds = replicate_seeds(design.seed, level, replicate)
    model = design.replicate_model(level, replicate)
    ds = simulate(model, warn=False).to_dataset()
    sampler = design.sampler_overrides()
    posteriors = {}
    for lik in design.likelihoods:
        keep = None
        if keep_posteriors is not None:
            keep = Path(keep_posteriors) / f"{replicate_name(level, replicate)}_{lik}.nc"
        try:
            posteriors[lik] = posterior_summary(
                ds, model, design.settings_for(lik), design.engine, seed=seeds.sampler,
                sampler=sampler, grid_points=design.grid_points, keep=keep,
            )  # fmt: skip
        except (VBIError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            # One failed posterior (e.g. no finite mode at zero noise) must not stop a study
            # of thousands: it is recorded, with NaN summaries, and the report counts it.
            posteriors[lik] = failed_summary(len(design.free), f"failed: {exc}")
    point = point_estimate(ds, model, design.free, design.fit_method, seeds.sampler)
    return {
        "level": float(level),
        "replicate": int(replicate),
        "seeds": seeds.to_dict(),
        "noise_amplitude": float(ds.attrs.get("noise_amplitude", 0.0)),
        "point": point,
        "posterior": posteriors,
        "wall_s": time.perf_counter() - start,
    }
