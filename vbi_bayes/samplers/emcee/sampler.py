"""The emcee sampler: K independent affine-invariant ensembles run in lockstep.

The run stops by precision (`samplers.stopping`, ``stop = "ess"``, the default): once every
parameter's bulk and tail ESS across the ensembles reach ``ess`` (2,000) and its 5/95 %
quantiles' Monte Carlo error is below ``quantile_mcse`` (0.05) of its sd, with the R-hat across
ensembles below 1.01 and no walker stuck (`samplers.convergence`). ``stop = "tau"`` is the rule
before it: every ensemble longer than ``tau_factor`` autocorrelation times with tau settled,
checked every ``check_interval`` steps. Every step is checkpointed to
HDF5 (`samplers.emcee.checkpoint.EmceeCheckpoint`, written at least once a second) and a resume
continues bit for bit, since the random state is stored with the steps.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import threading
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import emcee
import numpy as np
from tqdm.auto import tqdm

from vbi_bayes.errors import ConfigError
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers.base import LogLikelihood, SamplerResult, Target
from vbi_bayes.samplers.checkpoint import require_resumable
from vbi_bayes.samplers.convergence import (
    MAX_R_HAT,
    autocorr_time,
    rhat_across_ensembles,
    stuck_walkers,
)
from vbi_bayes.samplers.emcee.checkpoint import EmceeCheckpoint
from vbi_bayes.samplers.emcee.moves import MOVE_SETS, GaussianMixture, mode_mixture, move_set
from vbi_bayes.samplers.stopping import (
    ESS_TAU_FLOOR,
    STOP_RULES,
    Precision,
    PrecisionTargets,
    next_precision_check,
    precision,
    stopped_by,
)
from vbi_bayes.threads import check_threads, run_tasks, threads, using_threads

INITS = ("prior", "ball")


def _check_int(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ConfigError(f"sampler.{name}: must be an integer >= {minimum} (got {value!r})")
    return int(value)


def _check_positive(name: str, value: Any) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.number))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ConfigError(f"sampler.{name}: must be a positive number (got {value!r})")
    return float(value)


def _check_choice(name: str, value: Any, valid: Sequence[str]) -> str:
    if value not in valid:
        raise ConfigError(f"sampler.{name}: unknown value {value!r} (valid: {', '.join(valid)})")
    return value


@dataclasses.dataclass
class SamplerSettings:
    """Settings of the emcee sampler; validated on construction (ConfigError).

    ``jump`` (not a user setting: the posterior driver sets it from the modes a likelihood
    scan found) adds exact mode-jump moves (`moves.ModeJumpMove`) to the move set.
    """

    nwalkers: int = 32
    max_steps: int = 5000
    min_steps: int = 100
    moves: str = "de-snooker"
    seed: int = 0
    n_ensembles: int = 4
    init: str = "prior"
    init_center: Sequence[float] | None = None
    init_scale: float = 1e-3
    check_interval: int = 100
    #: The stop rule (`samplers.stopping`): "ess" (precision) or "tau" (chain length).
    stop: str = "ess"
    #: The "ess" rule's targets: bulk and tail ESS of every parameter, and the 5/95 %
    #: quantiles' Monte Carlo error as a fraction of the posterior sd.
    ess: float = 2000.0
    quantile_mcse: float = 0.05
    tau_factor: float = 50.0
    tau_rtol: float = 0.05
    burn_in: int | None = None
    thin: int = 1
    progress: bool = True
    checkpoint: Path | None = None
    resume: bool = False
    checkpoint_interval: float = 1.0  # s: the most steps a kill -9 loses (writes are batched)
    #: Threads for the likelihood's batches and the ensembles side by side (None: every core;
    #: 1: one core). The draws are the same whatever the count (`vbi_bayes.threads`).
    threads: int | None = None
    jump: GaussianMixture | None = dataclasses.field(default=None, repr=False)

    def __post_init__(self) -> None:
        # DESnookerMove splits the ensemble in 4 groups and needs a walker in each.
        self.nwalkers = _check_int("nwalkers", self.nwalkers, 4)
        self.max_steps = _check_int("max_steps", self.max_steps, 1)
        self.min_steps = _check_int("min_steps", self.min_steps, 1)
        if self.min_steps > self.max_steps:
            raise ConfigError(
                f"sampler.min_steps: must be <= max_steps ({self.max_steps}) (got {self.min_steps})"
            )
        self.moves = _check_choice("moves", self.moves, MOVE_SETS)
        self.seed = _check_int("seed", self.seed, 0)
        self.n_ensembles = _check_int("n_ensembles", self.n_ensembles, 1)
        self.init = _check_choice("init", self.init, INITS)
        if self.init == "ball":
            if self.init_center is None:
                raise ConfigError("sampler.init_center: needed with init = 'ball'")
            try:
                self.init_center = tuple(float(v) for v in self.init_center)
            except (TypeError, ValueError):
                raise ConfigError(
                    f"sampler.init_center: must be a list of numbers (got {self.init_center!r})"
                ) from None
            if not all(math.isfinite(v) for v in self.init_center):
                raise ConfigError(f"sampler.init_center: must be finite (got {self.init_center})")
        elif self.init_center is not None:
            raise ConfigError("sampler.init_center: only used with init = 'ball'")
        self.init_scale = _check_positive("init_scale", self.init_scale)
        self.check_interval = _check_int("check_interval", self.check_interval, 1)
        self.stop = _check_choice("stop", self.stop, STOP_RULES)
        self.ess = _check_positive("ess", self.ess)
        self.quantile_mcse = _check_positive("quantile_mcse", self.quantile_mcse)
        self.tau_factor = _check_positive("tau_factor", self.tau_factor)
        self.tau_rtol = _check_positive("tau_rtol", self.tau_rtol)
        if self.burn_in is not None:
            self.burn_in = _check_int("burn_in", self.burn_in, 0)
            # Every run lasts at least min_steps, so this guarantees that draws remain.
            if self.burn_in >= self.min_steps:
                raise ConfigError(
                    f"sampler.burn_in: must be < min_steps ({self.min_steps}) (got {self.burn_in})"
                )
        self.thin = _check_int("thin", self.thin, 1)
        self.checkpoint_interval = _check_positive("checkpoint_interval",
                                                   self.checkpoint_interval)  # fmt: skip
        self.threads = check_threads(self.threads, "sampler.threads")
        if self.checkpoint is not None:
            self.checkpoint = Path(self.checkpoint)
        if self.resume and self.checkpoint is None:
            raise ConfigError("sampler.resume: needs a checkpoint file")

    def fingerprint(self, priors: PriorSet) -> dict[str, Any]:
        """What determines the chain: a checkpoint may only be resumed with the same."""
        return {
            "free_parameters": list(priors.names),
            "priors": priors.to_spec(),
            "nwalkers": self.nwalkers,
            "n_ensembles": self.n_ensembles,
            "moves": self.moves,
            "mode_jumps": self.jump is not None,
            "seed": self.seed,
            "init": self.init,
            "init_center": None if self.init_center is None else list(self.init_center),
            "init_scale": self.init_scale,
        }

    @property
    def moves_label(self) -> str:
        return self.moves + ("+mode-jump" if self.jump is not None else "")


class LogPosterior:
    """emcee's vectorised log_prob: rows (lp, log_likelihood, log_prior), so that emcee
    stores the last two columns as blobs. Counts the likelihood rows it evaluates."""

    def __init__(self, log_likelihood: LogLikelihood, priors: PriorSet) -> None:
        self.log_likelihood = log_likelihood
        self.priors = priors
        self.evaluations = 0

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        log_prior = self.priors.logpdf(theta)
        log_like = np.full(len(theta), -np.inf)
        inside = np.isfinite(log_prior)
        n_inside = int(inside.sum())
        if n_inside:
            values = np.asarray(self.log_likelihood(theta[inside]), dtype=float)
            if values.shape != (n_inside,):
                raise ValueError(
                    f"log_likelihood returned shape {values.shape} for {n_inside} rows"
                )
            bad = np.isnan(values) | (values == np.inf)
            if bad.any():
                where = theta[inside][bad][0].tolist()
                raise ValueError(f"log_likelihood returned NaN or +inf at theta = {where}")
            log_like[inside] = values
            self.evaluations += n_inside
        return np.column_stack([log_prior + log_like, log_like, log_prior])


@dataclasses.dataclass(eq=False)
class _Ensemble:
    sampler: emcee.EnsembleSampler
    log_post: LogPosterior
    state: emcee.State | np.ndarray  # array: fresh start, not yet checked or evaluated
    # Counted here: asking an HDF backend opens the file, and emcee already does that
    # three times per step.
    steps: int


def _initial_positions(
    priors: PriorSet, settings: SamplerSettings, rng: np.random.Generator
) -> np.ndarray:
    if settings.init == "prior":
        return priors.sample(rng, settings.nwalkers)
    center = np.asarray(settings.init_center)
    if center.shape != (priors.ndim,):
        raise ConfigError(
            f"sampler.init_center: needs {priors.ndim} values ({', '.join(priors.names)}), "
            f"got {center.size}"
        )
    if not np.isfinite(priors.logpdf(center)):
        raise ConfigError(f"sampler.init_center: {center.tolist()} lies outside the prior support")
    # Relative scatter; an exact zero gets an absolute one so the walkers still differ.
    scale = settings.init_scale * np.where(center != 0, np.abs(center), 1.0)
    ball = center + scale * rng.standard_normal((settings.nwalkers, priors.ndim))
    # Open interval: a density may vanish on the bound itself (e.g. lognormal at 0).
    lo, hi = priors.support
    return np.clip(ball, np.nextafter(lo, np.inf), np.nextafter(hi, -np.inf))


def _open_ensemble(
    k: int,
    target: Target,
    settings: SamplerSettings,
    seed: np.random.SeedSequence,
    checkpoint: EmceeCheckpoint | None,
    start: np.ndarray | None,
) -> _Ensemble:
    log_post = LogPosterior(target.log_likelihood, target.priors)
    backend = emcee.backends.Backend() if checkpoint is None else checkpoint.backend(k)
    sampler = emcee.EnsembleSampler(
        settings.nwalkers,
        target.ndim,
        log_post,
        vectorize=True,
        moves=move_set(settings.moves, settings.jump),
        backend=backend,
    )
    if sampler.iteration > 0:
        # Resume: the backend holds the last positions, log-probabilities, blobs and, since
        # emcee saves it with every step, the random state after that step.
        return _Ensemble(sampler, log_post, sampler.get_last_sample(), int(sampler.iteration))
    sampler.reset()  # a group left by a run killed before its first step
    init_seed, mcmc_seed = seed.spawn(2)
    # emcee draws from a legacy RandomState; seed it rather than let it copy numpy's global.
    sampler.random_state = np.random.RandomState(np.random.MT19937(mcmc_seed)).get_state()
    if start is not None:
        positions = start[k * settings.nwalkers : (k + 1) * settings.nwalkers].copy()
    else:
        positions = _initial_positions(target.priors, settings, np.random.default_rng(init_seed))
    return _Ensemble(sampler, log_post, positions, 0)


def _advance(ensembles: list[_Ensemble], target: int, bar: tqdm) -> None:
    """Run every ensemble up to `target` steps, one step each in turn; the ensembles are
    independent, so with several threads they run side by side, each thread stepping its
    share of them in turn (ensemble k on thread k mod threads). Each ensemble's chain is the
    same either way: it draws from its own random state and its likelihood values do not
    depend on what else runs."""
    runs = [
        (
            ens,
            ens.sampler.sample(
                ens.state,
                iterations=target - ens.steps,
                # emcee's check that the walkers span the space is meant for a start: a
                # narrow converged ensemble can fail it.
                skip_initial_state_check=isinstance(ens.state, emcee.State),
            ),
        )
        for ens in ensembles
        if ens.steps < target
    ]
    with warnings.catch_warnings():
        # A walker at log_prob -inf (a start where the likelihood is -inf) proposing another
        # -inf makes emcee compute -inf - -inf: the NaN rejects the move, as it should.
        warnings.filterwarnings(
            "ignore", "invalid value encountered", RuntimeWarning, r"emcee\.moves\."
        )
        lanes = min(threads(), len(runs))
        if lanes <= 1:
            _step_in_turn(runs, ensembles, target, bar, None, None)
            return
        stop, lock = threading.Event(), threading.Lock()
        run_tasks(
            [lambda j=j: _step_in_turn(runs[j::lanes], ensembles, target, bar, stop, lock)
             for j in range(lanes)],
            on_error=stop.set,
        )  # fmt: skip


def _step_in_turn(runs, ensembles, target, bar, stop, lock) -> None:
    """Step the ensembles of `runs` (pairs of ensemble and emcee generator) in turn up to
    `target`; `stop` (set when another thread failed) ends it early; `lock` guards the bar."""
    while runs:
        for ens, run in runs:
            ens.state = next(run)
            ens.steps += 1
        runs = [(ens, run) for ens, run in runs if ens.steps < target]
        if lock is None:
            bar.update(min(ens.steps for ens in ensembles) - bar.n)
        else:
            with lock:
                bar.update(min(ens.steps for ens in ensembles) - bar.n)
            if stop.is_set():
                return


class _StopRule:
    """The ``tau`` rule: convergence checks on the grid check_interval, 2 check_interval, ...,
    max_steps (see `samplers.stopping`)."""

    name = "tau"

    def __init__(
        self, ensembles: list[_Ensemble], settings: SamplerSettings, names: Sequence[str]
    ) -> None:
        self.ensembles = ensembles
        self.settings = settings
        self.names = tuple(names)
        self.ndim = len(self.names)
        self._tau: dict[tuple[int, int], np.ndarray] = {}
        #: steps -> the checks that failed there, in the order of the checks
        self.failed: dict[int, list[str]] = {}

    def first_check(self, steps: int) -> int:
        """The first check at or after `steps` (a resumed run redoes the interrupted one)."""
        c = self.settings.check_interval
        return min(self.settings.max_steps, max(1, math.ceil(steps / c)) * c)

    def next_check(self, steps: int) -> int:
        return min(self.settings.max_steps, steps + self.settings.check_interval)

    def tau(self, k: int, steps: int) -> np.ndarray:
        """Autocorrelation times of ensemble k from its first `steps` steps (cached, so a
        resumed run uses exactly the numbers an uninterrupted one would)."""
        if (k, steps) not in self._tau:
            chain = self.ensembles[k].sampler.get_chain()[:steps]
            self._tau[k, steps] = autocorr_time(chain)
        return self._tau[k, steps]

    def taus(self, steps: int) -> np.ndarray:
        return np.array([self.tau(k, steps) for k in range(len(self.ensembles))])

    def long_enough(self, k: int, steps: int) -> bool:
        """Ensemble k is longer than tau_factor autocorrelation times."""
        tau = self.tau(k, steps)
        return bool(np.all(np.isfinite(tau)) and steps > self.settings.tau_factor * tau.max())

    def settled(self, k: int, steps: int) -> bool:
        """tau of ensemble k changed by less than tau_rtol since the previous check."""
        s = self.settings
        tau = self.tau(k, steps)
        previous_check = (steps - 1) // s.check_interval * s.check_interval
        if previous_check <= 0 or not np.all(np.isfinite(tau)):
            return False
        change = np.abs(tau - self.tau(k, previous_check))
        return bool(np.all(change < s.tau_rtol * tau))

    def burn_in(self, steps: int) -> int:
        if self.settings.burn_in is not None:
            return self.settings.burn_in
        finite = self.taus(steps)
        finite = finite[np.isfinite(finite)]
        return min(math.ceil(2 * finite.max()), steps // 2) if finite.size else steps // 2

    def checks(self, steps: int) -> tuple[dict[str, bool], np.ndarray, np.ndarray]:
        """(checks, R-hat per parameter, stuck walkers (chain indices)) at `steps`."""
        start = self.burn_in(steps)
        theta, lp, _ = chains(self.ensembles, steps, start, self.settings.thin)
        rhat = rhat_across_ensembles(theta, len(self.ensembles))
        stuck = stuck_walkers(lp, self.ndim)
        checks = {
            "min_steps": steps >= self.settings.min_steps,
            **self._length_checks(steps, theta),
            "rhat": bool(np.all(rhat < MAX_R_HAT)),
            "no_stuck_walkers": stuck.size == 0,
        }
        self.failed[steps] = [k for k, ok in checks.items() if not ok]
        return checks, rhat, stuck

    def _length_checks(self, steps: int, theta: np.ndarray) -> dict[str, bool]:
        n = len(self.ensembles)
        return {
            "chain_over_tau": all(self.long_enough(k, steps) for k in range(n)),
            "tau_stable": all(self.settled(k, steps) for k in range(n)),
        }

    def stopped_by(self, steps: int, converged: bool) -> str:
        """Which target stopped the run at `steps` (`stopping.stopped_by`)."""
        before = [s for s in self.failed if s < steps]
        return stopped_by(
            self.name, converged, steps, self.settings.max_steps,
            self.failed[max(before)] if before else [], self.failed.get(steps, []),
        )  # fmt: skip

    def facts(self, steps: int) -> dict[str, Any]:
        return {"stop_rule": self.name}

    def stop(self, checks: dict[str, bool]) -> bool:
        # One ensemble cannot have an R-hat across ensembles: stop on the rest, and let the
        # verdict (checks["rhat"] false) say so.
        needed = [k for k in checks if k != "rhat" or len(self.ensembles) > 1]
        return all(checks[k] for k in needed)

    def max_tau(self, steps: int) -> float:
        taus = self.taus(steps)
        return float(np.nanmax(taus)) if np.any(np.isfinite(taus)) else math.nan


class _PrecisionRule(_StopRule):
    """The ``ess`` rule (`samplers.stopping`): bulk and tail ESS, the quantiles' Monte Carlo
    error, a chain of at least ESS_TAU_FLOOR tau, R-hat and stuck walkers; checks where the
    precision so far predicts the targets are met."""

    name = "ess"

    def __init__(
        self, ensembles: list[_Ensemble], settings: SamplerSettings, names: Sequence[str]
    ) -> None:
        super().__init__(ensembles, settings, names)
        self.targets = PrecisionTargets(settings.ess, settings.quantile_mcse)
        self._precision: dict[int, Precision] = {}

    def first_check(self, steps: int) -> int:
        """The first check at or after `steps`: the schedule replayed from min_steps, so that
        a resumed run checks (and stops) where an uninterrupted one does."""
        s = self.settings
        check = min(s.max_steps, s.min_steps)
        while check < min(steps, s.max_steps):
            checks, _, _ = self.checks(check)
            if self.stop(checks):
                return check
            check = self.next_check(check)
        return check

    def next_check(self, steps: int) -> int:
        s = self.settings
        shortfall = self.precision(steps).shortfall(self.targets)
        return next_precision_check(steps, self.burn_in(steps), shortfall, s.check_interval,
                                    s.max_steps)  # fmt: skip

    def precision(self, steps: int, theta: np.ndarray | None = None) -> Precision:
        """The precision of the draws kept at `steps` (cached)."""
        if steps not in self._precision:
            if theta is None:
                theta = chains(self.ensembles, steps, self.burn_in(steps), self.settings.thin)[0]
            self._precision[steps] = precision(theta, len(self.ensembles), self.names)
        return self._precision[steps]

    def long_enough(self, k: int, steps: int) -> bool:
        tau = self.tau(k, steps)
        return bool(np.all(np.isfinite(tau)) and steps > ESS_TAU_FLOOR * tau.max())

    def _length_checks(self, steps: int, theta: np.ndarray) -> dict[str, bool]:
        n = len(self.ensembles)
        return {
            **self.precision(steps, theta).checks(self.targets),
            "chain_over_tau": all(self.long_enough(k, steps) for k in range(n)),
        }

    def stopped_by(self, steps: int, converged: bool) -> str:
        before = [s for s in self.failed if s < steps]
        return stopped_by(
            self.name, converged, steps, self.settings.max_steps,
            self.failed[max(before)] if before else [], self.failed.get(steps, []),
            self.targets, self.precision(steps),
        )  # fmt: skip

    def facts(self, steps: int) -> dict[str, Any]:
        return {
            "stop_rule": self.name,
            "ess_target": self.targets.ess,
            "quantile_mcse_target": self.targets.quantile_mcse,
            "precision": self.precision(steps).to_json(),
        }


def _progress_postfix(
    rule: _StopRule, steps: int, checks: dict[str, bool], rhat: np.ndarray
) -> dict[str, str]:
    """Progress toward the stop rule: the smallest ESS (of the target) or the chain length in
    tau (of tau_factor), the worst R-hat across ensembles, and how many of the checks pass."""
    if isinstance(rule, _PrecisionRule):
        p = rule.precision(steps)
        least = np.nanmin(np.concatenate([p.ess_bulk, p.ess_tail, [np.inf]]))
        postfix = {"ESS": f"{least:.0f}/{rule.targets.ess:g}" if np.isfinite(least) else "-"}
    else:
        tau = rule.max_tau(steps)
        postfix = {
            "chain/tau": f"{steps / tau:.0f}/{rule.settings.tau_factor:g}" if tau > 0 else "-"
        }
    if rhat.size and np.all(np.isfinite(rhat)):
        postfix["R-hat"] = f"{float(np.max(rhat)):.3f}"
    postfix["checks"] = f"{sum(checks.values())}/{len(checks)}"
    return postfix


def chains(
    ensembles: list[_Ensemble], steps: int, start: int, thin: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chains (chain = ensemble * nwalkers + walker, draw, ...) of positions, lp and blobs."""

    def stack(arrays: list[np.ndarray]) -> np.ndarray:
        # emcee's arrays are (step, walker, ...): walkers become chains.
        return np.concatenate([np.swapaxes(a[start:steps:thin], 0, 1) for a in arrays])

    samplers = [ens.sampler for ens in ensembles]
    return (
        stack([s.get_chain() for s in samplers]),
        stack([s.get_log_prob() for s in samplers]),
        stack([s.get_blobs() for s in samplers]),
    )


