"""The preflight of every command: what it checks before any heavy import or computation.

A command first checks its inputs (they exist, are files, no loop of symbolic links), its
outputs (writable, not a folder) and takes their writer's lock (`vbi_bayes.outputs.OutputLock`:
a second writer of the same file is refused, naming the first), then its resources: a Dask
scheduler must answer within `SCHEDULER_TIMEOUT_S`, and a scan, a sampling run or a study must
fit in memory, on disk and in time (`vbi_bayes.resources`: refused with the estimate, or
announced with a warning when long, once the command's other checks have passed and its work
starts: `announce`), as a simulation already is. All of it with the standard
library, the model files (`vbi_bayes.config`) and h5py (to read a dataset's size), no
numerical library besides numpy, so that a refusal takes a fraction of a second
(`benchmarks/bench_startup.py` measures it).

The locks a command takes are held until it ends: `session` (entered by `vbi_bayes.cli.main`
around every command) releases them, whatever way the command ends.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import struct
import sys
import tomllib
import warnings
from collections.abc import Iterator, Sequence
from os import PathLike
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from vbi_bayes.errors import ConfigError
from vbi_bayes.outputs import (
    FIGURE_FORMATS,
    OutputLock,
    check_output_file,
    is_symlink_loop,
)
from vbi_bayes.outputs import input_file as input_file  # the commands' input check, here too

#: How long a Dask scheduler has to answer (s), for --scheduler and --scheduler-file.
SCHEDULER_TIMEOUT_S = 5.0

_LOCKS: list[contextlib.ExitStack] = []
#: Warnings of the run's estimate, printed by `announce` when the work starts.
_PENDING: list[str] = []


@contextlib.contextmanager
def session() -> Iterator[None]:
    """Hold the locks that the command run inside takes; release them all at its end."""
    with contextlib.ExitStack() as stack:
        _LOCKS.append(stack)
        try:
            yield
        finally:
            _LOCKS.remove(stack)
            _PENDING.clear()  # a command that failed before its work: no announcement


def _warn(message: str) -> None:
    """A ``warning: ...`` line on stderr (as `vbi_bayes.cli.base.warn` prints them)."""
    text = " ".join(s.strip() for s in str(message).splitlines() if s.strip())
    print(f"warning: {text}", file=sys.stderr, flush=True)


def lock(path: str | PathLike[str], what: str = "output file") -> None:
    """Take the writer's lock of ``path`` for the rest of the command (outside a `session`,
    as a command function called on its own: nothing to hold it, so no lock)."""
    if not _LOCKS:
        return
    held = OutputLock(path, what)
    note = held.acquire()
    _LOCKS[-1].callback(held.release)
    if note:
        _warn(note)


def output(path: str | PathLike[str] | None, what: str, *, figure: bool = False) -> None:
    """Check an output file (`check_output_file`) and take its lock."""
    if path is None:
        return
    check_output_file(path, what, FIGURE_FORMATS if figure else ())
    lock(path, what)


def same_file(a: str | PathLike[str] | None, b: str | PathLike[str] | None) -> bool:
    return a is not None and b is not None and Path(a).resolve() == Path(b).resolve()


# --------------------------------------------------------------------------- dataset headers

_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"


def _netcdf3_dims(path: Path) -> dict[str, int]:
    """The dimensions of a NetCDF-3 (classic, 64-bit offset or CDF-5) file's header."""
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    version = head[3]
    size = 8 if version == 5 else 4
    fmt = ">q" if size == 8 else ">i"

    def number(at: int) -> tuple[int, int]:
        return struct.unpack_from(fmt, head, at)[0], at + size

    at = 4
    numrecs, at = number(at)
    tag = struct.unpack_from(">i", head, at)[0]
    at += 4
    count, at = number(at)
    dims = {}
    if tag != 0x0A:
        return dims
    for _ in range(count):
        length, at = number(at)
        name = head[at : at + length].decode("utf-8", "replace")
        at += (length + 3) // 4 * 4
        n, at = number(at)
        dims[name] = numrecs if n == 0 else n
    return dims


