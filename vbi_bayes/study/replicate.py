"""One replicate of a noise study: simulate, point estimate, posterior summary per likelihood.

`posterior_summary` is the one place that calls a sampler: `sample_posterior`, the
sampler layer behind `vbi-bayes sample`, so a study's posterior is what `sample` computes.

The rank statistic of simulation-based calibration (Talts et al. 2018; `rank_statistic`): the
number of L roughly independent posterior draws below the truth, 0..L, uniform over replicates
whose truths are drawn from the prior when the posterior is calibrated. The L draws
(`RANK_DRAWS`) are spread evenly over the tree's draws after thinning each chain by its
autocorrelation time (the grid sampler's draws are independent already: no thinning).
"""

from __future__ import annotations

import dataclasses
import json
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from vbi_bayes.config import Model
from vbi_bayes.errors import VBIError
from vbi_bayes.identify.fit import fit
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.physics.vehicle import build_vehicle
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.calibration import weighted_quantiles
from vbi_bayes.posterior.run import sample_posterior
from vbi_bayes.posterior.settings import InferenceSettings, sampler_settings
from vbi_bayes.posterior.tree import MISSED_MODE_SHARE
from vbi_bayes.samplers.modes import Mode, assign, mode_masses, modes_dataset
from vbi_bayes.simulation import simulate
from vbi_bayes.study.design import QUANTILES, StudyDesign, level_key, replicate_seeds

#: Per-parameter entries of a posterior summary, besides "quantiles".
SUMMARY_KEYS = ("mean", "median", "sd", "covers_50", "covers_90", "truth_cdf", "n_modes",
                "mass_outside_main")  # fmt: skip

#: Per-parameter entries of a summary added later (absent from older studies' parts: NaN).
RANK_KEYS = ("rank",)
#: Thinned posterior draws the truth is ranked among (L): ranks 0..L, L + 1 values.
RANK_DRAWS = 99

__all__ = ["RANK_DRAWS", "point_estimate", "posterior_summary", "rank_statistic",
           "run_replicate", "weighted_summary"]  # fmt: skip


def rank_statistic(
    draws: np.ndarray, truth: np.ndarray, n_draws: int = RANK_DRAWS, stride: int = 1
) -> tuple[np.ndarray, int]:
    """(rank per parameter, L): how many of L thinned draws lie below the truth (0..L).

    draws: (chain, draw, parameter); stride: keep every stride-th draw of each chain (about
    the autocorrelation time, so the kept draws are roughly independent); of those, L =
    min(n_draws, kept) are taken evenly spread, step-major (the chains' draws at one step side
    by side)."""
    draws = np.asarray(draws, dtype=float)
    kept = draws[:, :: max(int(stride), 1)].transpose(1, 0, 2).reshape(-1, draws.shape[-1])
    n = min(int(n_draws), len(kept))
    picks = kept[np.unique(np.linspace(0, len(kept) - 1, n).round().astype(int))]
    return np.sum(picks < np.asarray(truth, dtype=float), axis=0), len(picks)


def _thinning(tree: xr.DataTree) -> int:
    """Stride of the tree's stored draws that is about one autocorrelation time (the longest
    of the parameters'; 1 where the tree has none: independent draws, e.g. the grid's)."""
    tau = json.loads(str(tree.attrs.get("tau", "{}")) or "{}")
    values = [float(v) for v in tau.values() if v is not None and np.isfinite(float(v))]
    if not values:
        return 1
    thin = max(int(json.loads(str(tree.attrs.get("thin", 1)))), 1)  # draws stored thinned so
    return max(int(np.ceil(max(values) / thin)), 1)