def _json_float(value: float) -> float | None:
    # JSON has no NaN; a missing tau (chain too short or stuck) becomes null.
    return float(value) if math.isfinite(value) else None


def _per_name(names: Sequence[str], values: np.ndarray) -> dict[str, float | None]:
    return {name: _json_float(v) for name, v in zip(names, values, strict=True)}


class EmceeSampler:
    """Ensemble MCMC with emcee; see the module docstring."""

    name = "emcee"
    library = ("emcee", emcee.__version__)
    markov_chains = True
    #: Its options are the run's own `SamplerSettings` (``[inference.sampler]``).
    options_table = "sampler"

    def settings(self, options: Mapping[str, Any] | SamplerSettings) -> SamplerSettings:
        if isinstance(options, SamplerSettings):
            return options
        return SamplerSettings(**options)

    def check(self, target: Target, settings: SamplerSettings) -> None:
        """Refuse too few walkers (before the MAP fit and the scan, which take a while)."""
        if settings.nwalkers < 2 * target.ndim:
            raise ConfigError(
                f"sampler.nwalkers: {target.ndim} parameters need at least {2 * target.ndim} "
                f"walkers (got {settings.nwalkers})"
            )

    def prepare(
        self, settings: SamplerSettings, scan: Any, priors: PriorSet, init: str, seed: int
    ) -> tuple[SamplerSettings, np.ndarray | None]:
        """Plain emcee: with init "fit", the walkers start in a ball around the scan's MAP
        (unless the settings ask for another start)."""
        if init == "fit" and settings.init == "prior":
            settings = dataclasses.replace(settings, init="ball", init_center=tuple(scan.center))
        return settings, None

    def modes(self, result: SamplerResult) -> None:
        return None

    def run(
        self,
        target: Target,
        settings: SamplerSettings,
        *,
        seed: int,
        checkpoint: Path | None = None,
        resume: bool = False,
        progress: bool = True,
        start: np.ndarray | None = None,
    ) -> SamplerResult:
        start_time = time.perf_counter()
        self.check(target, settings)
        if start is not None:
            start = np.asarray(start, float)
            if start.shape != (settings.n_ensembles * settings.nwalkers, target.ndim):
                raise ValueError(f"start must be (n_ensembles * nwalkers, ndim), not {start.shape}")
        store = None
        if checkpoint is not None:
            fingerprint = {**settings.fingerprint(target.priors), "seed": seed,
                           **target.fingerprint}  # fmt: skip
            if start is not None:
                fingerprint["start_sha256"] = hashlib.sha256(start.tobytes()).hexdigest()
            store = EmceeCheckpoint(Path(checkpoint), fingerprint, resume,
                                    flush_s=settings.checkpoint_interval)  # fmt: skip
        else:
            require_resumable(None, resume)
        # Children 0..K-1 seed the ensembles (child K: the prior group, see posterior.tree).
        seeds = np.random.SeedSequence(seed).spawn(settings.n_ensembles + 1)
        ensembles = [
            _open_ensemble(k, target, settings, seeds[k], store, start)
            for k in range(settings.n_ensembles)
        ]
        previous = (0, 0.0) if store is None else store.previous_totals

        def totals() -> tuple[int, float]:
            return (
                previous[0] + sum(ens.log_post.evaluations for ens in ensembles),
                previous[1] + time.perf_counter() - start_time,
            )

        rule = (_PrecisionRule if settings.stop == "ess" else _StopRule)(
            ensembles, settings, target.names
        )
        steps = rule.first_check(max(ens.steps for ens in ensembles))
        with (
            using_threads(settings.threads),
            tqdm(
                total=settings.max_steps,
                initial=min(ens.steps for ens in ensembles),
                unit="step",
                desc="sampling",
                disable=not progress,
            ) as bar,
        ):
            try:
                while True:
                    _advance(ensembles, steps, bar)
                    checks, rhat, stuck = rule.checks(steps)
                    bar.set_postfix(_progress_postfix(rule, steps, checks, rhat))
                    if rule.stop(checks) or steps >= settings.max_steps:
                        # An early stop ends the bar at 100 %, not at steps / max_steps.
                        bar.total = bar.n
                        bar.refresh()
                        break
                    steps = rule.next_check(steps)
            finally:
                # Also on Ctrl-C or an error, so that a resumed run reports all the work done.
                if store is not None:
                    store.record(*totals())
        return self._result(target, settings, rule, steps, checks, rhat, stuck, totals())

    def _result(
        self,
        target: Target,
        settings: SamplerSettings,
        rule: _StopRule,
        steps: int,
        checks: dict[str, bool],
        rhat: np.ndarray,
        stuck: np.ndarray,
        totals: tuple[int, float],
    ) -> SamplerResult:
        """The SamplerResult of the run at `steps`: draws after burn-in, checks and facts."""
        ensembles = rule.ensembles
        names = target.names
        burn_in = rule.burn_in(steps)
        theta, _, blobs = chains(ensembles, steps, burn_in, settings.thin)
        taus = rule.taus(steps)
        # max over ensembles that have a tau at all (all-NaN columns stay NaN, no warning)
        tau_max = np.where(np.isfinite(taus), taus, -np.inf).max(axis=0)
        warnings_ = []
        if stuck.size:
            warnings_.append(
                f"run: {stuck.size} walker(s) stuck far below the others in log-probability "
                f"for the whole second half (chains {', '.join(map(str, stuck[:8]))}"
                f"{', ...' if stuck.size > 8 else ''}): a mode the sampler cannot leave"
            )
        if len(ensembles) == 1:
            warnings_.append(
                "run: one ensemble, so no R-hat across independent ensembles: the verdict "
                "needs n_ensembles >= 2 (default 4)"
            )
        evaluations, wall_s = totals
        return SamplerResult(
            sampler=self.name,
            draws=theta,
            log_likelihood=blobs[..., 0],
            log_prior=blobs[..., 1],
            n_ensembles=len(ensembles),
            converged=all(checks.values()),
            checks=checks,
            warnings=warnings_,
            facts={
                "nwalkers": settings.nwalkers,
                "steps": [steps] * len(ensembles),
                "burn_in": burn_in,
                "thin": settings.thin,
                "moves": settings.moves_label,
                "tau": _per_name(names, tau_max),
                "tau_per_ensemble": [_per_name(names, row) for row in taus],
                "acceptance_fraction": np.concatenate(
                    [ens.sampler.acceptance_fraction for ens in ensembles]
                ).tolist(),
                "rhat_ensembles": _per_name(names, rhat),
                "stuck_walkers": stuck.tolist(),
                **rule.facts(steps),
                "stopped_by": rule.stopped_by(steps, all(checks.values())),
            },
            evaluations=evaluations,
            wall_s=wall_s,
        )