def record_size(path: str | PathLike[str]) -> int | None:
    """The time samples of a dataset file, read from its header (None if it cannot say: the
    dataset's own reading then gives the reason)."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            magic = fh.read(8)
        if magic[:3] == b"CDF":
            return _netcdf3_dims(p).get("time")
        if magic == _HDF5_MAGIC:
            import h5py

            with h5py.File(p, "r") as f:
                acc = f.get("acceleration")
                return int(acc.shape[0]) if acc is not None and acc.ndim >= 1 else None
    except (OSError, ValueError, KeyError, struct.error, IndexError):
        return None
    return None


def dataset_model_text(path: str | PathLike[str]) -> str | None:
    """The ``model_toml`` attribute of a NetCDF-4 dataset (None if it has none)."""
    try:
        with open(path, "rb") as fh:
            if fh.read(8) != _HDF5_MAGIC:
                return None
        import h5py

        with h5py.File(path, "r") as f:
            text = f.attrs.get("model_toml")
    except (OSError, ValueError, KeyError):
        return None
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    return text if isinstance(text, str) else None


def inference_table(text: str | None) -> dict[str, Any]:
    """The ``[inference]`` table of a model's TOML text ({} if none or unreadable): what the
    cost estimate needs (free parameters, sampler, its settings), before the model is
    validated."""
    if not text:
        return {}
    try:
        table = tomllib.loads(text).get("inference", {})
    except tomllib.TOMLDecodeError:
        return {}
    return table if isinstance(table, dict) else {}


def model_inference(
    model_arg: str | None, overrides: Sequence[str], data: Sequence[Path]
) -> dict[str, Any]:
    """The [inference] table of ``--model`` (a file or preset, with the ``--set`` overrides),
    else of the first dataset's model."""
    if model_arg:
        from vbi_bayes.config import load_model

        return dict(load_model(model_arg, overrides).inference or {})
    return inference_table(dataset_model_text(data[0])) if data else {}


# --------------------------------------------------------------------------- Dask


def _address(text: str, flag: str) -> tuple[str, int] | None:
    """(host, port) of a scheduler address (tcp:// or tls://; None for a transport that has
    no socket to try, e.g. inproc://)."""
    url = urlsplit(text if "://" in text else f"tcp://{text}")
    if url.scheme not in ("tcp", "tls"):
        return None
    try:
        port = url.port
    except ValueError:
        port = None
    if not url.hostname or port is None:
        raise ConfigError(f"{flag} {text}: expected a scheduler address tcp://HOST:PORT")
    return url.hostname, port


def scheduler(address: str | None, scheduler_file: str | None) -> None:
    """A Dask scheduler must be reachable now, within SCHEDULER_TIMEOUT_S; its file must be
    there and name it. ConfigError naming the flag otherwise."""
    if address and scheduler_file:
        raise ConfigError("--scheduler and --scheduler-file: give one of them")
    flag, where = "--scheduler", address
    if scheduler_file:
        flag, path = f"--scheduler-file {scheduler_file}", Path(scheduler_file)
        if is_symlink_loop(path):
            raise ConfigError(f"{flag}: the file is a loop of symbolic links")
        if not path.is_file():
            raise ConfigError(f"{flag}: no such file (the Dask scheduler writes it when it "
                              "starts: dask scheduler --scheduler-file FILE)")  # fmt: skip
        try:
            where = json.loads(path.read_text(encoding="utf-8")).get("address")
        except (OSError, ValueError, AttributeError) as exc:
            raise ConfigError(f"{flag}: not a Dask scheduler file ({exc})") from None
        if not isinstance(where, str) or not where:
            raise ConfigError(f"{flag}: not a Dask scheduler file (no 'address')")
        flag = f"{flag} (scheduler {where})"
    if not where:
        return
    target = _address(where, flag if scheduler_file else f"{flag} {where}")
    if target is None:
        return
    try:
        with socket.create_connection(target, timeout=SCHEDULER_TIMEOUT_S):
            pass
    except OSError as exc:
        reason = "no answer" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        name = flag if scheduler_file else f"{flag} {where}"
        raise ConfigError(f"{name}: cannot reach the Dask scheduler within "
                          f"{SCHEDULER_TIMEOUT_S:g} s ({reason})") from None  # fmt: skip


# --------------------------------------------------------------------------- costs


def check_run(cost, culprit: str, advice: str, **limits: float) -> None:
    """`resources.check_run`: a run that cannot fit is refused now; the warning of a long one
    waits for `announce` (the command's other checks may still refuse it: then it is never
    printed)."""
    from vbi_bayes.resources import check_run as check

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check(cost, culprit, advice, **limits)
    _PENDING.extend(str(w.message) for w in caught)
    if not _LOCKS:  # no session to wait in (a command function called on its own)
        announce()


def announce() -> None:
    """Print the warnings of the run's estimate, once every check has passed and just before
    the work starts."""
    while _PENDING:
        _warn(_PENDING.pop(0))


def positive_int(value: int | None, flag: str, minimum: int = 1) -> None:
    if value is not None and value < minimum:
        raise ConfigError(f"{flag} {value}: must be >= {minimum}")


def env_workers(workers: int | None) -> int:
    """The local processes a study runs on (--workers, default: all cores)."""
    return int(workers) if workers else (os.cpu_count() or 1)