def weighted_summary(values: np.ndarray, weights: np.ndarray, truth: np.ndarray) -> dict[str, Any]:
    """Mean, median, sd, QUANTILES, 50 / 90 % coverage and the posterior CDF at the truth of a
    weighted sample `values` (n, d) (equal weights for draws); lists per parameter."""
    w = np.asarray(weights, dtype=float)
    w = w / w.sum()
    mean = w @ values
    sd = np.sqrt(w @ (values - mean) ** 2)
    q = np.array([weighted_quantiles(values[:, i], w, QUANTILES) for i in range(values.shape[1])])
    q05, q25, q50, q75, q95 = (q[:, QUANTILES.index(p)] for p in QUANTILES)
    # Posterior mass below the truth (ties count half): uniform over replicates when calibrated.
    below = np.clip(w @ (values < truth) + 0.5 * (w @ (values == truth)), 0.0, 1.0)  # round-off
    return {
        "mean": mean.tolist(),
        "median": q50.tolist(),
        "sd": sd.tolist(),
        "quantiles": q.tolist(),
        "covers_50": ((q25 <= truth) & (truth <= q75)).astype(float).tolist(),
        "covers_90": ((q05 <= truth) & (truth <= q95)).astype(float).tolist(),
        "truth_cdf": below.tolist(),
    }


def _mode_summary(modes: xr.Dataset | None, n_free: int) -> tuple[np.ndarray, np.ndarray]:
    """(number of modes, mass outside the main one) from the tree's `modes` table: the modes
    holding at least MISSED_MODE_SHARE of the draws, and one minus the largest row's mass
    (`other` included). The modes are joint, so every parameter gets the same numbers."""
    if modes is None or modes.sizes["mode"] < 2:
        return np.ones(n_free), np.zeros(n_free)
    mass = modes["mass"].values
    held = max(int(np.sum(mass[:-1] >= MISSED_MODE_SHARE)), 1)
    outside = float(max(0.0, 1.0 - mass.max()))
    return np.full(n_free, float(held)), np.full(n_free, outside)


def _modes_table(tree: xr.DataTree, names) -> xr.Dataset | None:
    """The tree's `modes` table; for the grid sampler, the modes the grid itself found (its
    `modes_found`, which the tree tabulates too) with their masses from the weighted grid
    points rather than from the equally weighted draws (no Monte Carlo error)."""
    if "modes_found" in tree.attrs and "weighted" in tree.children:
        found = [Mode.from_json(m) for m in json.loads(tree.attrs["modes_found"])]
        w = tree["weighted"]
        x = np.stack([w[name].values for name in names], -1)
        mass = mode_masses(assign(x, found), len(found), w["weight"].values)
        return modes_dataset(names, found, mass, np.zeros_like(mass))
    return tree["modes"].to_dataset() if "modes" in tree.children else None


def _verdict(tree: xr.DataTree) -> str:
    """ "converged", or "not converged" with the failed checks of the tree."""
    if int(tree.attrs["converged"]):
        return "converged"
    failed = [k for k, ok in json.loads(tree.attrs.get("checks", "{}")).items() if not ok]
    return "not converged" + (f" ({', '.join(failed)})" if failed else "")


