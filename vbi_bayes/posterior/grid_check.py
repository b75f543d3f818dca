"""A posterior tree against the exact grid posterior of the same target (issue 7's test).

Mode masses are compared on the grid's own modes (the same partition `modes.assign` gives
both), quantiles of each marginal against the grid's weighted quantiles. Pass: every mode
mass within 3 Monte Carlo standard errors or 1.5 percentage points, every quantile within 4
MC standard errors of the sampler (the grid is exact to its resolution).
"""

from __future__ import annotations

import dataclasses
import json

import arviz_stats as azs
import numpy as np
import xarray as xr

from vbi_bayes.posterior.diagnostics import pooled_chains
from vbi_bayes.posterior.tree import mode_table
from vbi_bayes.samplers.base import SamplerResult
from vbi_bayes.samplers.modes import modes_from_dataset

QUANTILES = (0.05, 0.5, 0.95)
MASS_SE, MASS_POINTS, QUANTILE_SE = 3.0, 0.015, 4.0
#: Modes lighter than this in both are not compared.
MIN_MASS = 0.001


@dataclasses.dataclass(frozen=True)
class Comparison:
    """One compared quantity: exact value, sampled value, its MC error, whether it agrees."""

    what: str
    exact: float
    sampled: float
    mcse: float
    ok: bool


def weighted_quantile(x: np.ndarray, w: np.ndarray, q: float) -> float:
    """Quantile q of points x with weights w (midpoint rule of the weighted CDF)."""
    order = np.argsort(x)
    cdf = np.cumsum(w[order])
    cdf = (cdf - 0.5 * w[order]) / cdf[-1]
    return float(np.interp(q, cdf, x[order]))


def compare_with_grid(grid: xr.DataTree, tree: xr.DataTree) -> list[Comparison]:
    """Mode masses and 5/50/95 % quantiles of `tree` against the grid posterior `grid`."""
    names = tuple(json.loads(tree.attrs["free_parameters"]))
    modes = modes_from_dataset(grid["modes"].to_dataset(), names)
    draws = np.stack([tree["posterior"][n].values for n in names], -1)
    k = int(tree.attrs["n_ensembles"])
    zeros = np.zeros(draws.shape[:2])
    table = mode_table(SamplerResult("emcee", draws, zeros, zeros, k, True), names, modes)
    exact = grid["modes"]["mass"].values
    mass, mcse = table["mass"].values, table["mass_mcse"].values
    out = []
    for j, label in enumerate(table["mode"].values):
        if max(exact[j], mass[j]) >= MIN_MASS:
            ok = abs(mass[j] - exact[j]) <= max(MASS_SE * mcse[j], MASS_POINTS)
            out.append(Comparison(f"mass of {label}", exact[j], mass[j], mcse[j], bool(ok)))
    w = grid["weighted"]["weight"].values
    for i, name in enumerate(names):
        along = pooled_chains(draws[..., i], k, draws.shape[0] // k, interleave=False)
        for q in QUANTILES:
            ref = weighted_quantile(grid["weighted"][name].values, w, q)
            got = float(np.quantile(draws[..., i], q))
            se = float(azs.mcse(along, method="quantile", prob=q))
            ok = abs(got - ref) <= QUANTILE_SE * se
            out.append(Comparison(f"{name} {q:.0%} quantile", ref, got, se, bool(ok)))
    return out
