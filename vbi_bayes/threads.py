"""Threads over batches of parameter sets: every core, the same numbers whatever their count.

The compiled kernels behind a log-likelihood (the fast bridge solver, the noise filters) are
numba functions that release the GIL (``nogil=True``), so threads that evaluate different
parameter sets of a batch run side by side. Two rules keep the results bit for bit identical
whatever the thread count:

* a batch is always cut the same way (`chunk_bounds`: a function of its length only, each cut
  on a multiple of `ALIGN` sets, the lane groups of the compiled kernels), and the thread
  count only decides how many pieces run at once. One thread evaluates the same pieces one
  after the other. Never a sum inside one set is split;
* work that is already running on a pool thread (an emcee ensemble advanced side by side with
  another, `run_side_by_side`) evaluates its pieces itself, one after the other, so that no
  more threads than asked for are busy and no pool waits on itself.

The thread count: `set_threads` / `using_threads` (``--threads``, ``[inference.emcee]
threads``), else the environment variable ``VBI_BAYES_THREADS``, else every core this process
may run on. 1 is the one-core behaviour.

While several pool threads are busy (`run_tasks` with more than one), the BLAS libraries
(OpenBLAS, MKL, BLIS: threadpoolctl's ``user_api="blas"``) run on one thread
(`one_blas_thread`, from the main thread), and the user's setting is back afterwards: BLAS
threads inside the pool's threads oversubscribe the cores. The command line sets
``OPENBLAS_NUM_THREADS`` etc. to 1 before numpy loads; this protects the Python API too
(``vb.sample(...)`` in a notebook, numpy already imported).
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np
from threadpoolctl import ThreadpoolController

from vbi_bayes.errors import ConfigError

#: Cuts fall on multiples of this many sets: the lane groups of the fast bridge solver (16)
#: and of the noise filters (8), so that every group holds the same sets however a batch is
#: cut, and a set's numbers never depend on its neighbours.
ALIGN = 16
#: A batch shorter than 2 MIN_CHUNK sets is not cut (the Python layer of a call costs about
#: as much as a few sets, so smaller pieces would waste what the threads gain).
MIN_CHUNK = 64
#: The most pieces a batch is cut into (the most threads it can keep busy).
MAX_CHUNKS = 16
ENV = "VBI_BAYES_THREADS"

_setting: int | None = None
_local = threading.local()
_pool: ThreadPoolExecutor | None = None
_pool_key: tuple[int, int] = (0, 0)  # (pid, workers) of _pool
_pool_lock = threading.Lock()
# `one_blas_thread`'s scan of the BLAS libraries with the size of sys.modules when made (a
# library loaded since, e.g. scipy's own OpenBLAS, comes with new modules: then scan again);
# a scan costs about 1 ms, a limit with it 10 us.
_blas_scan: tuple[int, ThreadpoolController | None] = (-1, None)


def available_cores() -> int:
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover (not Linux)
        return max(1, os.cpu_count() or 1)


def check_threads(value: Any, where: str = "threads") -> int | None:
    """A thread count (an integer >= 1) or None (every core); ConfigError naming `where`."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigError(f"{where}: must be an integer >= 1 (got {value!r})")
    return int(value)


def threads() -> int:
    """The thread count in force (see the module docstring)."""
    if _setting is not None:
        return _setting
    env = os.environ.get(ENV, "").strip()
    if env:
        try:
            return check_threads(int(env), ENV) or 1
        except ValueError:
            raise ConfigError(f"{ENV}: must be an integer >= 1 (got {env!r})") from None
    return available_cores()


def set_threads(n: int | None) -> None:
    """Set the thread count for this process (None: back to the default)."""
    global _setting
    _setting = check_threads(n)


@contextlib.contextmanager
def using_threads(n: int | None) -> Iterator[None]:
    """The thread count `n` inside the block (None: leave it as it is)."""
    global _setting
    if n is None:
        yield
        return
    previous, _setting = _setting, check_threads(n)
    try:
        yield
    finally:
        _setting = previous


