"""Convergence diagnostics and posterior summaries of a sampled run.

The input is the posterior `xarray.DataTree` the sampler writes (ArviZ convention): group
`posterior` with one variable per free parameter, dims (chain, draw), where
chain = ensemble * nwalkers + walker, and run facts in the root attributes (JSON strings where
structured).

Walkers of one emcee ensemble are not independent chains, so when a run has several independent
ensembles the between-chain diagnostics are computed across ensembles:

* R-hat pools each ensemble's walkers into one chain with the draws interleaved in time
  (step 0 of every walker, then step 1, ...), so the split halves of rank-normalised split R-hat
  are still the first and second half in time.
* ESS and MCSE pool each ensemble's walkers one after the other. Interleaving would put
  near-independent draws of different walkers next to each other and hide the autocorrelation
  along each walker: on AR(1) walkers with rho = 0.9 it overstated the ESS eighteen-fold.

With a single ensemble every diagnostic is computed across walkers, and the summary says so in
its `rhat_basis` column.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import arviz_stats as azs
import numpy as np
import pandas as pd
import xarray as xr

from vbi_bayes.errors import DataError
from vbi_bayes.samplers.convergence import pooled_chains
from vbi_bayes.samplers.registry import is_markov
from vbi_bayes.samplers.stopping import ESS_TAU_FLOOR

REQUIRED_GROUPS = ("posterior", "sample_stats", "prior")
TAIL_PROBS = (0.05, 0.95)


@dataclass(frozen=True)
class RunInfo:
    """Run facts parsed from the root attributes of a posterior tree.

    Only `free_parameters`, `nwalkers` and `n_ensembles` are required; a fact the sampler did
    not record is None (or empty for the mappings and lists).
    """

    free_parameters: tuple[str, ...]
    nwalkers: int
    n_ensembles: int
    priors: dict[str, dict[str, Any]] = field(default_factory=dict)
    steps: tuple[int, ...] = ()
    tau: dict[str, float] = field(default_factory=dict)
    acceptance_fraction: tuple[float, ...] = ()
    truths: dict[str, float] = field(default_factory=dict)
    converged: bool | None = None
    burn_in: int | None = None
    thin: int | None = None
    moves: str | None = None
    seed: int | None = None
    evaluations: int | None = None
    wall_s: float | None = None
    likelihood: str | None = None
    data_file: str | None = None
    model_toml: str | None = None
    vbi_bayes_version: str | None = None
    sampler: str = "emcee"
    #: from the file's ``markov_chains`` attribute, else from the sampler registry
    markov_chains: bool | None = None
    log_z: float | None = None
    log_z_err: float | None = None
    checks: dict[str, bool] = field(default_factory=dict)
    run_warnings: tuple[str, ...] = ()
    #: the verdict on the model (`posterior.adequacy`): 1, 0, or None where not checked
    model_adequate: bool | None = None
    model_warning: str | None = None
    #: the MCMC stop rule ("ess" or "tau"; None: a file written before there was a choice,
    #: under the tau rule)
    stop_rule: str | None = None

    @property
    def is_mcmc(self) -> bool:
        """Whether draws are Markov chains (tau and R-hat apply), not resampled points."""
        if self.markov_chains is not None:
            return self.markov_chains
        return is_markov(self.sampler)

    @classmethod
    def from_tree(cls, tree: xr.DataTree) -> RunInfo:
        """Parse and check the root attributes of `tree`; raise DataError naming a bad one."""
        attrs = tree.attrs
        names = _json_attr(attrs, "free_parameters", required=True)
        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            raise DataError("attribute 'free_parameters' must be a non-empty JSON list of names")
        acceptance = _json_attr(attrs, "acceptance_fraction") or []
        return cls(
            free_parameters=tuple(names),
            nwalkers=_int_attr(attrs, "nwalkers", required=True),
            n_ensembles=_int_attr(attrs, "n_ensembles", required=True),
            priors=_json_attr(attrs, "priors") or {},
            steps=_steps(_json_attr(attrs, "steps"), _int_attr(attrs, "n_ensembles") or 1),
            tau={k: float(v) for k, v in (_json_attr(attrs, "tau") or {}).items()},
            acceptance_fraction=tuple(float(a) for a in acceptance),
            truths={k: float(v) for k, v in (_json_attr(attrs, "truths") or {}).items()},
            converged=None if "converged" not in attrs else bool(_int_attr(attrs, "converged")),
            burn_in=_int_attr(attrs, "burn_in"),
            thin=_int_attr(attrs, "thin"),
            moves=_str_attr(attrs, "moves"),
            seed=_int_attr(attrs, "seed"),
            evaluations=_int_attr(attrs, "evaluations"),
            wall_s=None if "wall_s" not in attrs else float(attrs["wall_s"]),
            likelihood=_str_attr(attrs, "likelihood"),
            data_file=_str_attr(attrs, "data_file"),
            model_toml=_str_attr(attrs, "model_toml"),
            vbi_bayes_version=_str_attr(attrs, "vbi_bayes_version"),
            # files written before the samplers were named so call the attribute "engine"
            sampler=_str_attr(attrs, "sampler") or _str_attr(attrs, "engine") or "emcee",
            markov_chains=(
                None if "markov_chains" not in attrs else bool(_int_attr(attrs, "markov_chains"))
            ),
            log_z=None if "log_z" not in attrs else float(attrs["log_z"]),
            log_z_err=None if "log_z_err" not in attrs else float(attrs["log_z_err"]),
            checks={str(k): bool(v) for k, v in (_json_attr(attrs, "checks") or {}).items()},
            run_warnings=tuple(str(w) for w in _json_attr(attrs, "run_warnings") or []),
            model_adequate=(
                None if "model_adequate" not in attrs else bool(_int_attr(attrs, "model_adequate"))
            ),
            model_warning=_str_attr(attrs, "model_warning"),
            stop_rule=_str_attr(attrs, "stop_rule"),
        )


def _steps(value: Any, n_ensembles: int) -> tuple[int, ...]:
    """Steps per ensemble: a list, or one number for all of them (or none recorded)."""
    if value is None:
        return ()
    if isinstance(value, (int, float)):
        return (int(value),) * n_ensembles
    return tuple(int(s) for s in value)


def _json_attr(attrs: Mapping[str, Any], name: str, *, required: bool = False) -> Any:
    if name not in attrs:
        if required:
            raise DataError(f"attribute '{name}' is missing")
        return None
    value = attrs[name]
    if not isinstance(value, str):
        return value.tolist() if isinstance(value, np.ndarray) else value
    try:
        return json.loads(value)
    except json.JSONDecodeError as exc:
        raise DataError(f"attribute '{name}' is not valid JSON: {exc}") from None


def _int_attr(attrs: Mapping[str, Any], name: str, *, required: bool = False) -> int | None:
    value = _json_attr(attrs, name, required=required)
    if value is None:
        return None
    try:
        return int(value)
    except (TypeError, ValueError):
        raise DataError(f"attribute '{name}' must be an integer, got {value!r}") from None


def _str_attr(attrs: Mapping[str, Any], name: str) -> str | None:
    return None if name not in attrs else str(attrs[name])


def validate_tree(tree: xr.DataTree) -> RunInfo:
    """Check that `tree` is a posterior tree of this project and return its run facts.

    Raises DataError naming the missing group, attribute or variable, or the wrong shape.
    """
    for group in REQUIRED_GROUPS:
        if group not in tree.children:
            raise DataError(f"group '{group}' is missing")
    info = RunInfo.from_tree(tree)
    if info.nwalkers < 1 or info.n_ensembles < 1:
        raise DataError("attributes 'nwalkers' and 'n_ensembles' must be at least 1")
    posterior = tree["posterior"]
    for name in info.free_parameters:
        if name not in posterior.data_vars:
            raise DataError(f"posterior variable '{name}' (a free parameter) is missing")
        if posterior[name].dims != ("chain", "draw"):
            raise DataError(
                f"posterior variable '{name}' has dims {posterior[name].dims}, "
                "expected ('chain', 'draw')"
            )
    n_chains = posterior.sizes["chain"]
    if n_chains != info.nwalkers * info.n_ensembles:
        raise DataError(
            f"posterior has {n_chains} chains, expected nwalkers * n_ensembles = "
            f"{info.nwalkers} * {info.n_ensembles}"
        )
    if posterior.sizes["draw"] < 4:
        raise DataError(f"posterior has {posterior.sizes['draw']} draws, need at least 4")
    return info


def ci_columns(ci_prob: float) -> tuple[str, str]:
    """Names of the lower and upper equal-tailed interval columns, e.g. ci90_lb, ci90_ub."""
    label = f"ci{ci_prob * 100:g}"
    return f"{label}_lb", f"{label}_ub"


def summarize(tree: xr.DataTree, ci_prob: float = 0.9) -> pd.DataFrame:
    """Summary statistics and convergence diagnostics, one row per free parameter.

    Columns: mean, sd, `ci<P>_lb`/`ci<P>_ub` (equal-tailed `ci_prob` interval), ess_bulk,
    ess_tail, r_hat, mcse_mean, mcse_sd, tau (recorded by the sampler), chain_over_tau
    (min(steps) / tau), acceptance (mean over walkers), rhat_basis ("ensembles" or "walkers"),
    and truth and truth_in_ci when the run records true values.

    Run-level facts go to `attrs`: rhat_basis, converged, acceptance_fraction (per walker),
    n_ensembles, nwalkers, draws, ci_prob, sampler, checks (the verdict's criteria) and
    run_warnings (the sampler's own).
    """
    if not 0.0 < ci_prob < 1.0:
        raise DataError(f"ci_prob must lie in (0, 1), got {ci_prob}")
    info = validate_tree(tree)
    lb_col, ub_col = ci_columns(ci_prob)
    basis = "ensembles" if info.n_ensembles > 1 else "walkers"
    acceptance = np.mean(info.acceptance_fraction) if info.acceptance_fraction else math.nan
    min_steps = min(info.steps) if info.steps else math.nan
    rows = []
    for name in info.free_parameters:
        values = np.asarray(tree["posterior"][name].values, dtype=float)
        flat = values.ravel()
        in_time = pooled_chains(values, info.n_ensembles, info.nwalkers, interleave=True)
        along = pooled_chains(values, info.n_ensembles, info.nwalkers, interleave=False)
        lower, upper = np.quantile(flat, [(1 - ci_prob) / 2, (1 + ci_prob) / 2])
        tau = info.tau.get(name, math.nan)
        row = {
            "mean": flat.mean(),
            "sd": flat.std(ddof=1),
            lb_col: lower,
            ub_col: upper,
            "ess_bulk": float(azs.ess(along, method="bulk")),
            "ess_tail": float(azs.ess(along, method="tail", prob=TAIL_PROBS)),
            "r_hat": float(azs.rhat(in_time)),
            "mcse_mean": float(azs.mcse(along, method="mean")),
            "mcse_sd": float(azs.mcse(along, method="sd")),
            "tau": tau,
            "chain_over_tau": min_steps / tau if tau > 0 else math.nan,
            "acceptance": acceptance,
            "rhat_basis": basis,
        }
        if info.truths:
            truth = info.truths.get(name, math.nan)
            row["truth"] = truth
            row["truth_in_ci"] = pd.NA if math.isnan(truth) else bool(lower <= truth <= upper)
        rows.append(row)
    summary = pd.DataFrame(rows, index=pd.Index(info.free_parameters, name="parameter"))
    if "truth_in_ci" in summary:
        summary["truth_in_ci"] = summary["truth_in_ci"].astype("boolean")
    summary.attrs.update(
        rhat_basis=basis,
        converged=info.converged,
        acceptance_fraction=info.acceptance_fraction,
        n_ensembles=info.n_ensembles,
        nwalkers=info.nwalkers,
        draws=int(tree["posterior"].sizes["draw"]),
        ci_prob=ci_prob,
        sampler=info.sampler,
        is_mcmc=info.is_mcmc,
        checks=info.checks,
        run_warnings=info.run_warnings,
        model_adequate=info.model_adequate,
        model_warning=info.model_warning,
        stop_rule=info.stop_rule,
    )
    return summary


def posterior_correlation(tree: xr.DataTree) -> pd.DataFrame:
    """Pearson correlation matrix of the free parameters over all posterior draws."""
    info = validate_tree(tree)
    draws = np.stack(
        [np.asarray(tree["posterior"][n].values, dtype=float).ravel() for n in info.free_parameters]
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.atleast_2d(np.corrcoef(draws))
    names = pd.Index(info.free_parameters, name="parameter")
    return pd.DataFrame(corr, index=names, columns=list(info.free_parameters))


@dataclass(frozen=True)
class Thresholds:
    """Limits beyond which `diagnostic_warnings` warns."""

    max_r_hat: float = 1.01
    #: under the tau stop rule; a run stopped by precision (the ess rule) needs only
    #: `stopping.ESS_TAU_FLOOR` autocorrelation times, its ESS being checked instead
    min_chain_over_tau: float = 50.0
    min_ess: float = 400.0
    acceptance: tuple[float, float] = (0.1, 0.9)
    max_abs_correlation: float = 0.95


def diagnostic_warnings(
    summary: pd.DataFrame,
    correlation: pd.DataFrame | None = None,
    thresholds: Thresholds | None = None,
) -> list[str]:
    """One readable line per failed check of a `summarize` table (and correlation matrix).

    Checks per parameter: R-hat, chain length in autocorrelation times, bulk and tail ESS;
    per run (from `summary.attrs`, absent after a CSV round trip): the sampler's converged flag
    and acceptance fractions; per pair of parameters: |correlation| above the ridge limit.
    `thresholds` defaults to `Thresholds()`.
    """
    thresholds = thresholds or Thresholds()
    lines: list[str] = []
    mcmc = summary.attrs.get("is_mcmc", True)
    if summary.attrs.get("stop_rule") == "ess":
        thresholds = replace(thresholds, min_chain_over_tau=ESS_TAU_FLOOR)
    for name, row in summary.iterrows():
        lines.extend(_parameter_warnings(str(name), row, thresholds, mcmc))
    lines.extend(_run_warnings(summary.attrs, thresholds))
    if correlation is not None:
        lines.extend(_ridge_warnings(correlation, thresholds.max_abs_correlation, summary))
    return lines


def _parameter_warnings(name: str, row: pd.Series, limits: Thresholds, mcmc: bool) -> list[str]:
    lines = []
    basis = row.get("rhat_basis", "chains")
    r_hat = row.get("r_hat", math.nan)
    if not mcmc:
        pass  # resampled weighted points: no chains to compare, no autocorrelation
    elif basis == "walkers":
        # R-hat across the walkers of one ensemble is no verdict (they are not independent);
        # the run-level warning asks for ensembles instead.
        pass
    elif math.isnan(r_hat):
        lines.append(f"{name}: R-hat could not be computed (constant or non-finite draws?)")
    elif r_hat > limits.max_r_hat:
        lines.append(
            f"{name}: R-hat {r_hat:.3f} exceeds {limits.max_r_hat} across {basis}: the chains "
            "disagree (not converged, or stuck in different modes)"
        )
    ratio = row.get("chain_over_tau", math.nan)
    if not mcmc:
        pass
    elif math.isnan(ratio):
        lines.append(f"{name}: chain length not checked, no autocorrelation time tau recorded")
    elif ratio < limits.min_chain_over_tau:
        lines.append(
            f"{name}: the chain is only {ratio:.1f} autocorrelation times long (tau "
            f"{row['tau']:.3g}), fewer than {limits.min_chain_over_tau:g}: tau is unreliable, "
            "run longer"
        )
    for kind in ("bulk", "tail"):
        ess = row.get(f"ess_{kind}", math.nan)
        if not ess >= limits.min_ess:
            lines.append(
                f"{name}: {kind} ESS {ess:.0f} is below {limits.min_ess:g}: too few effective "
                "draws for reliable estimates, run longer"
            )
    return lines


def _run_warnings(attrs: Mapping[str, Any], limits: Thresholds) -> list[str]:
    lines = []
    if attrs.get("converged") is False:
        failed = [k for k, ok in (attrs.get("checks") or {}).items() if not ok]
        why = f": failed {', '.join(failed)}" if failed else ""
        lines.append(f"run: not converged (converged = 0){why}; do not trust this posterior")
    lines.extend(attrs.get("run_warnings") or ())
    if attrs.get("model_warning"):
        lines.append(str(attrs["model_warning"]))
    fractions = np.asarray(attrs.get("acceptance_fraction", ()), dtype=float)
    if fractions.size:
        low, high = limits.acceptance
        mean = fractions.mean()
        if not low <= mean <= high:
            lines.append(
                f"run: mean acceptance fraction {mean:.3f} is outside [{low:g}, {high:g}]: "
                "the proposal moves do not suit this posterior"
            )
        outside = np.flatnonzero((fractions < low) | (fractions > high))
        if outside.size and low <= mean <= high:
            worst = outside[np.argmax(np.abs(fractions[outside] - mean))]
            lines.append(
                f"run: {outside.size} of {fractions.size} walkers have an acceptance fraction "
                f"outside [{low:g}, {high:g}] (chain {worst}: {fractions[worst]:.3f}): "
                "stuck or strayed walkers"
            )
    return lines


def _precision(summary: pd.DataFrame | None, name: str) -> str:
    """'known to 0.2 %' (sd / |mean|) or 'sd 0.003' where the mean is near zero."""
    if summary is None or name not in summary.index:
        return ""
    mean, sd = float(summary.loc[name, "mean"]), float(summary.loc[name, "sd"])
    if abs(mean) > 10 * sd and mean != 0:
        return f"{name} to {100 * sd / abs(mean):.2g} %"
    return f"{name} to sd {sd:.3g}"


def _ridge_warnings(
    correlation: pd.DataFrame, limit: float, summary: pd.DataFrame | None = None
) -> list[str]:
    names = list(correlation.columns)
    values = correlation.to_numpy()
    lines = []
    for i, j in zip(*np.triu_indices(len(names), k=1), strict=True):
        rho = values[i, j]
        if abs(rho) > limit:
            kind = "ratio" if rho > 0 else "product"
            precision = " and ".join(
                p for p in (_precision(summary, names[i]), _precision(summary, names[j])) if p
            )
            marginal = f"; marginally the data fix {precision}" if precision else ""
            lines.append(
                f"{names[i]} and {names[j]}: posterior correlation {rho:+.3f}, a ridge: the data "
                f"identify mainly a combination of them (roughly their {kind}) better than "
                f"each alone{marginal}"
            )
    return lines
