"""The stop rule by precision: an MCMC run stops once the posterior is known as precisely as
the user asked, not after a fixed number of autocorrelation times.

The ``ess`` rule (`SamplerSettings.stop`, the default) checks, at each check:

* ``ess_bulk``, ``ess_tail``: every parameter's bulk ESS and tail ESS (the 5 % and 95 %
  quantiles), ArviZ's, across the ensembles (each ensemble's walkers pooled one after another,
  as `posterior.diagnostics.summarize` computes them), reach the target ``ess`` (default
  2,000: the 5/50/95 % quantiles need a few thousand effective draws);
* ``quantile_mcse``: the Monte Carlo standard error of every parameter's 5 % and 95 %
  quantiles is at most ``quantile_mcse`` (default 0.05) of its posterior sd. For a Gaussian
  posterior an ESS of n gives about 2.1 / sqrt(n) sd, so the two defaults agree; a heavy or
  lopsided tail needs more draws, and this check asks for them;
* ``chain_over_tau``: every ensemble is longer than `ESS_TAU_FLOOR` (10) autocorrelation
  times: the ESS rests on each chain's own autocorrelation, which a shorter chain does not
  show reliably;

and, as the ``tau`` rule does, ``rhat`` (R-hat across the ensembles below 1.01),
``no_stuck_walkers`` and ``min_steps``; the verdict adds the mode masses (`posterior.tree`).

Checks come where the precision so far predicts the targets are met: the draws kept after
burn-in grow by the factor still missing (`Precision.shortfall`, ESS being about
proportional to the draws) plus 5 %, at least ``check_interval / 10`` and at most
``check_interval`` steps later. The schedule depends on the chains only, so a resumed run
replays it and stops where an uninterrupted run stops.

The ``tau`` rule (the rule before this one, ``stop = "tau"``): stop once every ensemble is
longer than ``tau_factor`` (50) autocorrelation times and tau has settled, on the grid
``check_interval``, 2 ``check_interval``, ...
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import arviz_stats as azs
import numpy as np

from vbi_bayes.samplers.convergence import pooled_chains

STOP_RULES = ("ess", "tau")
#: The quantiles whose Monte Carlo error the ``ess`` rule bounds (and whose tail ESS it asks).
TAIL_PROBS = (0.05, 0.95)
#: The ``ess`` rule's shortest chain, in autocorrelation times.
ESS_TAU_FLOOR = 10.0
#: Checks of the ``ess`` rule aim this much beyond the predicted need (ESS is noisy).
AIM = 1.05
#: The precision checks of the ``ess`` rule (the others are shared with the ``tau`` rule).
PRECISION_CHECKS = ("ess_bulk", "ess_tail", "quantile_mcse")


@dataclasses.dataclass(frozen=True)
class PrecisionTargets:
    """What the ``ess`` rule asks of every parameter: bulk and tail ESS of at least `ess`, the
    5/95 % quantiles' Monte Carlo error at most `quantile_mcse` posterior sds."""

    ess: float = 2000.0
    quantile_mcse: float = 0.05

    def describe(self) -> str:
        return (
            f"every parameter's bulk and tail ESS >= {self.ess:g} and its 5/95 % quantiles' "
            f"Monte Carlo error <= {self.quantile_mcse:g} sd"
        )


