"""The posterior DataTree of any sampler's `SamplerResult` (one builder for every sampler).

Groups: ``posterior`` (equally weighted draws, dims (chain, draw), one variable per free
parameter, for every sampler alike), ``sample_stats`` (lp, log_likelihood, log_prior),
``prior`` (draws from the prior), ``weighted`` (the weighted originals of a weighted sampler:
the grid's points, dynesty's dead points), ``modes`` (one row per mode found plus ``other``:
location, local sd, covariance, Laplace share, mass and its Monte Carlo error), ``scan`` (the
likelihood slices that located the modes) and, when given, ``observed_data``. Root attributes:
the run facts (JSON strings where structured), the sampler's checks and the verdict.
"""

from __future__ import annotations

import datetime
import json
import math
from collections.abc import Mapping, Sequence

import arviz_stats as azs
import numpy as np
import xarray as xr

from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers.base import SamplerResult
from vbi_bayes.samplers.convergence import (
    MAX_R_HAT,
    piled_at_bound,
    pooled_chains,
    rhat_across_ensembles,
    stuck_walkers,
)
from vbi_bayes.samplers.modes import Mode, Scan, assign, mode_masses, modes_dataset
from vbi_bayes.samplers.registry import SAMPLERS, is_markov
from vbi_bayes.version import __version__

N_PRIOR_DRAWS = 4000
#: Modes whose Laplace share is at least this are checked for draws in them.
MISSED_MODE_SHARE = 0.01
MASS_FACTOR = 3.0


def _library_version(sampler: str) -> tuple[str, str]:
    """(library, version) behind the registered sampler (this package for an unknown one)."""
    library = getattr(SAMPLERS.get(sampler), "library", None)
    if isinstance(library, tuple):
        return library
    return "vbi_bayes", __version__


def _dataset(values: Mapping[str, np.ndarray], attrs: dict[str, str]) -> xr.Dataset:
    """A group of (chain, draw) variables."""
    n_chain, n_draw = next(iter(values.values())).shape
    return xr.Dataset(
        {name: (("chain", "draw"), v) for name, v in values.items()},
        coords={"chain": np.arange(n_chain), "draw": np.arange(n_draw)},
        attrs=attrs,
    )


def _indicator_mcse(indicator: np.ndarray, n_ensembles: int) -> float:
    """Monte Carlo standard error of the mean of a (chain, draw) 0/1 indicator."""
    p = float(indicator.mean())
    if p in (0.0, 1.0):
        return 0.0
    along = pooled_chains(
        indicator.astype(float), n_ensembles, indicator.shape[0] // n_ensembles, interleave=False
    )
    ess = float(azs.ess(along, method="bulk"))
    ess = ess if math.isfinite(ess) and ess > 0 else indicator.size
    return math.sqrt(p * (1 - p) / min(ess, indicator.size))


def mode_table(result: SamplerResult, names: Sequence[str], modes: Sequence[Mode]) -> xr.Dataset:
    """Masses of `modes` (and `other`) in the result: from the weighted originals when the
    sampler has them (the grid: exact, MC error 0; else binomial with Kish's ESS), else from
    the draws with an MC error from the ESS of each mode's indicator."""
    k = len(modes)
    if result.weighted is not None:
        w = result.weighted
        x = np.column_stack([w[n].values for n in names])
        weights = w["weight"].values
        mass = mode_masses(assign(x, modes), k, weights)
        if getattr(SAMPLERS.get(result.sampler), "exact_weights", False):
            mcse = np.zeros(k + 1)
        else:
            n_eff = weights.sum() ** 2 / np.sum(weights**2)
            mcse = np.sqrt(np.clip(mass * (1 - mass), 0.0, None) / n_eff)  # mass 1 + 1e-16
        return modes_dataset(names, modes, mass, mcse)
    n_chain, n_draw, d = result.draws.shape
    labels = assign(result.draws.reshape(-1, d), modes).reshape(n_chain, n_draw)
    mass = mode_masses(labels.ravel(), k)
    mcse = np.array(
        [_indicator_mcse(labels == (j if j < k else -1), result.n_ensembles) for j in range(k + 1)]
    )
    return modes_dataset(names, modes, mass, mcse)


def _scan_dataset(names: Sequence[str], scan: Scan) -> xr.Dataset:
    data = {}
    for i, name in enumerate(names):
        data[f"{name}_value"] = ("scan_point", scan.values[i])
        data[f"{name}_log_posterior"] = ("scan_point", scan.log_posterior[i])
        data[f"{name}_center"] = ((), scan.center[i])
    return xr.Dataset(data)


def _json(value):
    return (
        value
        if isinstance(value, (str, int, float)) and not isinstance(value, bool)
        else (json.dumps(value))
    )


def _chain_checks(result: SamplerResult, names: Sequence[str], lines: list[str]) -> dict:
    """The MCMC criteria a sampler did not judge itself: R-hat across its independent
    ensembles and stuck walkers (`convergence`), so that every MCMC verdict needs them."""
    checks = {}
    if "rhat" not in result.checks:
        rhat = rhat_across_ensembles(result.draws, result.n_ensembles)
        checks["rhat"] = bool(result.n_ensembles > 1 and np.all(rhat < MAX_R_HAT))
        if result.n_ensembles == 1:
            lines.append(
                f"run: one {result.sampler} ensemble, so no R-hat across independent ensembles: "
                "the verdict needs n_ensembles >= 2 (default 4)"
            )
        elif not checks["rhat"]:
            worst = ", ".join(f"{n} {r:.3f}" for n, r in zip(names, rhat, strict=True))
            lines.append(f"run: R-hat across the {result.n_ensembles} ensembles {worst}")
    if "no_stuck_walkers" not in result.checks:
        stuck = stuck_walkers(result.log_likelihood + result.log_prior, len(names))
        checks["no_stuck_walkers"] = stuck.size == 0
        if stuck.size:
            lines.append(
                f"run: {stuck.size} walker(s) stuck far below the others in log-probability "
                "for the whole second half: a mode the sampler cannot leave"
            )
    return checks


