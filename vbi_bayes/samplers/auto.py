"""auto (the default sampler): the cheapest sampler that is exact enough, chosen once the MAP
fit and the likelihood scan have found the modes.

In this order:

1. ``grid``, for one or two free parameters when the exact grid's evaluations (known before
   it runs: its coarse grid, a fine grid per mode found, its draws) are at most
   `GRID_PREMIUM` (2) times importance sampling's first round: exact, with no Monte Carlo
   error to diagnose. In practice: one free parameter.
2. ``importance``: PSIS-corrected importance sampling from the modes' Gaussian fits
   (`samplers.importance`), when its Pareto k is below 0.7 and it reaches the precision the
   MCMC stop rule asks (``--ess``; `samplers.stopping`) within its most draws.
3. ``grid``, for one or two free parameters when importance sampling failed (a posterior far
   from its Gaussian fits: a banana, a ridge that bends, modes that overlap): exact, its cost
   bounded.
4. ``mcmc`` otherwise: emcee with the scan's modes and mode-jump moves
   (`samplers.emcee.sampler.ModeJumpSampler`), stopped by precision.

The choice and its reason are in the result's facts (``auto_choice``, ``auto_reason``: root
attributes of the posterior file, printed by ``sample``); a failed importance attempt's
evaluations and time count in the run's. In auto the grid keeps its default resolution and
draws ``ess`` equally weighted draws in all (they only represent the exact posterior); the
importance sampler takes the run's precision targets. A checkpoint is the chosen sampler's
(importance sampling takes none: it is repeated, identically, on a resume).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

import vbi_bayes.samplers.grid as grid
import vbi_bayes.samplers.importance as importance
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers.base import SamplerResult, Target
from vbi_bayes.samplers.emcee.sampler import MCMC, SamplerSettings
from vbi_bayes.version import __version__

#: The grid is chosen first when it costs at most this many times importance sampling's first
#: round: exactness is worth that many evaluations.
GRID_PREMIUM = 2.0
CHOICES = ("grid", "importance", "mcmc")


@dataclasses.dataclass
class AutoSettings:
    """The run's `SamplerSettings` (its precision targets serve every choice) and what
    `prepare` found: the scan, the priors, the start mode and MCMC's own settings and start."""

    run: SamplerSettings
    scan: Any = None
    init: str = "fit"
    seed: int = 0
    mcmc: SamplerSettings | None = None
    mcmc_start: np.ndarray | None = None

    def grid_settings(self) -> grid.GridSettings:
        s = grid.GridSettings()
        return dataclasses.replace(s, draws=max(1, math.ceil(self.run.ess / s.chains)))

    def importance_settings(self) -> importance.ImportanceSettings:
        modes = tuple(self.scan.modes) if self.scan is not None else ()
        return importance.ImportanceSettings(
            ess=self.run.ess, quantile_mcse=self.run.quantile_mcse, modes=modes
        )


def grid_cost(settings: grid.GridSettings, ndim: int, n_modes: int) -> int:
    """The grid's evaluations, before it runs: the coarse grid, a fine grid per mode, the
    draws (at least one mode: the grid finds its own)."""
    coarse = settings.coarse_1d if ndim == 1 else settings.coarse_2d
    fine = settings.fine_1d if ndim == 1 else settings.fine_2d
    return int(coarse**ndim + max(1, n_modes) * fine**ndim + settings.chains * settings.draws)


