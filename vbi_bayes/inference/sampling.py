"""Ensemble MCMC (emcee) of a posterior = PriorSet x vectorised log-likelihood.

The layer knows nothing of the physics: it takes any ``log_likelihood(theta (n, d)) -> (n,)``
and returns an ArviZ-style ``xarray.DataTree``. It runs K independent emcee ensembles in
lockstep, checks convergence every ``check_interval`` steps with emcee's integrated
autocorrelation time, and can checkpoint every step to HDF5 and resume bit-for-bit.

Checkpoint file: emcee's HDFBackend group ``ensemble_<k>`` per ensemble (chain, log_prob,
blobs = (log_likelihood, log_prior), accepted, and the random state after each step) plus
root attributes ``vbi_bayes_run`` (JSON of the settings a resume must keep) and the running
totals ``vbi_bayes_evaluations`` and ``vbi_bayes_wall_s``.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import emcee
import h5py
import numpy as np
import xarray as xr
from tqdm.auto import tqdm

import vbi_bayes
from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.inference.priors import PriorSet

LogLikelihood = Callable[[np.ndarray], np.ndarray]


class SnookerMove(emcee.moves.RedBlueMove):
    """Differential-evolution snooker update of ter Braak & Vrugt (2008), Stat. Comput. 18.

    A drop-in for emcee's DESnookerMove, which (emcee 3.1.6) scales the jump by |x - z| and
    halves the exponent of the Jacobian: alone it gives a standard normal in 3-D a variance
    of about 0.78. Here the jump is gamma times the projection of z1 - z2 onto the unit
    vector e along x - z, and the acceptance carries (|x' - z| / |x - z|)^(ndim - 1).
    """

    def __init__(self, gammas: float = 1.7) -> None:
        self.gammas = gammas
        # z, z1 and z2 come one from each of the three groups the walker is not in.
        super().__init__(nsplits=4)

    def get_proposal(
        self, s: np.ndarray, c: list[np.ndarray], random: np.random.RandomState
    ) -> tuple[np.ndarray, np.ndarray]:
        ns = len(s)
        picks = np.stack([group[random.randint(len(group), size=ns)] for group in c], axis=1)
        roles = np.argsort(random.rand(ns, 3), axis=1)  # which pick plays z, z1, z2
        z, z1, z2 = np.take_along_axis(picks, roles[..., None], axis=1).transpose(1, 0, 2)
        delta = s - z
        dist = np.linalg.norm(delta, axis=1)
        moving = dist > 0  # a walker on top of z has no line to move along: it stays
        e = np.divide(delta, dist[:, None], out=np.zeros_like(delta), where=moving[:, None])
        q = s + self.gammas * e * np.sum(e * (z1 - z2), axis=1, keepdims=True)
        # log 0 where a walker is (or lands) on z: that proposal is void or rejected.
        with np.errstate(divide="ignore", invalid="ignore"):
            log_ratio = np.log(np.linalg.norm(q - z, axis=1)) - np.log(dist)
            return q, np.where(moving, (s.shape[1] - 1.0) * log_ratio, 0.0)


MOVES: dict[str, Callable[[], Any]] = {
    # Differential evolution moves between walkers, plus snooker jumps: unlike the stretch
    # move they carry walkers between well separated modes.
    "de-snooker": lambda: [(emcee.moves.DEMove(), 0.8), (SnookerMove(), 0.2)],
    "stretch": lambda: emcee.moves.StretchMove(),
}
INITS = ("prior", "ball")
N_PRIOR_DRAWS = 4000
# Root attributes of the output tree, besides the caller's.
RUN_ATTRS = (
    "vbi_bayes_version",
    "created",
    "free_parameters",
    "priors",
    "nwalkers",
    "n_ensembles",
    "steps",
    "burn_in",
    "thin",
    "moves",
    "seed",
    "tau",
    "tau_per_ensemble",
    "acceptance_fraction",
    "converged",
    "evaluations",
    "wall_s",
)

# Root attributes of the checkpoint file written by this module (emcee owns the groups).
_RUN_ATTR = "vbi_bayes_run"
_EVALUATIONS_ATTR = "vbi_bayes_evaluations"
_WALL_ATTR = "vbi_bayes_wall_s"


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
    """Settings of `run_sampler`; validated on construction (ConfigError)."""

    nwalkers: int = 32
    max_steps: int = 5000
    min_steps: int = 500
    moves: str = "de-snooker"
    seed: int = 0
    n_ensembles: int = 1
    init: str = "prior"
    init_center: Sequence[float] | None = None
    init_scale: float = 1e-3
    check_interval: int = 100
    tau_factor: float = 50.0
    tau_rtol: float = 0.05
    burn_in: int | None = None
    thin: int = 1
    progress: bool = True
    checkpoint: Path | None = None
    resume: bool = False

    def __post_init__(self) -> None:
        # DESnookerMove splits the ensemble in 4 groups and needs a walker in each.
        self.nwalkers = _check_int("nwalkers", self.nwalkers, 4)
        self.max_steps = _check_int("max_steps", self.max_steps, 1)
        self.min_steps = _check_int("min_steps", self.min_steps, 1)
        if self.min_steps > self.max_steps:
            raise ConfigError(
                f"sampler.min_steps: must be <= max_steps ({self.max_steps}) (got {self.min_steps})"
            )
        self.moves = _check_choice("moves", self.moves, tuple(MOVES))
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
            "seed": self.seed,
            "init": self.init,
            "init_center": None if self.init_center is None else list(self.init_center),
            "init_scale": self.init_scale,
        }


class _LogPosterior:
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
    log_post: _LogPosterior
    state: emcee.State | np.ndarray  # array: fresh start, not yet checked or evaluated
    # Counted here: asking an HDF backend opens the file, and emcee already does that
    # three times per step.
    steps: int


class _Checkpoint:
    """The HDF5 checkpoint file: one emcee group per ensemble plus our run metadata."""

    def __init__(self, path: Path, fingerprint: dict[str, Any], resume: bool) -> None:
        self.path = path
        # (evaluations, wall_s) of earlier sessions of this run
        self.previous_totals: tuple[int, float] = (0, 0.0)
        if path.exists() and not resume:
            raise ConfigError(
                f"checkpoint file '{path}' exists: pass --resume to continue it, or delete it"
            )
        if path.exists():
            self._check_resumable(fingerprint)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            with h5py.File(path, "w") as f:
                f.attrs[_RUN_ATTR] = json.dumps(fingerprint)

    def _check_resumable(self, fingerprint: dict[str, Any]) -> None:
        try:
            with h5py.File(self.path, "r") as f:
                saved = json.loads(f.attrs[_RUN_ATTR])
                self.previous_totals = (
                    int(f.attrs.get(_EVALUATIONS_ATTR, 0)),
                    float(f.attrs.get(_WALL_ATTR, 0.0)),
                )
        except (OSError, KeyError, ValueError) as err:
            raise DataError(
                f"checkpoint file '{self.path}' is not a vbi_bayes checkpoint ({err})"
            ) from None
        for key, value in fingerprint.items():
            if saved.get(key) != value:
                raise ConfigError(
                    f"checkpoint file '{self.path}' was written with {key} = "
                    f"{json.dumps(saved.get(key))}, not {json.dumps(value)}: "
                    "restore the setting or delete the file"
                )

    def backend(self, k: int) -> emcee.backends.HDFBackend:
        return emcee.backends.HDFBackend(str(self.path), name=f"ensemble_{k}")

    def record(self, evaluations: int, wall_s: float) -> None:
        """Store the totals so far of this run, earlier sessions included."""
        with h5py.File(self.path, "a") as f:
            f.attrs[_EVALUATIONS_ATTR] = evaluations
            f.attrs[_WALL_ATTR] = wall_s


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
    log_likelihood: LogLikelihood,
    priors: PriorSet,
    settings: SamplerSettings,
    seed: np.random.SeedSequence,
    checkpoint: _Checkpoint | None,
) -> _Ensemble:
    log_post = _LogPosterior(log_likelihood, priors)
    backend = emcee.backends.Backend() if checkpoint is None else checkpoint.backend(k)
    sampler = emcee.EnsembleSampler(
        settings.nwalkers,
        priors.ndim,
        log_post,
        vectorize=True,
        moves=MOVES[settings.moves](),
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
    positions = _initial_positions(priors, settings, np.random.default_rng(init_seed))
    return _Ensemble(sampler, log_post, positions, 0)


def _advance(ensembles: list[_Ensemble], target: int, bar: tqdm) -> None:
    """Run every ensemble up to `target` steps, one step each in turn."""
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
        while runs:
            for ens, run in runs:
                ens.state = next(run)
                ens.steps += 1
            runs = [(ens, run) for ens, run in runs if ens.steps < target]
            bar.update(min(ens.steps for ens in ensembles) - bar.n)


def _autocorr_time(chain: np.ndarray) -> np.ndarray:
    """emcee's integrated autocorrelation time per parameter, NaN where undefined."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return emcee.autocorr.integrated_time(chain, tol=0, quiet=True)


class _Convergence:
    """Convergence rule on the check grid check_interval, 2 check_interval, ..., max_steps."""

    def __init__(self, ensembles: list[_Ensemble], settings: SamplerSettings) -> None:
        self.ensembles = ensembles
        self.settings = settings
        self._tau: dict[tuple[int, int], np.ndarray] = {}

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
            self._tau[k, steps] = _autocorr_time(chain)
        return self._tau[k, steps]

    def settled(self, k: int, steps: int) -> bool:
        s = self.settings
        tau = self.tau(k, steps)
        previous_check = (steps - 1) // s.check_interval * s.check_interval
        if previous_check <= 0 or not np.all(np.isfinite(tau)):
            return False
        change = np.abs(tau - self.tau(k, previous_check))
        return bool(steps > s.tau_factor * tau.max() and np.all(change < s.tau_rtol * tau))

    def converged(self, steps: int) -> bool:
        return steps >= self.settings.min_steps and all(
            self.settled(k, steps) for k in range(len(self.ensembles))
        )

    def max_tau(self, steps: int) -> float:
        taus = np.concatenate([self.tau(k, steps) for k in range(len(self.ensembles))])
        return float(np.nanmax(taus)) if np.any(np.isfinite(taus)) else math.nan


def _json_float(value: float) -> float | None:
    # JSON has no NaN; a missing tau (chain too short or stuck) becomes null.
    return float(value) if math.isfinite(value) else None


def _group_attrs(created: str) -> dict[str, str]:
    """The attributes ArviZ's InferenceData schema asks of every group."""
    return {
        "created_at": created,
        "inference_library": "emcee",
        "inference_library_version": emcee.__version__,
    }


def _dataset(values: Mapping[str, np.ndarray], attrs: dict[str, str]) -> xr.Dataset:
    """A group of (chain, draw) variables."""
    n_chain, n_draw = next(iter(values.values())).shape
    return xr.Dataset(
        {name: (("chain", "draw"), v) for name, v in values.items()},
        coords={"chain": np.arange(n_chain), "draw": np.arange(n_draw)},
        attrs=attrs,
    )


def _by_chain(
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


@dataclasses.dataclass
class _Outcome:
    steps: int
    converged: bool
    taus: np.ndarray  # (K, ndim) at the last step
    evaluations: int
    wall_s: float


def _per_name(names: Sequence[str], values: np.ndarray) -> dict[str, float | None]:
    return {name: _json_float(v) for name, v in zip(names, values, strict=True)}


def _build_tree(
    ensembles: list[_Ensemble],
    priors: PriorSet,
    settings: SamplerSettings,
    outcome: _Outcome,
    prior_seed: np.random.SeedSequence,
    observed: xr.Dataset | None,
) -> xr.DataTree:
    steps, taus = outcome.steps, outcome.taus
    finite = taus[np.isfinite(taus)]
    burn_in = settings.burn_in
    if burn_in is None:
        burn_in = min(math.ceil(2 * finite.max()), steps // 2) if finite.size else steps // 2
    theta, lp, blobs = _by_chain(ensembles, steps, burn_in, settings.thin)

    created = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    group_attrs = _group_attrs(created)
    prior_draws = priors.sample(np.random.default_rng(prior_seed), N_PRIOR_DRAWS)
    groups = {
        "posterior": _dataset(
            {name: theta[..., i] for i, name in enumerate(priors.names)}, group_attrs
        ),
        "sample_stats": _dataset(
            {"lp": lp, "log_likelihood": blobs[..., 0], "log_prior": blobs[..., 1]}, group_attrs
        ),
        "prior": _dataset(
            {name: prior_draws[None, :, i] for i, name in enumerate(priors.names)}, group_attrs
        ),
    }
    if observed is not None:
        groups["observed_data"] = observed
    tree = xr.DataTree.from_dict(groups)
    # max over ensembles that have a tau at all (all-NaN columns stay NaN, without a warning)
    tau_max = np.where(np.isfinite(taus), taus, -np.inf).max(axis=0)
    tree.attrs = {
        "vbi_bayes_version": vbi_bayes.__version__,
        "created": created,
        "free_parameters": json.dumps(list(priors.names)),
        "priors": json.dumps(priors.to_spec()),
        "nwalkers": settings.nwalkers,
        "n_ensembles": settings.n_ensembles,
        "steps": json.dumps([steps] * len(ensembles)),
        "burn_in": burn_in,
        "thin": settings.thin,
        "moves": settings.moves,
        "seed": settings.seed,
        "tau": json.dumps(_per_name(priors.names, tau_max)),
        "tau_per_ensemble": json.dumps([_per_name(priors.names, row) for row in taus]),
        "acceptance_fraction": json.dumps(
            np.concatenate([ens.sampler.acceptance_fraction for ens in ensembles]).tolist()
        ),
        "converged": int(outcome.converged),
        "evaluations": outcome.evaluations,
        "wall_s": outcome.wall_s,
    }
    return tree


def run_sampler(
    log_likelihood: LogLikelihood,
    priors: PriorSet,
    settings: SamplerSettings,
    *,
    attrs: Mapping[str, str | int | float] | None = None,
    observed: xr.Dataset | None = None,
) -> xr.DataTree:
    """Sample the posterior prior x likelihood; return an ArviZ-style DataTree.

    `log_likelihood` maps an array (n, ndim) to (n,) values (-inf allowed) and is called only
    on rows inside the prior support. The tree has groups posterior, sample_stats, prior and
    (when `observed` is given) observed_data; its root attributes (`RUN_ATTRS`) describe the
    run, and every key of `attrs` is added to them.
    """
    start_time = time.perf_counter()
    extra_attrs = dict(attrs or {})
    clash = sorted(set(extra_attrs) & set(RUN_ATTRS))
    if clash:
        raise ValueError(f"attrs may not redefine the run attributes {clash}")
    for key, value in extra_attrs.items():
        # what NetCDF attributes hold; structured values belong in JSON strings
        if (
            not isinstance(key, str)
            or isinstance(value, bool)
            or not isinstance(value, (str, int, float))
        ):
            raise ValueError(f"attrs[{key!r}] must be a str, int or float (got {value!r})")
    if settings.nwalkers < 2 * priors.ndim:
        raise ConfigError(
            f"sampler.nwalkers: {priors.ndim} parameters need at least {2 * priors.ndim} "
            f"walkers (got {settings.nwalkers})"
        )
    checkpoint = None
    if settings.checkpoint is not None:
        checkpoint = _Checkpoint(settings.checkpoint, settings.fingerprint(priors), settings.resume)
    # Children 0..K-1 seed the ensembles, child K the draws of the prior group.
    seeds = np.random.SeedSequence(settings.seed).spawn(settings.n_ensembles + 1)
    ensembles = [
        _open_ensemble(k, log_likelihood, priors, settings, seeds[k], checkpoint)
        for k in range(settings.n_ensembles)
    ]
    previous = (0, 0.0) if checkpoint is None else checkpoint.previous_totals

    def totals() -> tuple[int, float]:
        return (
            previous[0] + sum(ens.log_post.evaluations for ens in ensembles),
            previous[1] + time.perf_counter() - start_time,
        )

    rule = _Convergence(ensembles, settings)
    steps = rule.first_check(max(ens.steps for ens in ensembles))
    with tqdm(
        total=settings.max_steps,
        initial=min(ens.steps for ens in ensembles),
        unit="step",
        desc="sampling",
        disable=not settings.progress,
    ) as bar:
        try:
            while True:
                _advance(ensembles, steps, bar)
                converged = rule.converged(steps)
                bar.set_postfix({"max tau": f"{rule.max_tau(steps):.1f}"})
                if converged or steps >= settings.max_steps:
                    break
                steps = rule.next_check(steps)
        finally:
            # Also on Ctrl-C or an error, so that a resumed run reports all the work done.
            if checkpoint is not None:
                checkpoint.record(*totals())

    taus = np.array([rule.tau(k, steps) for k in range(len(ensembles))])
    outcome = _Outcome(steps, converged, taus, *totals())
    tree = _build_tree(ensembles, priors, settings, outcome, seeds[-1], observed)
    tree.attrs.update(extra_attrs)
    return tree