def posterior_summary(
    ds: xr.Dataset | list[xr.Dataset],
    model: Model | list[Model],
    settings: InferenceSettings,
    sampler: str,
    *,
    seed: int = 0,
    run_options: Mapping[str, Any] | None = None,
    grid_points: int | None = None,
    keep: Path | None = None,
    truth: np.ndarray | None = None,
) -> dict[str, Any]:
    """The posterior of `settings` on one dataset (or several passes, a model each),
    summarised (see `weighted_summary`), with
    the rank of the truth (`rank_statistic`), its verdict, wall time and likelihood evaluations.

    sampler: any sampler `vbi-bayes sample` accepts (auto, emcee, pt, dynesty, grid), run by
    `posterior.run.sample_posterior` with the settings `sample` uses (`run_options`:
    SamplerSettings overrides; grid_points: the grid sampler's coarse points per axis, else
    `[inference.grid]`). The summary is of the tree's equally weighted draws, the modes of
    its `modes` table, the verdict of its checks. keep: a file for the posterior DataTree.
    truth: the true parameter set (default: the one the simulated dataset records).
    """
    from vbi_bayes.posterior.files import save_posterior

    start = time.perf_counter()
    if grid_points is not None:
        grid = {**settings.sampler_options.get("grid", {}),
                "coarse_1d": int(grid_points), "coarse_2d": int(grid_points)}  # fmt: skip
        settings = dataclasses.replace(
            settings, sampler_options={**settings.sampler_options, "grid": grid}
        )
    post = build_posterior(ds, model, settings)
    run = sampler_settings(post.settings, seed=seed, progress=False, **dict(run_options or {}))
    # Overflow in finite differences far from the mode is expected at high noise; what
    # matters (a failed posterior) is in the verdict.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        tree = sample_posterior(post, run, model=post.models[0] if post.models else model,
                                sampler=sampler)  # fmt: skip
    if keep is not None:
        save_posterior(tree, keep)
    chains = np.stack([tree["posterior"][name].values for name in post.names], -1)
    draws = chains.reshape(-1, len(post.names))
    if truth is None:
        truth = np.array([post.truths.get(n, 1.0) for n in post.names])
    truth = np.asarray(truth, dtype=float)
    out = weighted_summary(draws, np.ones(len(draws)), truth)
    rank, n_rank = rank_statistic(chains.reshape(-1, *chains.shape[-2:]), truth,
                                  stride=_thinning(tree))  # fmt: skip
    out.update(rank=rank.astype(float).tolist(), rank_draws=n_rank)
    modes = _modes_table(tree, post.names)
    n_modes, outside = _mode_summary(modes, len(post.names))
    out.update(n_modes=n_modes.tolist(), mass_outside_main=outside.tolist(),
               verdict=_verdict(tree), evaluations=int(tree.attrs["evaluations"]),
               wall_s=time.perf_counter() - start)  # fmt: skip
    # The verdict on the model (posterior.model_checks): 1 adequate, 0 misfit, NaN unchecked.
    out["model_adequate"] = float(tree.attrs.get("model_adequate", np.nan))
    return out


def failed_summary(n_free: int, verdict: str) -> dict[str, Any]:
    """The summary of a posterior that could not be computed: NaN, with the reason."""
    nan = [float("nan")] * n_free
    out: dict[str, Any] = {k: list(nan) for k in SUMMARY_KEYS}
    out["quantiles"] = [[float("nan")] * len(QUANTILES) for _ in range(n_free)]
    out.update({k: list(nan) for k in RANK_KEYS}, rank_draws=0)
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
    truth = design.true_parameters(level, replicate)
    # One pass, or a campaign: the passes of the data at the truth, their models for the
    # identification at the nominal values (the same speeds and seeds).
    datasets = [
        simulate(m, warn=False).to_dataset()
        for m in design.pass_models(design.data_model(model, truth), seeds.noise)
    ]
    models = design.pass_models(model, seeds.noise)
    ds, data, models_arg = datasets[0], datasets, models
    if design.passes == 1:
        data, models_arg = ds, model
    # The truth the record states (a --data-set of a free parameter moves it), or the exact
    # draw (the record's is its ratio, to round-off): the coverage is against the truth the
    # part file records.
    sampler = design.sampler_overrides()
    posteriors = {}
    for lik in design.likelihoods:
        keep = None
        if keep_posteriors is not None:
            keep = Path(keep_posteriors) / f"{replicate_name(level, replicate)}_{lik}.nc"
        try:
            posteriors[lik] = posterior_summary(
                data, models_arg, design.settings_for(lik), design.sampler, seed=seeds.sampler,
                run_options=sampler, grid_points=design.grid_points, keep=keep, truth=truth,
            )  # fmt: skip
        except (VBIError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            # One failed posterior (e.g. no finite mode at zero noise) must not stop a study
            # of thousands: it is recorded, with NaN summaries, and the report counts it.
            posteriors[lik] = failed_summary(len(design.free), f"failed: {exc}")
    point = point_estimate(ds, models[0], design.free, design.fit_method, seeds.sampler)
    return {
        "level": float(level),
        "replicate": int(replicate),
        "seeds": seeds.to_dict(),
        "truth": truth.tolist(),
        **({"passes": design.passes} if design.passes > 1 else {}),
        "noise_amplitude": float(ds.attrs.get("noise_amplitude", 0.0)),
        "point": point,
        "posterior": posteriors,
        "wall_s": time.perf_counter() - start,
    }