class AutoSampler:
    """The choosing sampler; see the module docstring."""

    name = "auto"
    markov_chains = False
    #: Its options are the run's `SamplerSettings` (``[inference.emcee]``): the precision
    #: targets and MCMC's settings.
    options_table = "sampler"

    @property
    def library(self) -> tuple[str, str]:
        return "vbi_bayes", __version__

    def settings(self, options: Mapping[str, Any] | SamplerSettings) -> AutoSettings:
        if isinstance(options, AutoSettings):
            return options
        return AutoSettings(MCMC.settings(options))

    def check(self, target: Target, settings: AutoSettings) -> None:
        MCMC.check(target, settings.run)

    def prepare(
        self, settings: AutoSettings, scan: Any, priors: PriorSet, init: str, seed: int
    ) -> tuple[AutoSettings, None]:
        mcmc, start = MCMC.prepare(settings.run, scan, priors, init, seed)
        return dataclasses.replace(settings, scan=scan, init=init, seed=seed, mcmc=mcmc,
                                   mcmc_start=start), None  # fmt: skip

    def modes(self, result: SamplerResult) -> Any:
        """The modes of the sampler that ran (the grid's own), else the scan's."""
        return grid.grid_modes(result) if result.sampler == "grid" else None

    def run(
        self,
        target: Target,
        settings: AutoSettings,
        *,
        seed: int,
        checkpoint: Path | None = None,
        resume: bool = False,
        progress: bool = True,
        start: np.ndarray | None = None,
    ) -> SamplerResult:
        t0 = time.perf_counter()
        d = target.ndim
        n_modes = len(settings.scan.modes) if settings.scan is not None else 0
        gs = settings.grid_settings()
        cost = grid_cost(gs, d, n_modes) if d <= 2 else None
        first_round = math.ceil(importance.FIRST_ROUND * settings.run.ess)
        tried = None
        plural = "s" if d > 1 else ""

        def finish(result: SamplerResult, choice: str, reason: str) -> SamplerResult:
            if tried is not None:
                result.evaluations += tried.evaluations
                result.facts["auto_importance"] = {
                    "pareto_k": tried.facts["pareto_k"],
                    "importance_ess": tried.facts["importance_ess"],
                    "importance_draws": tried.facts["importance_draws"],
                    "evaluations": tried.evaluations,
                }
            result.facts["auto_choice"] = choice
            result.facts["auto_reason"] = reason
            result.facts["auto_grid_cost"] = cost
            result.wall_s = time.perf_counter() - t0
            return result

        def run_grid() -> SamplerResult:
            return grid.SAMPLER.run(target, gs, seed=seed, checkpoint=checkpoint, resume=resume,
                                    progress=progress)  # fmt: skip

        if cost is not None and cost <= GRID_PREMIUM * first_round:
            return finish(
                run_grid(), "grid",
                f"{d} free parameter{plural}: the exact grid costs {cost:,} evaluations, no "
                f"more than {GRID_PREMIUM:g} x importance sampling's first round "
                f"({first_round:,}); exact, no Monte Carlo error to diagnose",
            )  # fmt: skip
        if n_modes == 0:
            why = "the likelihood scan found no regular mode to fit a Gaussian at"
        else:
            tried = importance.SAMPLER.run(target, settings.importance_settings(), seed=seed,
                                           progress=progress)  # fmt: skip
            f = tried.facts
            k, kmax = f["pareto_k"], f["pareto_k_max"]
            k_text = "-inf" if k is None else f"{k:.2f}"
            if tried.converged:
                result, tried = tried, None
                grid_text = f"; the grid would cost {cost:,}" if cost is not None else ""
                return finish(
                    result, "importance",
                    f"importance sampling from {f['proposal']} passed its diagnostic: Pareto "
                    f"k {k_text} < {kmax:.2f}, ESS {f['importance_ess']:,.0f} >= "
                    f"{settings.run.ess:g} from {f['importance_draws']:,} evaluations"
                    f"{grid_text}",
                )  # fmt: skip
            if not tried.checks["pareto_k"]:
                why = f"importance sampling failed its diagnostic (Pareto k {k_text} >= {kmax:.2f})"
            else:
                why = (f"importance sampling reached an ESS of only {f['importance_ess']:,.0f} "
                       f"in {f['importance_draws']:,} draws")  # fmt: skip
        if cost is not None:
            return finish(
                run_grid(),
                "grid",
                f"{why}; {d} free parameter{plural}: the exact grid ({cost:,} evaluations)",
            )
        mcmc = settings.mcmc or settings.run
        result = MCMC.run(target, mcmc, seed=seed, checkpoint=checkpoint, resume=resume,
                          progress=progress, start=settings.mcmc_start)  # fmt: skip
        return finish(
            result, "mcmc",
            f"{why}; {d} free parameters (the grid takes at most 2): MCMC (emcee with the "
            "scan's modes and mode-jump moves), stopped by precision",
        )  # fmt: skip


SAMPLER = AutoSampler()
