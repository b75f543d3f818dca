"""Running the replicates of a study: in this process, on a local process pool, or on Dask.

The design (model included) goes to each worker once: as the pool's initializer argument, or
in a Dask worker plugin; the tasks carry only (level, replicate). Each worker warms the numba
kernels once (a simulation and one evaluation of every likelihood and of J on the base
model) before its first replicate. The driver writes every result as it arrives, atomically,
into the part folder (`store.PartStore`), so a killed run (driver or worker) loses at most the
replicates in flight, and rerunning the same command resumes where it stopped.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from distributed.diagnostics.plugin import WorkerPlugin
from tqdm.auto import tqdm

from vbi_bayes.errors import ConfigError
from vbi_bayes.study.design import StudyDesign
from vbi_bayes.study.replicate import run_replicate
from vbi_bayes.study.store import PartStore, merge_parts, write_study

__all__ = ["run_study", "warm_up"]

#: How long to try to reach a Dask scheduler (the command's preflight has found it reachable
#: within `vbi_bayes.cli.preflight.SCHEDULER_TIMEOUT_S` already).
CONNECT_TIMEOUT = "10s"
#: Seconds between rewrites of STUDY.nc from the parts while a study runs.
MERGE_INTERVAL_S = 300.0

# The worker's copy of the design, set once per worker process (pool initializer or plugin).
_WORKER: dict[str, Any] = {}


def warm_up(design: StudyDesign) -> float:
    """Compile or load every numba kernel a replicate uses; returns the seconds it took."""
    from vbi_bayes.identify.inverse import InverseProblem, Measurement
    from vbi_bayes.physics.vehicle import build_vehicle
    from vbi_bayes.posterior.build import build_posterior
    from vbi_bayes.simulation import simulate

    start = time.perf_counter()
    model = design.replicate_model(max(design.levels), 0)
    ds = simulate(model, warn=False).to_dataset()
    theta = np.ones((2, len(design.free)))
    for lik in design.likelihoods:
        build_posterior(ds, model, design.settings_for(lik)).log_posterior(theta)
    meas = Measurement.from_dataset(ds, build_vehicle(model.vehicle).dof_names)
    InverseProblem(meas, model, design.free).objective(theta)
    return time.perf_counter() - start


def _install(design: StudyDesign, keep_posteriors: Path | None) -> None:
    _WORKER.update(design=design, keep=keep_posteriors, warm_s=warm_up(design))


#: Seconds between a pool worker's checks that its driver is still there.
PARENT_POLL_S = 0.5


def _exit_with_parent(parent: int) -> None:
    """End this worker process once its driver is gone: after a kill -9 of the driver the
    worker would otherwise finish a replicate that nobody records (its part is written by the
    driver), holding a core for minutes."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="vbi-bayes-parent-watch", daemon=True).start()


def _install_pool_worker(design: StudyDesign, keep_posteriors: Path | None, parent: int) -> None:
    _exit_with_parent(parent)
    _install(design, keep_posteriors)


def _run_key(key: tuple[float, int]) -> dict[str, Any]:
    """A task: one replicate, by key, with the design installed in this worker."""
    if "design" not in _WORKER:
        raise RuntimeError("study worker not initialised (the design plugin is missing)")
    return run_replicate(_WORKER["design"], key[0], key[1], _WORKER["keep"])


class StudyWorkerPlugin(WorkerPlugin):
    """Installs the design in every Dask worker (present and future) and warms it up."""

    name = "vbi-bayes-study"

    def __init__(self, design: StudyDesign, keep_posteriors: Path | None) -> None:
        self.design = design
        self.keep_posteriors = keep_posteriors

    def setup(self, worker) -> None:
        _install(self.design, self.keep_posteriors)


def _inline(design, keys, keep, on_result) -> None:
    _install(design, keep)
    for key in keys:
        on_result(_run_key(key))


#: Thread pools of the numerical libraries, one thread per worker process: each worker runs one
#: replicate at a time, and BLAS threads of several processes would oversubscribe the cores
#: (Dask's nanny sets the same for its workers); VBI_BAYES_THREADS: this package's own
#: (`vbi_bayes.threads`: the likelihood's batches, the emcee ensembles side by side).
SINGLE_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                     "VBI_BAYES_THREADS")  # fmt: skip