def verdict_warnings(
    result: SamplerResult, priors: PriorSet, modes_ds: xr.Dataset | None
) -> tuple[dict[str, bool], list[str]]:
    """Shared checks on any sampler's draws: the draws in each mode the scan found agree with
    its Laplace mass within a factor MASS_FACTOR (modes of share >= MISSED_MODE_SHARE; a mode
    holding more than MISSED_MODE_SHARE beyond it); nothing piles up against a prior bound."""
    checks: dict[str, bool] = {}
    lines: list[str] = []
    names = priors.names
    if is_markov(result.sampler):
        checks.update(_chain_checks(result, names, lines))
    if modes_ds is not None and modes_ds.sizes["mode"] > 1:
        share = modes_ds["laplace_share"].values[:-1]
        mass = modes_ds["mass"].values[:-1]
        # A factor MASS_FACTOR either way from the scan's Gaussian estimate: far more than
        # the Laplace approximation errs by on these modes, far less than a mode missed or
        # a walker stuck in a negligible one.
        missed = (share >= MISSED_MODE_SHARE) & (mass < share / MASS_FACTOR)
        inflated = mass > MASS_FACTOR * share + MISSED_MODE_SHARE
        checks["mode_masses"] = not (missed.any() or inflated.any())
        for j in np.flatnonzero(missed | inflated):
            where = ", ".join(f"{n} {modes_ds[f'{n}_location'].values[j]:.4g}" for n in names)
            lines.append(
                f"modes: the mode at {where} holds {mass[j]:.2%} of the draws, but the "
                f"likelihood scan's Laplace estimate of its mass is {share[j]:.2%}: the "
                "walkers do not move between modes (not converged); use the default sampler "
                "(auto) or --sampler pt"
            )
        n_held = int(np.sum(mass[: len(share)] > 0.01))
        if n_held > 1:
            lines.append(
                f"modes: the posterior is multimodal ({n_held} modes hold more than 1 % of "
                "the mass each; see the modes table)"
            )
    lo, hi = priors.support
    for i, side in piled_at_bound(result.draws, lo, hi):
        bound = lo[i] if side == "lower" else hi[i]
        lines.append(
            f"{names[i]}: the posterior piles up against the {side} prior bound {bound:g}: the "
            "prior, not the data, limits it there; widen the prior if that bound is not physical"
        )
    return checks, lines


def build_tree(
    result: SamplerResult,
    priors: PriorSet,
    *,
    seed: int,
    attrs: Mapping[str, str | int | float] | None = None,
    observed: xr.Dataset | None = None,
    scan: Scan | None = None,
    modes: Sequence[Mode] | None = None,
) -> xr.DataTree:
    """The posterior DataTree of `result` (see the module docstring).

    modes: the modes to tabulate (default: those of `scan`). The shared checks
    (`verdict_warnings`) join the sampler's: converged is the conjunction of all of them.
    """
    names = priors.names
    created = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    lib, version = _library_version(result.sampler)
    group_attrs = {
        "created_at": created,
        "inference_library": lib,
        "inference_library_version": version,
    }
    prior_seed = np.random.SeedSequence(seed).spawn(result.n_ensembles + 1)[-1]
    prior_draws = priors.sample(np.random.default_rng(prior_seed), N_PRIOR_DRAWS)
    groups: dict[str, xr.Dataset] = {
        "posterior": _dataset(
            {name: result.draws[..., i] for i, name in enumerate(names)}, group_attrs
        ),
        "sample_stats": _dataset(
            {
                "lp": result.log_likelihood + result.log_prior,
                "log_likelihood": result.log_likelihood,
                "log_prior": result.log_prior,
            },
            group_attrs,
        ),
        "prior": _dataset(
            {name: prior_draws[None, :, i] for i, name in enumerate(names)}, group_attrs
        ),
    }
    if result.weighted is not None:
        groups["weighted"] = result.weighted
    if modes is None and scan is not None:
        modes = scan.modes
    modes_ds = None
    if modes is not None:
        modes_ds = mode_table(result, names, modes)
        groups["modes"] = modes_ds
    if scan is not None:
        groups["scan"] = _scan_dataset(names, scan)
    if observed is not None:
        groups["observed_data"] = observed
    tree = xr.DataTree.from_dict(groups)
    checks, lines = verdict_warnings(result, priors, modes_ds)
    checks = {**result.checks, **checks}
    converged = bool(result.converged and all(checks.values()))
    tree.attrs = {
        "vbi_bayes_version": __version__,
        "created": created,
        "sampler": result.sampler,
        "markov_chains": int(is_markov(result.sampler)),
        "free_parameters": json.dumps(list(names)),
        "priors": json.dumps(priors.to_spec()),
        "nwalkers": result.draws.shape[0] // result.n_ensembles,
        "n_ensembles": result.n_ensembles,
        "seed": seed,
        **{k: _json(v) for k, v in result.facts.items()},
        "checks": json.dumps(checks),
        "converged": int(converged),
        "run_warnings": json.dumps([*result.warnings, *lines]),
        "evaluations": int(result.evaluations),
        "wall_s": float(result.wall_s),
    }
    for key, value in dict(attrs or {}).items():
        tree.attrs[key] = value
    return tree
