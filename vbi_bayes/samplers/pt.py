"""Parallel tempering (sampler ``pt``): eryn's tempered affine-invariant ensemble.

Each ensemble runs ``ntemps`` copies of ``nwalkers`` walkers, copy i sampling
prior x likelihood^beta_i (beta_0 = 1, the posterior; by default the hottest beta is 0, the
prior itself, so that every mode the prior reaches is visited). Neighbouring temperatures swap
walkers, which carries walkers between modes that a single ensemble cannot cross. During the
burn-in the ladder adapts (Vousden, Farr & Mandel 2016, as eryn implements it) towards equal
swap acceptance between neighbours; afterwards it is frozen, so the kept draws come from a
fixed Markov chain. The posterior draws are the cold chain after the burn-in, one chain per
cold walker, ensemble-major.

Convergence (each a check of `SamplerResult.checks`, all on the kept part of the cold chain):
``min_steps`` reached; ``chain_over_tau``: its length exceeds ``tau_factor`` (50) times the
largest integrated autocorrelation time (emcee's estimator, averaged over walkers);
``tau_stable``: tau changed by less than ``tau_rtol`` since the previous check;
``swap_acceptance``: every pair of neighbouring temperatures accepted at least
``min_swap_acceptance`` of the proposed swaps.

Checkpoint: an HDF5 file of our own (eryn's backend stores neither the ladder's adaptation
clock nor numpy's global random state, which eryn's swaps and ensemble splits draw from):
per ensemble the cold chain, the swap counts, and the full state after the last saved step
(all temperatures, ladder, both random states), so that a resumed run continues bit for bit.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import emcee
import h5py
import numpy as np
from tqdm.auto import tqdm

from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers.base import SamplerDefaults, SamplerResult, Target, check_fingerprint
from vbi_bayes.samplers.options import check_bool, check_int, check_number, settings_from_options

NAME = "pt"
_BRANCH = "model_0"  # eryn's name of the single parameter block
_FINGERPRINT_ATTR = "vbi_bayes_pt"
_TOTALS_ATTR = "vbi_bayes_totals"  # JSON [evaluations, wall_s] of all sessions so far


@dataclasses.dataclass
class PTSettings:
    """Options of the pt sampler (validated on construction; ConfigError names the key).

    ladder: explicit temperatures (1 first, increasing, ``inf`` allowed last), instead of
    ntemps and Tmax (a geometric ladder of ntemps, eryn's spacing for the dimension, with
    Tmax = inf by default: the hottest chain samples the prior). burn_in defaults to
    min_steps // 2; the ladder adapts only during it (adapt).
    """

    nwalkers: int = 32
    ntemps: int | None = None
    Tmax: float | None = None
    ladder: Sequence[float] | None = None
    adapt: bool = True
    min_steps: int = 1000
    max_steps: int = 20000
    burn_in: int | None = None
    check_interval: int = 100
    n_ensembles: int = 1
    thin: int = 1
    tau_factor: float = 50.0
    tau_rtol: float = 0.05
    min_swap_acceptance: float = 0.1

    def __post_init__(self) -> None:
        self.nwalkers = check_int(NAME, "nwalkers", self.nwalkers, 4)
        if self.ladder is not None:
            if self.ntemps is not None or self.Tmax is not None:
                raise ConfigError(f"{NAME}.ladder: give either ladder or ntemps/Tmax, not both")
            self.ladder = _checked_ladder(self.ladder)
        else:
            self.ntemps = check_int(NAME, "ntemps", 10 if self.ntemps is None else self.ntemps, 2)
            if self.Tmax is not None and self.Tmax != math.inf:
                self.Tmax = check_number(NAME, "Tmax", self.Tmax, low=1.0)
        self.adapt = check_bool(NAME, "adapt", self.adapt)
        self.max_steps = check_int(NAME, "max_steps", self.max_steps, 2)
        self.min_steps = check_int(NAME, "min_steps", self.min_steps, 2)
        if self.min_steps > self.max_steps:
            raise ConfigError(
                f"{NAME}.min_steps: must be <= max_steps ({self.max_steps}) (got {self.min_steps})"
            )
        if self.burn_in is None:
            self.burn_in = self.min_steps // 2
        self.burn_in = check_int(NAME, "burn_in", self.burn_in, 0)
        if self.burn_in >= self.min_steps:
            raise ConfigError(
                f"{NAME}.burn_in: must be < min_steps ({self.min_steps}) (got {self.burn_in})"
            )
        self.check_interval = check_int(NAME, "check_interval", self.check_interval, 1)
        self.n_ensembles = check_int(NAME, "n_ensembles", self.n_ensembles, 1)
        self.thin = check_int(NAME, "thin", self.thin, 1)
        self.tau_factor = check_number(NAME, "tau_factor", self.tau_factor)
        self.tau_rtol = check_number(NAME, "tau_rtol", self.tau_rtol)
        self.min_swap_acceptance = check_number(
            NAME, "min_swap_acceptance", self.min_swap_acceptance, high=1.0
        )

    def betas(self, ndim: int) -> np.ndarray:
        """Initial inverse temperatures, 1 first."""
        if self.ladder is not None:
            return 1.0 / np.asarray(self.ladder, dtype=float)
        from eryn.moves.tempering import make_ladder

        tmax = math.inf if self.Tmax is None else self.Tmax
        return make_ladder(ndim, ntemps=self.ntemps, Tmax=tmax)

    def chain_fingerprint(self, ndim: int) -> dict[str, Any]:
        """What determines the chain (a checkpoint resumes only with the same)."""
        return {
            "nwalkers": self.nwalkers,
            "betas": self.betas(ndim).tolist(),
            "adapt": self.adapt,
            "burn_in": self.burn_in,
            "n_ensembles": self.n_ensembles,
        }


def _checked_ladder(ladder: Any) -> tuple[float, ...]:
    try:
        temps = tuple(float(t) for t in ladder)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{NAME}.ladder: must be a list of temperatures (got {ladder!r})"
        ) from None
    if len(temps) < 2 or temps[0] != 1.0:
        raise ConfigError(f"{NAME}.ladder: at least two temperatures, the first 1 (got {temps})")
    if any(math.isnan(t) for t in temps) or any(
        b <= a for a, b in zip(temps, temps[1:], strict=False)
    ):
        raise ConfigError(f"{NAME}.ladder: temperatures must increase (got {temps})")
    if any(math.isinf(t) for t in temps[:-1]):
        raise ConfigError(f"{NAME}.ladder: only the last temperature may be inf (got {temps})")
    return temps


class _ErynPrior:
    """The PriorSet as eryn wants a prior: ``logpdf(x (n, ndim))`` and a ``key_order``."""

    def __init__(self, priors: PriorSet) -> None:
        self.priors = priors
        self.key_order = list(range(priors.ndim))

    def logpdf(self, x: np.ndarray) -> np.ndarray:
        return self.priors.logpdf(x)


class _CountingLikelihood:
    """The target's log-likelihood, counting rows; -inf becomes -1e300, eryn's own "no
    likelihood" value (it refuses an infinite log-likelihood in a starting state).

    An exception (Ctrl-C included) is held back, not raised through eryn (whose wrapper
    prints every walker's position first): the rest of the step sees -1e300 and `raise_held`
    raises it once the step returns, before the step is recorded.
    """

    def __init__(self, log_likelihood) -> None:
        self.log_likelihood = log_likelihood
        self.evaluations = 0
        self.held: BaseException | None = None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(x)
        if self.held is not None:
            return np.full(len(x), -1e300)
        try:
            values = np.asarray(self.log_likelihood(x), dtype=float)
            if values.shape != (len(x),):
                raise ValueError(f"log_likelihood returned shape {values.shape} for {len(x)} rows")
            if np.isnan(values).any():
                raise ValueError(f"log_likelihood returned NaN at theta = {x[np.isnan(values)][0]}")
        except BaseException as err:  # re-raised by raise_held once the step returns
            self.held = err
            return np.full(len(x), -1e300)
        self.evaluations += len(x)
        return np.maximum(values, -1e300)

    def raise_held(self) -> None:
        if self.held is not None:
            err, self.held = self.held, None
            raise err


@dataclasses.dataclass(eq=False)
class _Ensemble:
    """One tempered ensemble, its cold-chain record and its last complete step."""

    sampler: Any  # eryn.EnsembleSampler
    state: Any  # eryn.State (or None before the first evaluation)
    global_random: tuple  # numpy's global RandomState state, which eryn draws from too
    chain: list[np.ndarray]  # per step: cold positions (nwalkers, ndim)
    log_like: list[np.ndarray]
    log_prior: list[np.ndarray]
    swaps: list[np.ndarray]  # per step: accepted swaps per neighbouring pair
    saved_steps: int = 0  # steps already in the checkpoint file
    # After the last complete step (an interrupted step has advanced some of them):
    # random state, ladder, its adaptation clock and the acceptance counts.
    snapshot: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def steps(self) -> int:
        return len(self.chain)

    def swap_acceptance(self, start: int, stop: int) -> np.ndarray:
        nwalkers = self.chain[0].shape[0]
        return np.sum(self.swaps[start:stop], axis=0) / (nwalkers * (stop - start))


@contextlib.contextmanager
def _global_random(ens: _Ensemble) -> Iterator[None]:
    """Run with numpy's global random state set to the ensemble's own, then restore it."""
    # eryn draws its swap and split permutations from the legacy global generator.
    outer = np.random.get_state()  # noqa: NPY002
    np.random.set_state(ens.global_random)  # noqa: NPY002
    try:
        yield
        ens.global_random = np.random.get_state()  # noqa: NPY002
    finally:
        np.random.set_state(outer)  # noqa: NPY002


def _legacy_state(seed: np.random.SeedSequence) -> tuple:
    return np.random.RandomState(np.random.MT19937(seed)).get_state()


class _NumpyWithIn1d:
    """numpy as eryn 1.2.6's ensemble module expects it: that module calls ``np.in1d``,
    which numpy 2.4 removed (``np.isin`` is the same function). Given to that module only."""

    in1d = staticmethod(np.isin)

    def __getattr__(self, name: str) -> Any:
        return getattr(np, name)


def _make_sampler(target: Target, settings: PTSettings, likelihood: _CountingLikelihood):
    import eryn.ensemble
    from eryn.ensemble import EnsembleSampler
    from eryn.moves import StretchMove

    if not hasattr(np, "in1d"):
        eryn.ensemble.np = _NumpyWithIn1d()

    return EnsembleSampler(
        settings.nwalkers,
        target.ndim,
        likelihood,
        {_BRANCH: _ErynPrior(target.priors)},
        tempering_kwargs={
            "betas": settings.betas(target.ndim),
            "adaptive": settings.adapt,
            # eryn counts one adaptation per step: the ladder is frozen after the burn-in.
            "stop_adaptation": settings.burn_in,
        },
        moves=StretchMove(a=2.0),
        vectorize=True,
    )


def _start_positions(
    target: Target, settings: PTSettings, ntemps: int, start: np.ndarray | None, rng
) -> np.ndarray:
    """(ntemps, nwalkers, ndim) starting positions: prior draws, or the rows of `start` in
    a random order of the ensemble's own (so ensembles start differently), cycled over every
    temperature's walkers; repeats get a small jitter so that no two walkers coincide."""
    shape = (ntemps, settings.nwalkers)
    if start is None:
        return target.priors.sample(rng, ntemps * settings.nwalkers).reshape(*shape, -1)
    start = np.asarray(start, dtype=float)
    if start.ndim != 2 or start.shape[1] != target.ndim or len(start) == 0:
        raise ConfigError(f"{NAME}: start must be (n, {target.ndim}) positions, got {start.shape}")
    if not np.all(np.isfinite(target.priors.logpdf(start))):
        raise ConfigError(f"{NAME}: a start position lies outside the prior support")
    order = rng.permutation(len(start))
    rows = start[order[np.arange(ntemps * settings.nwalkers) % len(start)]].reshape(*shape, -1)
    spread = np.ptp(start, axis=0)
    scale = 1e-4 * np.where(spread > 0, spread, np.maximum(np.abs(start).max(axis=0), 1e-3))
    repeat = (np.arange(ntemps * settings.nwalkers) >= len(start)).reshape(shape)
    jitter = scale * rng.standard_normal(rows.shape) * repeat[..., None]
    lo, hi = target.priors.support
    return np.clip(rows + jitter, np.nextafter(lo, np.inf), np.nextafter(hi, -np.inf))


class _Checkpoint:
    """Our HDF5 checkpoint: per ensemble group the cold chain and the last state."""

    def __init__(self, path: Path, fingerprint: dict[str, Any], resume: bool) -> None:
        self.path = path
        self.totals = (0, 0.0)
        if path.exists() and not resume:
            raise ConfigError(
                f"checkpoint file '{path}' exists: pass --resume to continue it, or delete it"
            )
        if path.exists():
            try:
                with h5py.File(path, "r") as f:
                    saved = json.loads(f.attrs[_FINGERPRINT_ATTR])
                    evaluations, wall_s = json.loads(f.attrs.get(_TOTALS_ATTR, "[0, 0]"))
            except (OSError, KeyError, ValueError) as err:
                raise DataError(
                    f"checkpoint file '{path}' is not a pt checkpoint ({err})"
                ) from None
            check_fingerprint(path, saved, fingerprint)
            self.totals = (int(evaluations), float(wall_s))
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            with h5py.File(path, "w") as f:
                f.attrs[_FINGERPRINT_ATTR] = json.dumps(fingerprint)

    def load(self, k: int, ens: _Ensemble) -> bool:
        """Fill `ens` from group k; False when the file holds no step of it yet."""
        from eryn.state import State

        with h5py.File(self.path, "r") as f:
            group = f.get(f"ensemble_{k}")
            if group is None or int(group.attrs["steps"]) == 0:
                return False
            steps = int(group.attrs["steps"])
            for name in ("chain", "log_like", "log_prior", "swaps"):
                getattr(ens, name).extend(np.asarray(group[name][:steps]))
            ens.state = State(
                {_BRANCH: np.asarray(group["coords"])[:, :, None, :]},
                log_like=np.asarray(group["state_log_like"]),
                log_prior=np.asarray(group["state_log_prior"]),
                betas=np.asarray(group["betas"]),
            )
            ens.sampler.random_state = _read_random(group["random_sampler"])
            ens.global_random = _read_random(group["random_global"])
            ens.sampler.temperature_control.time = int(group.attrs["adapt_time"])
            ens.sampler.moves[0].accepted = np.asarray(group["accepted"])
        ens.saved_steps = steps
        ens.snapshot = _snapshot(ens.sampler, ens.state)
        return True

    def save(self, ensembles: list[_Ensemble], evaluations: int, wall_s: float) -> None:
        with h5py.File(self.path, "a") as f:
            for k, ens in enumerate(ensembles):
                if ens.steps == 0:
                    continue
                group = f.require_group(f"ensemble_{k}")
                snap = ens.snapshot
                for name in ("chain", "log_like", "log_prior", "swaps"):
                    rows = np.asarray(getattr(ens, name)[ens.saved_steps :])
                    if len(rows) == 0:
                        continue
                    if name not in group:
                        group.create_dataset(
                            name, data=rows, maxshape=(None, *rows.shape[1:]), chunks=True
                        )
                    else:
                        group[name].resize(ens.steps, axis=0)
                        group[name][ens.saved_steps :] = rows
                for name, value in (
                    ("coords", snap["coords"]),
                    ("state_log_like", snap["log_like"]),
                    ("state_log_prior", snap["log_prior"]),
                    ("betas", snap["betas"]),
                    ("accepted", snap["accepted"]),
                ):
                    if name in group:
                        del group[name]
                    group[name] = np.asarray(value)
                _write_random(group, "random_sampler", snap["random"])
                _write_random(group, "random_global", ens.global_random)
                group.attrs["adapt_time"] = snap["adapt_time"]
                group.attrs["steps"] = ens.steps  # last: a torn write leaves the old count
                ens.saved_steps = ens.steps
            f.attrs[_TOTALS_ATTR] = json.dumps([evaluations, wall_s])


def _write_random(group: h5py.Group, name: str, state: tuple) -> None:
    if name in group:
        del group[name]
    data = group.create_dataset(name, data=np.asarray(state[1], dtype=np.uint32))
    data.attrs["pos"], data.attrs["has_gauss"], data.attrs["cached_gaussian"] = state[2:5]


def _read_random(data: h5py.Dataset) -> tuple:
    a = data.attrs
    return (
        "MT19937",
        np.asarray(data),
        int(a["pos"]),
        int(a["has_gauss"]),
        float(a["cached_gaussian"]),
    )


def _autocorr_time(chain: np.ndarray) -> np.ndarray:
    """emcee's integrated autocorrelation time per parameter of (step, walker, ndim)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return emcee.autocorr.integrated_time(chain, tol=0, quiet=True)


class _Convergence:
    """The pt verdict on the kept cold chain, on the grid check_interval, 2 check_interval..."""

    def __init__(self, ensembles: list[_Ensemble], settings: PTSettings) -> None:
        self.ensembles = ensembles
        self.settings = settings
        self._tau: dict[tuple[int, int], np.ndarray] = {}

    def tau(self, k: int, steps: int) -> np.ndarray:
        burn = self.settings.burn_in
        if steps - burn < 2:
            return np.full(self.ensembles[k].chain[0].shape[1], math.nan)
        if (k, steps) not in self._tau:
            self._tau[k, steps] = _autocorr_time(np.asarray(self.ensembles[k].chain[burn:steps]))
        return self._tau[k, steps]

    def checks(self, steps: int) -> dict[str, bool]:
        s = self.settings
        previous = (steps - 1) // s.check_interval * s.check_interval
        over, stable, swaps = [], [], []
        for k, ens in enumerate(self.ensembles):
            tau, before = self.tau(k, steps), self.tau(k, previous)
            finite = bool(np.all(np.isfinite(tau)))
            over.append(finite and steps - s.burn_in > s.tau_factor * tau.max())
            stable.append(
                finite
                and previous > s.burn_in
                and bool(np.all(np.abs(tau - before) < s.tau_rtol * tau))
            )
            if steps > s.burn_in:
                swaps.append(ens.swap_acceptance(s.burn_in, steps).min() >= s.min_swap_acceptance)
        return {
            "min_steps": steps >= s.min_steps,
            "chain_over_tau": all(over),
            "tau_stable": all(stable),
            "swap_acceptance": bool(swaps) and all(swaps),
        }


class PTSampler(SamplerDefaults):
    """Parallel tempering with eryn (see the module docstring)."""

    name = NAME
    markov_chains = True

    def defaults_from(self, common: Any) -> dict[str, Any]:
        """The verdict needs R-hat across independent ensembles: K of them, as for emcee."""
        return {"n_ensembles": common.n_ensembles}

    @property
    def library(self) -> tuple[str, str]:
        """(name, version) of the library behind the sampler."""
        import eryn

        return "eryn", eryn.__version__

    def settings(self, options: Mapping[str, Any]) -> PTSettings:
        return settings_from_options(PTSettings, NAME, options)

    def run(
        self,
        target: Target,
        settings: PTSettings,
        *,
        seed: int,
        checkpoint: Path | None = None,
        resume: bool = False,
        progress: bool = True,
        start: np.ndarray | None = None,
    ) -> SamplerResult:
        t0 = time.perf_counter()
        if settings.nwalkers < 2 * target.ndim:
            raise ConfigError(
                f"{NAME}.nwalkers: {target.ndim} parameters need at least {2 * target.ndim} "
                f"walkers (got {settings.nwalkers})"
            )
        fingerprint = {
            "sampler": NAME,
            **target.fingerprint,
            "settings": settings.chain_fingerprint(target.ndim),
            "seed": seed,
        }
        store = None if checkpoint is None else _Checkpoint(Path(checkpoint), fingerprint, resume)
        likelihood = _CountingLikelihood(target.log_likelihood)
        seeds = np.random.SeedSequence(seed).spawn(settings.n_ensembles)
        ensembles = []
        for k, ens_seed in enumerate(seeds):
            init_seed, mcmc_seed, global_seed = ens_seed.spawn(3)
            sampler = _make_sampler(target, settings, likelihood)
            sampler.random_state = _legacy_state(mcmc_seed)
            ens = _Ensemble(sampler, None, _legacy_state(global_seed), [], [], [], [])
            if store is None or not store.load(k, ens):
                from eryn.state import State

                rng = np.random.default_rng(init_seed)
                positions = _start_positions(target, settings, sampler.ntemps, start, rng)
                ens.state = State({_BRANCH: positions[:, :, None, :]})
            ensembles.append(ens)
        previous = (0, 0.0) if store is None else store.totals

        def totals() -> tuple[int, float]:
            return previous[0] + likelihood.evaluations, previous[1] + time.perf_counter() - t0

        rule = _Convergence(ensembles, settings)
        steps = min(ens.steps for ens in ensembles)
        checks: dict[str, bool] = {}
        with tqdm(
            total=settings.max_steps,
            initial=steps,
            unit="step",
            desc=NAME,
            disable=not progress,
        ) as bar:
            try:
                runs = [
                    ens.sampler.sample(
                        ens.state, iterations=settings.max_steps - ens.steps, store=False
                    )
                    for ens in ensembles
                ]
                # The first check at or after the saved steps: a resumed run redoes the
                # check it was interrupted before (or after), and so stops where it would have.
                c = settings.check_interval
                steps = min(settings.max_steps, max(1, math.ceil(steps / c)) * c)
                while True:
                    _advance(ensembles, runs, likelihood, steps, bar)
                    checks = rule.checks(steps)
                    if store is not None:
                        store.save(ensembles, *totals())
                    if all(checks.values()) or steps >= settings.max_steps:
                        break
                    steps = min(settings.max_steps, steps + c)
            finally:
                # Also on Ctrl-C or an error: the last complete step of every ensemble.
                if store is not None:
                    store.save(ensembles, *totals())
        return _result(ensembles, rule, settings, steps, checks, totals(), target)


def _advance(
    ensembles: list[_Ensemble],
    runs: list,
    likelihood: _CountingLikelihood,
    target_steps: int,
    bar: tqdm,
) -> None:
    """Step every ensemble to `target_steps`, one step each in turn."""
    while min(ens.steps for ens in ensembles) < target_steps:
        for ens, run in zip(ensembles, runs, strict=True):
            if ens.steps >= target_steps:
                continue
            with _global_random(ens):
                state = next(run)
                likelihood.raise_held()  # inside: the failed step leaves no random state
            _record(ens, state)
        bar.update(min(ens.steps for ens in ensembles) - bar.n)


def _record(ens: _Ensemble, state) -> None:
    ens.state = state
    ens.snapshot = _snapshot(ens.sampler, state)
    ens.chain.append(state.branches_coords[_BRANCH][0, :, 0, :].copy())
    ens.log_like.append(state.log_like[0].copy())
    ens.log_prior.append(state.log_prior[0].copy())
    ens.swaps.append(np.asarray(ens.sampler.temperature_control.swaps_accepted, dtype=float))


def _snapshot(sampler, state) -> dict[str, Any]:
    control = sampler.temperature_control
    return {
        # copies: eryn updates the state object of a step in place during the next one
        "coords": state.branches_coords[_BRANCH][:, :, 0, :].copy(),
        "log_like": state.log_like.copy(),
        "log_prior": state.log_prior.copy(),
        "random": sampler.random_state,
        "betas": control.betas.copy(),
        "adapt_time": int(control.time),
        "accepted": sampler.moves[0].accepted.copy(),
    }


def _json_float(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _result(
    ensembles: list[_Ensemble],
    rule: _Convergence,
    settings: PTSettings,
    steps: int,
    checks: dict[str, bool],
    totals: tuple[int, float],
    target: Target,
) -> SamplerResult:
    burn, thin = settings.burn_in, settings.thin

    def by_chain(name: str) -> np.ndarray:
        # (step, walker, ...) per ensemble -> (ensemble * walker, draw, ...)
        return np.concatenate(
            [np.swapaxes(np.asarray(getattr(e, name)[burn:steps:thin]), 0, 1) for e in ensembles]
        )

    taus = np.array([rule.tau(k, steps) for k in range(len(ensembles))])
    tau = np.where(np.isfinite(taus), taus, -np.inf).max(axis=0)
    swap = [e.swap_acceptance(burn, steps) for e in ensembles]
    betas = [e.sampler.temperature_control.betas for e in ensembles]
    n = settings.nwalkers
    accepted = np.concatenate([e.sampler.moves[0].accepted[0] for e in ensembles])
    facts = {
        "steps": [steps] * len(ensembles),  # per ensemble, as every MCMC sampler reports it
        "burn_in": burn,
        "thin": thin,
        "nwalkers": n,
        "ntemps": len(betas[0]),
        "tau": {name: _json_float(t) for name, t in zip(target.names, tau, strict=True)},
        "chain_over_tau": _json_float((steps - burn) / tau.max()) if tau.max() > 0 else None,
        "tau_factor": settings.tau_factor,
        "swap_acceptance": [a.tolist() for a in swap],
        "swap_acceptance_min": float(min(a.min() for a in swap)),
        "min_swap_acceptance": settings.min_swap_acceptance,
        "betas": [b.tolist() for b in betas],
        "acceptance_fraction": (accepted / steps).tolist(),
    }
    warnings = []
    if not checks.get("chain_over_tau", False) or not checks.get("tau_stable", False):
        warnings.append(
            f"{NAME}: after {steps} steps the kept cold chain is "
            f"{facts['chain_over_tau'] or 0:.1f} autocorrelation times long (needs "
            f"{settings.tau_factor:g}, tau stable to {settings.tau_rtol:g}): run longer "
            "(max_steps)"
        )
    if not checks.get("swap_acceptance", False):
        k, pair = min(
            ((k, int(np.argmin(a))) for k, a in enumerate(swap)), key=lambda kp: swap[kp[0]][kp[1]]
        )
        warnings.append(
            f"{NAME}: swaps between temperatures {pair} and {pair + 1} accepted "
            f"{swap[k][pair]:.3f} < {settings.min_swap_acceptance:g}: the ladder is too sparse, "
            "add temperatures (ntemps)"
        )
    return SamplerResult(
        sampler=NAME,
        draws=by_chain("chain"),
        log_likelihood=by_chain("log_like"),
        log_prior=by_chain("log_prior"),
        n_ensembles=len(ensembles),
        converged=all(checks.values()) and bool(checks),
        checks=checks,
        warnings=warnings,
        facts=facts,
        evaluations=totals[0],
        wall_s=totals[1],
    )


SAMPLER = PTSampler()