@contextlib.contextmanager
def _single_threaded_children() -> Iterator[None]:
    """Processes started inside the block inherit one-thread settings (unless set already)."""
    added = [k for k in SINGLE_THREAD_ENV if k not in os.environ]
    os.environ.update({k: "1" for k in added})
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _pool(design, keys, keep, on_result, workers: int) -> None:
    # "spawn": a clean interpreter per worker (no inherited threads or locks); the design is
    # pickled once per worker as the initializer's argument.
    ctx = multiprocessing.get_context("spawn")
    with (
        _single_threaded_children(),
        concurrent.futures.ProcessPoolExecutor(
            max_workers=workers,
            mp_context=ctx,
            initializer=_install_pool_worker,
            initargs=(design, keep, os.getpid()),
        ) as pool,
    ):
        futures = [pool.submit(_run_key, key) for key in keys]
        try:
            for fut in concurrent.futures.as_completed(futures):
                on_result(fut.result())
        except BaseException:
            # Ctrl-C or a failure: the replicates in flight cannot be recorded any more, so
            # stop their workers now instead of waiting for them (shutdown would). The
            # executor has no public way to do that before Python 3.14 (terminate_workers).
            processes = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                process.terminate()
            raise


def _dask(design, keys, keep, on_result, scheduler: str | None, scheduler_file: str | None):
    from distributed import Client, as_completed  # the whole client: only --scheduler needs it

    try:
        client = Client(scheduler, scheduler_file=scheduler_file, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError, ValueError) as exc:
        where = scheduler or scheduler_file
        raise ConfigError(f"study --scheduler: cannot connect to {where} ({exc})") from None
    with client:
        client.register_plugin(StudyWorkerPlugin(design, keep))
        # pure=False: a task is a key, not a value; retries: a lost worker's task runs again.
        futures = client.map(_run_key, list(keys), pure=False, retries=2)
        try:
            for fut in as_completed(futures):
                on_result(fut.result())
        finally:
            client.cancel(futures)


def run_study(
    design: StudyDesign,
    output: str | os.PathLike[str],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    scheduler_file: str | None = None,
    keep_posteriors: str | os.PathLike[str] | None = None,
    progress: bool = True,
    on_result: Callable[[dict[str, Any]], None] | None = None,
    retry_failed: bool = False,
) -> xr.Dataset:
    """Run every replicate of `design` that is not done yet; write and return STUDY.nc.

    workers: local processes (default: all cores; 1 runs in this process); scheduler: a Dask
    scheduler address (tcp://HOST:PORT) or scheduler_file: its JSON file (then `workers` is
    ignored). keep_posteriors: a folder for each posterior's draws (or grid points).
    retry_failed: also run again the done replicates with a failed posterior
    (`PartStore.is_failed`; their parts are replaced); by default they count as done.
    """
    output = Path(output)
    if scheduler and scheduler_file:
        raise ConfigError("study: give --scheduler or --scheduler-file, not both")
    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise ConfigError(f"study --workers: must be >= 1, got {workers}")
    keep, made = None, False
    if keep_posteriors is not None:  # its parent must exist: only the folder itself is made
        keep = Path(keep_posteriors).resolve()
        if not keep.parent.is_dir():
            raise ConfigError(f"study --keep-posteriors {keep_posteriors}: folder "
                              f"'{keep.parent}' does not exist (create it first)")  # fmt: skip
        made = not keep.exists()
        keep.mkdir(exist_ok=True)
    try:
        store = PartStore(output, design)
    except BaseException:
        _remove_if_empty(keep, made)
        raise
    keys = [key for key in design.keys()
            if not store.is_done(*key) or (retry_failed and store.is_failed(*key))]  # fmt: skip
    total = len(design.keys())
    recorded = [0]  # replicates this run stored

    with tqdm(total=total, initial=total - len(keys), unit="replicate", desc="study",
              disable=not progress, smoothing=0.1) as bar:  # fmt: skip
        last_merge = [time.monotonic()]

        def finished(result: dict[str, Any]) -> None:
            store.write(result)
            recorded[0] += 1
            bar.update(1)
            if on_result is not None:
                on_result(result)
            # A long study's STUDY.nc grows while it runs, not only at the end.
            if time.monotonic() - last_merge[0] > MERGE_INTERVAL_S:
                write_study(merge_parts(store), output)
                last_merge[0] = time.monotonic()

        try:
            if not keys:
                pass
            elif scheduler or scheduler_file:
                _dask(design, keys, keep, finished, scheduler, scheduler_file)
            elif workers == 1 or len(keys) == 1:
                _inline(design, keys, keep, finished)
            else:
                _pool(design, keys, keep, finished, min(workers, len(keys)))
        except BaseException:
            # Ctrl-C or a failure: STUDY.nc shows what is done so far; a run that failed
            # before its first replicate leaves nothing behind (no parts folder, no STUDY.nc,
            # no empty --keep-posteriors folder).
            if not store.discard_if_unused() and recorded[0]:
                write_study(merge_parts(store), output)
            if not recorded[0]:
                _remove_if_empty(keep, made)
            raise
        write_study(merge_parts(store), output)
    return merge_parts(store)


def _remove_if_empty(folder: Path | None, made: bool) -> None:
    """Remove a folder this run made, if nothing was put in it."""
    if folder is not None and made:
        with contextlib.suppress(OSError):
            folder.rmdir()