@dataclasses.dataclass(frozen=True)
class Precision:
    """Per parameter: bulk ESS, tail ESS and the larger of the 5 % and 95 % quantiles' Monte
    Carlo standard errors over the posterior sd (NaN where undefined: constant draws)."""

    names: tuple[str, ...]
    ess_bulk: np.ndarray
    ess_tail: np.ndarray
    quantile_mcse: np.ndarray

    def ratios(self, targets: PrecisionTargets) -> dict[str, np.ndarray]:
        """How far each criterion is from its target, as the factor by which the draws must
        grow (<= 1: met; inf where undefined). The MC error falls as 1 / sqrt(draws)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            out = {
                "ess_bulk": targets.ess / self.ess_bulk,
                "ess_tail": targets.ess / self.ess_tail,
                "quantile_mcse": (self.quantile_mcse / targets.quantile_mcse) ** 2,
            }
        return {k: np.where(np.isfinite(v) & (v >= 0), v, np.inf) for k, v in out.items()}

    def checks(self, targets: PrecisionTargets) -> dict[str, bool]:
        return {k: bool(np.all(v <= 1.0)) for k, v in self.ratios(targets).items()}

    def shortfall(self, targets: PrecisionTargets) -> float:
        """The factor by which the kept draws must grow for every target to be met."""
        return float(max(np.max(v) for v in self.ratios(targets).values()))

    def tightest(self, targets: PrecisionTargets) -> tuple[str, str, float]:
        """(criterion, parameter, value) closest to its target (or furthest from it)."""
        best = ("", "", -math.inf, math.nan)
        values = {"ess_bulk": self.ess_bulk, "ess_tail": self.ess_tail,
                  "quantile_mcse": self.quantile_mcse}  # fmt: skip
        for key, ratio in self.ratios(targets).items():
            i = int(np.argmax(ratio))
            if ratio[i] > best[2]:
                best = (key, self.names[i], float(ratio[i]), float(values[key][i]))
        return best[0], best[1], best[3]

    def to_json(self) -> dict[str, dict[str, float | None]]:
        def per_name(values: np.ndarray) -> dict[str, float | None]:
            return {n: (float(v) if math.isfinite(v) else None)
                    for n, v in zip(self.names, values, strict=True)}  # fmt: skip

        return {"ess_bulk": per_name(self.ess_bulk), "ess_tail": per_name(self.ess_tail),
                "quantile_mcse_sd": per_name(self.quantile_mcse)}  # fmt: skip


def precision(draws: np.ndarray, n_ensembles: int, names: Sequence[str]) -> Precision:
    """`Precision` of draws (n_chain, n_draw, d), chain = ensemble * nwalkers + walker."""
    nwalkers = draws.shape[0] // n_ensembles
    bulk, tail, qmcse = [], [], []
    for i in range(draws.shape[-1]):
        along = pooled_chains(draws[..., i], n_ensembles, nwalkers, interleave=False)
        with np.errstate(invalid="ignore", divide="ignore"):
            sd = float(np.std(along, ddof=1)) if along.size > 1 else math.nan
            if not (math.isfinite(sd) and sd > 0 and along.shape[-1] >= 4):
                bulk.append(math.nan), tail.append(math.nan), qmcse.append(math.nan)
                continue
            bulk.append(float(azs.ess(along, method="bulk")))
            tail.append(float(azs.ess(along, method="tail", prob=TAIL_PROBS)))
            errors = [float(azs.mcse(along, method="quantile", prob=p)) for p in TAIL_PROBS]
            qmcse.append(max(errors) / sd)
    return Precision(tuple(names), np.array(bulk), np.array(tail), np.array(qmcse))


def next_precision_check(
    steps: int, burn_in: int, shortfall: float, check_interval: int, max_steps: int
) -> int:
    """Where the ``ess`` rule checks next after a check at `steps` (see the module
    docstring): the kept draws grown by `shortfall` (times `AIM`), within [check_interval /
    10, check_interval] steps."""
    least = max(1, check_interval // 10)
    step = check_interval
    if math.isfinite(shortfall) and shortfall > 0:
        want = burn_in + math.ceil((steps - burn_in) * shortfall * AIM)
        step = min(check_interval, max(least, want - steps))
    return min(max_steps, steps + step)


def stopped_by(
    rule: str,
    converged: bool,
    steps: int,
    max_steps: int,
    failed_before: Sequence[str],
    failed_now: Sequence[str],
    targets: PrecisionTargets | None = None,
    reached: Precision | None = None,
) -> str:
    """The verdict's sentence: which target stopped the run (the checks that failed at the
    check before the last and pass at the last; with the precision reached)."""
    if not converged:
        if steps >= max_steps:
            return (f"max_steps ({max_steps}) before every target was met (failed: "
                    f"{', '.join(failed_now)})")  # fmt: skip
        return f"not converged (failed: {', '.join(failed_now)})"
    if rule == "tau":
        what = "the chain length (tau_factor autocorrelation times, tau settled)"
        last = ", ".join(failed_before) if failed_before else "min_steps"
        return f"{what}, R-hat and stuck walkers; the last to pass: {last}"
    assert targets is not None and reached is not None
    last = [k for k in failed_before if k in PRECISION_CHECKS] or list(failed_before)
    key, name, value = reached.tightest(targets)
    shown = f"{value:.3g} sd" if key == "quantile_mcse" else f"{value:,.0f}"
    head = f"precision ({targets.describe()})"
    if not failed_before:
        return (f"{head}: already met at the first check, so min_steps ({steps}); closest: "
                f"{key} of {name} {shown}")  # fmt: skip
    return f"{head}; the last to pass: {', '.join(last)} (closest: {key} of {name} {shown})"