def chunk_bounds(n: int) -> list[tuple[int, int]]:
    """How a batch of n sets is cut: [(start, stop), ...], a function of n only."""
    if n < 2 * MIN_CHUNK:
        return [(0, n)]
    pieces = min(MAX_CHUNKS, n // MIN_CHUNK)
    size = -(-n // pieces)
    size = -(-size // ALIGN) * ALIGN
    return [(a, min(a + size, n)) for a in range(0, n, size)]


def _blas_controller() -> ThreadpoolController:
    global _blas_scan
    if _blas_scan[0] != len(sys.modules) or _blas_scan[1] is None:
        _blas_scan = (len(sys.modules), ThreadpoolController())
    return _blas_scan[1]


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """BLAS on one thread inside the block (threadpoolctl, ``user_api="blas"``), the setting
    before it back after it. In the main thread only: a count that another thread sets (and
    its restore) did not reach the other threads (OpenBLAS 0.3.34, numpy's and scipy's,
    measured), so elsewhere the setting is left as it is (a Dask worker's thread: its nanny
    sets OMP_NUM_THREADS etc. to 1 already)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    with _blas_controller().limit(limits=1, user_api="blas"):
        yield


def _in_worker() -> bool:
    return getattr(_local, "worker", False)


def _marked[T](task: Callable[[], T]) -> T:
    """Run `task` as pool work: nested batches inside it run their pieces in turn."""
    before = _in_worker()
    _local.worker = True
    try:
        return task()
    finally:
        _local.worker = before


def _executor(workers: int) -> ThreadPoolExecutor:
    """The shared pool of `workers` threads (a new one after a fork or another count)."""
    global _pool, _pool_key
    key = (os.getpid(), workers)
    with _pool_lock:
        if _pool is None or _pool_key != key:
            if _pool is not None and _pool_key[0] == key[0]:
                _pool.shutdown(wait=False)
            _pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="vbi-bayes")
            _pool_key = key
    return _pool


def run_tasks[T](
    tasks: Sequence[Callable[[], T]], on_error: Callable[[], None] | None = None
) -> list[T]:
    """Results of independent `tasks`, in order, on up to `threads()` threads (the caller's
    one of them). A task that raises: `on_error` is called (to tell the others to stop), every
    task started is waited for, and the first error is raised."""
    workers = 1 if _in_worker() else min(threads(), len(tasks))
    if workers <= 1:
        return [task() for task in tasks]
    with one_blas_thread():  # several threads busy: BLAS threads would oversubscribe
        return _run_on_pool(tasks, workers, on_error)


def _run_on_pool[T](
    tasks: Sequence[Callable[[], T]], workers: int, on_error: Callable[[], None] | None
) -> list[T]:
    """`run_tasks` on `workers` threads: the caller's and workers - 1 of the pool's."""
    pool = _executor(workers - 1)
    futures: list[Future[T]] = [pool.submit(_marked, task) for task in tasks[1:]]
    results: list[Any] = [None] * len(tasks)
    error: BaseException | None = None
    try:
        results[0] = _marked(tasks[0])
    except BaseException as exc:  # noqa: BLE001 (re-raised below, after the others)
        error = exc
        if on_error is not None:
            on_error()
        for f in futures:
            f.cancel()
    for i, f in enumerate(futures, 1):
        try:
            if not f.cancelled():
                results[i] = f.result()
        except BaseException as exc:  # noqa: BLE001
            if error is None:
                error = exc
                if on_error is not None:
                    on_error()
                for g in futures[i:]:
                    g.cancel()
    if error is not None:
        raise error
    return results


def _join(parts: list[Any]) -> Any:
    if isinstance(parts[0], tuple):
        return tuple(_join([p[i] for p in parts]) for i in range(len(parts[0])))
    if isinstance(parts[0], np.ndarray) and parts[0].ndim >= 1:
        return np.concatenate(parts, axis=0)
    raise TypeError(f"cannot join batch results of type {type(parts[0]).__name__}")


def map_batch(fn: Callable[[np.ndarray], Any], theta: np.ndarray) -> Any:
    """fn over the rows of theta, cut by `chunk_bounds` (pieces side by side on the threads),
    the pieces' results joined along their first axis (arrays, or tuples of arrays)."""
    theta = np.asarray(theta)
    bounds = chunk_bounds(theta.shape[0]) if theta.ndim >= 1 else [(0, 0)]
    if len(bounds) == 1:
        return fn(theta)
    return _join(run_tasks([lambda a=a, b=b: fn(theta[a:b]) for a, b in bounds]))


class BatchThreads:
    """A batched function ((n, d) -> (n, ...)) that runs its pieces on the threads
    (`map_batch`); other attributes are the wrapped function's."""

    def __init__(self, fn: Callable[[np.ndarray], Any]) -> None:
        self.fn = fn

    def __call__(self, theta: np.ndarray) -> Any:
        return map_batch(self.fn, np.atleast_2d(np.asarray(theta, dtype=float)))

    def __getattr__(self, name: str) -> Any:
        if name == "fn":  # not set yet (while unpickling)
            raise AttributeError(name)
        return getattr(self.fn, name)


def threaded(fn: Callable[[np.ndarray], Any]) -> BatchThreads:
    """`fn` cut into pieces on the threads (itself if it already is)."""
    return fn if isinstance(fn, BatchThreads) else BatchThreads(fn)