class ModeJumpSampler(EmceeSampler):
    """emcee informed by the likelihood scan: the walkers of every ensemble start in the modes
    found (in proportion to their Laplace masses, with init "fit") and a fifth of the moves
    are exact mode jumps (`moves.ModeJumpMove`), so walkers move between modes and the mode
    masses come out right. Its result names emcee, the library that ran it. It is the MCMC
    that `auto` (`samplers.auto`) falls back to, and was auto itself before auto chose."""

    name = "mcmc"

    def prepare(
        self, settings: SamplerSettings, scan: Any, priors: PriorSet, init: str, seed: int
    ) -> tuple[SamplerSettings, np.ndarray | None]:
        from vbi_bayes.samplers.modes import mode_starts

        if not scan.modes:
            return settings, None
        settings = dataclasses.replace(settings, jump=mode_mixture(scan.modes, priors))
        start = None
        if init == "fit":
            start = mode_starts(scan.modes, priors, settings.n_ensembles, settings.nwalkers, seed)
        return settings, start

    def run(self, target: Target, settings: SamplerSettings, **run: Any) -> SamplerResult:
        result = super().run(target, settings, **run)
        result.sampler = "emcee"
        result.facts["strategy"] = "mcmc: modes from a likelihood scan, mode-jump moves"
        return result


SAMPLER = EmceeSampler()
MCMC = ModeJumpSampler()
