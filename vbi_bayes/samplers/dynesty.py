"""Nested sampling (sampler ``dynesty``): the evidence log Z and a posterior that needs no start.

dynesty's static sampler shrinks ``nlive`` live points from the whole prior (through the prior
transform, `PriorSet.ppf`) towards the peaks, so every mode the live points see gets its
share of the mass without walkers that must cross between modes. Its stopping criterion is
dynesty's own: the evidence still in the live points, ln(Z + Z_live) - ln(Z), below ``dlogz``;
that is the sampler's check ``dlogz``. The weighted dead (and final live) points are kept in
`SamplerResult.weighted`; ``draws`` are their systematic resampling (dynesty's
``resample_equal``, seeded) into equally weighted draws, one chain per independent run.

Vectorised likelihood: dynesty asks for one point at a time, but proposes ``queue_size``
points at once through a pool's ``map``. The pool here runs those proposals in threads that
park each likelihood request until every running proposal has made one, then evaluates them
all in one vectorised call; the initial live points are evaluated in one call too. The values
do not depend on how the requests are batched (the likelihood treats rows independently).

Checkpoint: dynesty's own file (its pickled sampler, written every ``checkpoint_every``
seconds and at the end); the likelihood is not pickled but re-attached on resume, after the
target's fingerprint is checked. A resumed run continues from the last save with the saved
random state, and so reaches the end an uninterrupted run reaches. With n_runs > 1 run k > 0
uses ``<stem>_run<k><suffix>`` beside the given file.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.samplers.base import SamplerDefaults, SamplerResult, Target, check_fingerprint
from vbi_bayes.samplers.options import check_choice, check_int, check_number, settings_from_options

NAME = "dynesty"
BOUNDS = ("multi", "single", "balls", "cubes", "none")
SAMPLES = ("auto", "unif", "rwalk", "slice", "rslice")


@dataclasses.dataclass
class DynestySettings:
    """Options of the dynesty sampler (validated on construction; ConfigError names the key).

    nlive live points; dlogz the stopping criterion; bound and sample dynesty's bounding and
    sampling methods ('auto': uniform within ellipsoids below 10 dimensions); queue_size the
    batch of proposals evaluated together; n_runs independent runs (one chain each); maxcall
    an optional budget of likelihood evaluations per run (a run stopped by it fails the check).
    """

    nlive: int = 500
    dlogz: float = 0.1
    bound: str = "multi"
    sample: str = "auto"
    queue_size: int = 64
    n_runs: int = 1
    maxcall: int | None = None
    checkpoint_every: float = 60.0

    def __post_init__(self) -> None:
        self.nlive = check_int(NAME, "nlive", self.nlive, 10)
        self.dlogz = check_number(NAME, "dlogz", self.dlogz)
        self.bound = check_choice(NAME, "bound", self.bound, BOUNDS)
        self.sample = check_choice(NAME, "sample", self.sample, SAMPLES)
        self.queue_size = check_int(NAME, "queue_size", self.queue_size, 1)
        self.n_runs = check_int(NAME, "n_runs", self.n_runs, 1)
        if self.maxcall is not None:
            self.maxcall = check_int(NAME, "maxcall", self.maxcall, 1)
        self.checkpoint_every = check_number(NAME, "checkpoint_every", self.checkpoint_every)

    def run_fingerprint(self) -> dict[str, Any]:
        """What determines a run (a checkpoint resumes only with the same)."""
        return {
            "nlive": self.nlive,
            "dlogz": self.dlogz,
            "bound": self.bound,
            "sample": self.sample,
            "queue_size": self.queue_size,
            "n_runs": self.n_runs,
            "maxcall": self.maxcall,
        }


class _Aborted(Exception):
    """A batch was abandoned (an error or Ctrl-C elsewhere): the proposal gives up."""


class BatchingPool:
    """dynesty's pool and log-likelihood at once: ``map`` runs the proposals in threads, and
    each one's calls of the pool as a likelihood wait until every running proposal has
    asked, then all are evaluated in one vectorised call of `log_likelihood`.

    Pickled (in dynesty's checkpoint) it keeps only `fingerprint`, `evaluations` and
    `wall_s`; `attach` gives a restored one its likelihood and threads back.
    """

    def __init__(self, log_likelihood: Callable, size: int, fingerprint: dict[str, Any]) -> None:
        self.size = size
        self.fingerprint = fingerprint
        self.evaluations = 0
        self.wall_s = 0.0
        self.attach(log_likelihood)

    def attach(self, log_likelihood: Callable) -> None:
        self.log_likelihood = log_likelihood
        self._cond = threading.Condition()
        self._local = threading.local()
        self._pending: list[list[Any]] = []  # [x, value, done]
        self._active = 0
        self._abort = False
        self._executor: concurrent.futures.ThreadPoolExecutor | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {"fingerprint": self.fingerprint, "evaluations": self.evaluations,
                "wall_s": self.total_wall_s(), "size": self.size}  # fmt: skip

    def start_clock(self) -> None:
        """Wall time counts from now on top of `wall_s` (earlier sessions)."""
        self._clock = time.perf_counter()

    def total_wall_s(self) -> float:
        clock = getattr(self, "_clock", None)
        return self.wall_s + (0.0 if clock is None else time.perf_counter() - clock)

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.log_likelihood = None

    def evaluate(self, x: np.ndarray) -> np.ndarray:
        """The vectorised likelihood of rows x (n, ndim), counted and checked."""
        values = np.asarray(self.log_likelihood(x), dtype=float)
        if values.shape != (len(x),):
            raise ValueError(f"log_likelihood returned shape {values.shape} for {len(x)} rows")
        if np.isnan(values).any() or (values == np.inf).any():
            bad = x[np.isnan(values) | (values == np.inf)][0]
            raise ValueError(f"log_likelihood returned NaN or +inf at theta = {bad.tolist()}")
        self.evaluations += len(x)
        return values

    def __call__(self, v: np.ndarray) -> float:
        """dynesty's log-likelihood of one point."""
        v = np.asarray(v, dtype=float)
        if not getattr(self._local, "batched", False):
            return float(self.evaluate(v[None])[0])
        slot = [v, None, False]
        with self._cond:
            if self._abort:
                raise _Aborted
            self._pending.append(slot)
            self._flush_if_ready()
            while not slot[2]:
                self._cond.wait()
                if self._abort and not slot[2]:
                    raise _Aborted
        return slot[1]

    def _flush_if_ready(self) -> None:
        """Evaluate the parked requests once every running proposal waits (lock held)."""
        if not self._pending or len(self._pending) < self._active:
            return
        batch, self._pending = self._pending, []
        try:
            values = self.evaluate(np.stack([slot[0] for slot in batch]))
        except BaseException:
            self._abort = True
            self._cond.notify_all()
            raise
        for slot, value in zip(batch, values, strict=True):
            slot[1], slot[2] = float(value), True
        self._cond.notify_all()

    def _task(self, func: Callable, item: Any) -> Any:
        self._local.batched = True
        try:
            return func(item)
        finally:
            with self._cond:
                self._active -= 1
                if not self._abort:
                    self._flush_if_ready()

    def map(self, func: Callable, items: Iterable[Any]) -> list[Any]:
        items = list(items)
        if self._executor is None:
            self._executor = concurrent.futures.ThreadPoolExecutor(self.size, "dynesty")
        results: list[Any] = []
        for first in range(0, len(items), self.size):
            chunk = items[first : first + self.size]
            with self._cond:
                self._active, self._abort = len(chunk), False
            futures = [self._executor.submit(self._task, func, item) for item in chunk]
            try:
                results.extend(future.result() for future in futures)
            except BaseException:
                with self._cond:
                    self._abort = True
                    self._cond.notify_all()
                concurrent.futures.wait(futures)
                raise
        return results

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown()
            self._executor = None


def _run_path(checkpoint: Path, k: int) -> Path:
    return (
        checkpoint
        if k == 0
        else checkpoint.with_name(f"{checkpoint.stem}_run{k}{checkpoint.suffix}")
    )


def _new_sampler(target: Target, settings: DynestySettings, pool: BatchingPool, rng):
    import dynesty

    # Initial live points drawn and evaluated here in one vectorised call.
    u = rng.random((settings.nlive, target.ndim))
    v = target.priors.ppf(u)
    logl = pool.evaluate(v)
    sampler = dynesty.NestedSampler(
        pool,
        target.priors.ppf,
        target.ndim,
        nlive=settings.nlive,
        bound=settings.bound,
        sample=settings.sample,
        rstate=rng,
        pool=pool,
        queue_size=settings.queue_size,
        live_points=(u, v, logl),
        use_pool={"propose_point": True, "prior_transform": False,
                  "loglikelihood": False, "update_bound": False},
    )  # fmt: skip
    # Called directly, not through dynesty's wrapper, which prints the point and a traceback
    # for every failing call (each waiting proposal's, on Ctrl-C).
    sampler.loglikelihood.loglikelihood = pool
    return sampler


def _restore(path: Path, target: Target, pool: BatchingPool):
    import dynesty

    try:
        sampler = dynesty.NestedSampler.restore(str(path), pool=pool)
        saved = sampler.loglikelihood.loglikelihood
    except Exception as err:  # a foreign or damaged file
        raise DataError(f"checkpoint file '{path}' is not a dynesty checkpoint ({err})") from None
    if not isinstance(saved, BatchingPool):
        raise DataError(f"checkpoint file '{path}' was not written by vbi_bayes")
    check_fingerprint(path, saved.fingerprint, pool.fingerprint)
    pool.evaluations, pool.wall_s = saved.evaluations, saved.wall_s
    pool.start_clock()
    sampler.loglikelihood.loglikelihood = pool
    return sampler


def _final_dlogz(results: Any) -> float:
    """dynesty's criterion when it stopped: ln(Z_dead + L_max,live X_last) - ln(Z_dead)."""
    from scipy.special import logsumexp

    nlive = int(results.nlive)
    n_dead = len(results.logl) - nlive
    logz_dead = logsumexp(results.logwt[:n_dead])
    remaining = np.max(results.logl[n_dead:]) + results.logvol[n_dead - 1]
    return float(np.logaddexp(logz_dead, remaining) - logz_dead)


def _one_run(
    k: int,
    target: Target,
    settings: DynestySettings,
    rng_seed: np.random.SeedSequence,
    fingerprint: dict[str, Any],
    checkpoint: Path | None,
    resume: bool,
    progress: bool,
) -> tuple[Any, BatchingPool, list[str]]:
    pool = BatchingPool(target.log_likelihood, settings.queue_size, fingerprint)
    path = None if checkpoint is None else _run_path(checkpoint, k)
    if path is not None and path.exists() and not resume:
        raise ConfigError(
            f"checkpoint file '{path}' exists: pass --resume to continue it, or delete it"
        )
    pool.start_clock()
    try:
        restored = path is not None and path.exists()
        if restored:
            sampler = _restore(path, target, pool)
        else:
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
            sampler = _new_sampler(target, settings, pool, np.random.default_rng(rng_seed))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            # a finished run resumed: dynesty says it will do nothing, which is what we want
            warnings.filterwarnings("ignore", "You are resuming a finished static run")
            sampler.run_nested(
                dlogz=settings.dlogz,
                maxcall=settings.maxcall,
                print_progress=progress,
                checkpoint_file=None if path is None else str(path),
                checkpoint_every=settings.checkpoint_every,
                resume=restored,
            )
        pool.wall_s = pool.total_wall_s()
        pool._clock = None
        # dynesty's own warnings (e.g. inefficient ellipsoid sampling), each once, as ours
        notes = list(dict.fromkeys(str(w.message).split(". ")[0] for w in caught))
        return sampler.results, pool, notes
    finally:
        pool.close()


def _weighted(results: Any, names: tuple[str, ...]) -> xr.Dataset:
    weights = np.exp(results.logwt - results.logz[-1])
    weights /= weights.sum()
    data = {name: ("sample", results.samples[:, i]) for i, name in enumerate(names)}
    data["weight"] = ("sample", weights)
    data["log_likelihood"] = ("sample", np.asarray(results.logl))
    return xr.Dataset(data)


def _equal_draws(weighted: xr.Dataset, rng: np.random.Generator) -> np.ndarray:
    """Indices of a seeded systematic resampling (as many draws as weighted points)."""
    from dynesty.utils import resample_equal

    index = np.arange(weighted.sizes["sample"], dtype=float)[:, None]
    return resample_equal(index, weighted["weight"].values, rstate=rng)[:, 0].astype(int)


class DynestySampler(SamplerDefaults):
    """Static nested sampling with dynesty (see the module docstring)."""

    name = NAME

    @property
    def library(self) -> tuple[str, str]:
        """(name, version) of the library behind the sampler."""
        import dynesty

        return "dynesty", dynesty.__version__

    def settings(self, options: Mapping[str, Any]) -> DynestySettings:
        return settings_from_options(DynestySettings, NAME, options)

    def check(self, target: Target, settings: Any) -> None:
        """Refuse a prior without a prior transform (a population prior's joint columns),
        before the MAP fit and the scan: nested sampling draws through ``priors.ppf``."""
        try:
            target.priors.ppf(np.full(target.ndim, 0.5))
        except ConfigError as exc:
            raise ConfigError(f"sampler {NAME}: {exc}") from None

    def run(
        self,
        target: Target,
        settings: DynestySettings,
        *,
        seed: int,
        checkpoint: Path | None = None,
        resume: bool = False,
        progress: bool = True,
        start: np.ndarray | None = None,  # nested sampling starts from the prior
    ) -> SamplerResult:
        fingerprint = {
            "sampler": NAME,
            **target.fingerprint,
            "settings": settings.run_fingerprint(),
            "seed": seed,
        }
        checkpoint = None if checkpoint is None else Path(checkpoint)
        seeds = np.random.SeedSequence(seed).spawn(settings.n_runs + 1)
        runs = [
            _one_run(k, target, settings, seeds[k], fingerprint, checkpoint, resume, progress)
            for k in range(settings.n_runs)
        ]
        draw_rng = np.random.default_rng(seeds[-1])
        weighted_runs = [_weighted(results, target.names) for results, _, _ in runs]
        chains = []
        for w in weighted_runs:
            pick = _equal_draws(w, draw_rng)
            chains.append((np.column_stack([w[n].values[pick] for n in target.names]),
                           w["log_likelihood"].values[pick]))  # fmt: skip
        n_draw = min(len(theta) for theta, _ in chains)  # equal chain lengths
        draws = np.stack([theta[:n_draw] for theta, _ in chains])
        log_like = np.stack([logl[:n_draw] for _, logl in chains])
        log_z = [float(results.logz[-1]) for results, _, _ in runs]
        log_z_err = [float(results.logzerr[-1]) for results, _, _ in runs]
        dlogz_final = [_final_dlogz(results) for results, _, _ in runs]
        ess = [float(1.0 / np.sum(w["weight"].values ** 2)) for w in weighted_runs]
        # Runs combined by inverse-variance weights of their log Z.
        inv_var = 1.0 / np.maximum(np.square(log_z_err), 1e-300)
        facts = {
            "log_z": float(np.sum(inv_var * log_z) / inv_var.sum()),
            "log_z_err": float(1.0 / math.sqrt(inv_var.sum())),
            "log_z_per_run": log_z,
            "log_z_err_per_run": log_z_err,
            "information": [float(results.information[-1]) for results, _, _ in runs],
            "dlogz": settings.dlogz,
            "dlogz_final": dlogz_final,
            "nlive": settings.nlive,
            "iterations": [int(results.niter) for results, _, _ in runs],
            "ess_kish": ess,
        }
        stopped = [d < settings.dlogz for d in dlogz_final]
        warnings_out = [
            f"{NAME}: run {k} stopped with dlogz {d:.3g} >= {settings.dlogz:g} (maxcall "
            "reached?): the evidence and the posterior tails are incomplete"
            for k, d in enumerate(dlogz_final)
            if not stopped[k]
        ]
        warnings_out += [
            f"{NAME}: run {k}: {note}" for k, (_, _, notes) in enumerate(runs) for note in notes
        ]
        weighted = weighted_runs[0]
        if len(weighted_runs) > 1:
            weighted = xr.concat(weighted_runs, dim="sample")
            weighted["weight"] = weighted["weight"] / len(weighted_runs)
        return SamplerResult(
            sampler=NAME,
            draws=draws,
            log_likelihood=log_like,
            log_prior=target.priors.logpdf(draws),
            n_ensembles=settings.n_runs,
            converged=all(stopped),
            checks={"dlogz": all(stopped)},
            warnings=warnings_out,
            facts=facts,
            evaluations=sum(pool.evaluations for _, pool, _ in runs),
            wall_s=sum(pool.wall_s for _, pool, _ in runs),
            weighted=weighted,
        )


SAMPLER = DynestySampler()
