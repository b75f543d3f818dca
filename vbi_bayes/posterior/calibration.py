"""Calibration of credible intervals by repeated simulation.

For each replicate a new road and a new noise realisation are simulated, the exact posterior
of the free parameters is computed on an adaptive grid, and we record whether its central
credible interval covers the truth (1.0). A calibrated likelihood covers it in about the
nominal fraction of replicates.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vbi_bayes.config import Model, model_to_dict, parse_model
from vbi_bayes.errors import ConvergenceError
from vbi_bayes.posterior.build import PosteriorProblem, build_posterior
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.samplers.laplace import laplace_fit, rotated_grid
from vbi_bayes.simulation import simulate

#: Posterior density at the grid edge, relative to its peak, above which the grid is widened.
EDGE_TOLERANCE = 1e-6


@dataclass(frozen=True)
class GridSummary:
    """Central credible intervals from an exact grid posterior."""

    names: tuple[str, ...]
    mode: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    density: np.ndarray  # unnormalised, on the rotated grid
    grids: list[np.ndarray]  # parameter values at each grid point

    def covers(self, truth: Sequence[float]) -> np.ndarray:
        truth = np.asarray(truth, dtype=float)
        return (self.lower <= truth) & (truth <= self.upper)


def weighted_quantiles(values: np.ndarray, weights: np.ndarray, q: Sequence[float]):
    """Quantiles ``q`` of ``values`` weighted by ``weights`` (each point at the middle of its
    weight in the cumulative sum; linear in between)."""
    order = np.argsort(values)
    cdf = np.cumsum(weights[order])
    cdf = (cdf - 0.5 * weights[order]) / cdf[-1]
    return np.interp(q, cdf, values[order])


def grid_intervals(
    post: PosteriorProblem,
    start: Sequence[float],
    prob: float = 0.9,
    n: int = 61,
    half_width: float = 6.0,
    max_rounds: int = 5,
) -> GridSummary:
    """Credible intervals from the exact posterior on a grid around its mode.

    The grid follows the posterior's principal axes (eigenvectors of the Hessian of -log p
    at the mode, in units of the Laplace standard deviations), so that narrow ridges, such as
    EI/rhoA = const, are resolved; the map is linear, so no Jacobian enters. The box grows
    until the density on its faces is below EDGE_TOLERANCE of the peak (points outside the
    prior have zero density, so a prior bound may cut the box).
    """

    fit = laplace_fit(post.log_posterior, np.asarray(start, float))
    if fit is None:
        raise ConvergenceError("grid posterior: the mode is not a maximum (Hessian not positive)")
    mode = fit.location
    q = (0.5 - prob / 2, 0.5 + prob / 2)
    k = half_width
    for _ in range(max_rounds):
        X, _, logp, _ = rotated_grid(post.log_posterior, fit, n, k)
        dens = np.exp(logp - np.max(logp))
        cube = dens.reshape((n,) * mode.size)
        edge = max(float(np.take(cube, side, axis=i).max()) for i in range(mode.size)
                   for side in (0, -1))  # fmt: skip
        if edge < EDGE_TOLERANCE:
            break
        k *= 2.0
    else:
        raise ConvergenceError("grid posterior: the grid did not capture the posterior mass")
    ints = np.array([weighted_quantiles(X[:, i], dens, q) for i in range(mode.size)])
    return GridSummary(
        names=post.names, mode=X[np.argmax(dens)], lower=ints[:, 0], upper=ints[:, 1],
        density=cube, grids=[X[:, i].reshape(cube.shape) for i in range(mode.size)],
    )  # fmt: skip


def replicate_model(model: Model, replicate: int, noise_percent: float) -> Model:
    """The model with replicate-specific road and noise seeds and the given noise level."""
    d = model_to_dict(model)
    d["road"]["seed"] = int(model.road.seed) + 1000 + replicate
    d["measurement"]["seed"] = int(model.measurement.seed) + 2000 + replicate
    d["measurement"]["noise_percent"] = noise_percent
    return parse_model(d, model.source)


def coverage_study(
    model: Model,
    settings: InferenceSettings,
    n_replicates: int = 20,
    noise_percent: float = 0.01,
    prob: float = 0.9,
    grid_points: int = 41,
) -> tuple[np.ndarray, list[GridSummary]]:
    """Coverage of the truth by the `prob` credible intervals over replicates.

    Returns (hits per parameter, summaries).
    """
    hits = np.zeros(len(settings.free) + (settings.sigma == "sample"), dtype=int)
    out = []
    for r in range(n_replicates):
        m = replicate_model(model, r, noise_percent)
        ds = simulate(m, warn=False).to_dataset()
        post = build_posterior(ds, m, dataclasses.replace(settings))
        # A global search first: the iid posterior peaks far from the truth.
        summary = grid_intervals(post, post.fit(seed=r, maxiter=30), prob=prob, n=grid_points)
        hits += summary.covers(np.ones(len(post.names)))
        out.append(summary)
    return hits, out
