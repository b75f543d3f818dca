"""Output files: the checks before any work, atomic writes and the writer's lock (and the one
check of an input file, `input_file`, which the preflight and the readers share).

Nothing here imports a numerical library, so that a command checks its outputs first, in a
fraction of a second (`vbi_bayes.cli.preflight`).

- `check_output_file` / `check_output_folder` refuse, before any work, a path that cannot be
  written (a missing folder, a folder in the way, no permission), with an OutputError naming
  it.
- `atomic_path` writes to a temporary file beside the target and renames it over the target
  only on success, so a failure never leaves a half-written file behind.
- `OutputLock` marks a file as being written by one process: the lock file
  ``.NAME.lock`` beside it holds an exclusive ``flock`` (released by the kernel when its
  process ends, kill -9 included) and says who holds it (pid, command, start). A second
  writer gets an OutputError naming the first; a lock file whose process is gone is stale and
  taken over. Where the file system has no ``flock`` (some network mounts), the recorded pid
  decides: a lock whose pid runs on this host is held, else it is stale.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import socket
import stat
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from os import PathLike
from pathlib import Path

from vbi_bayes.errors import DataError, OutputError

try:  # POSIX; elsewhere the pid alone decides
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "FIGURE_FORMATS",
    "OutputLock",
    "atomic_path",
    "check_output_file",
    "check_output_folder",
    "input_file",
    "is_symlink_loop",
    "lock_path",
]

#: The figure formats matplotlib's Agg backend writes (``Figure.canvas
#: .get_supported_filetypes()``), listed here so that checking a figure's name imports no
#: matplotlib.
FIGURE_FORMATS = ("avif", "eps", "gif", "jpeg", "jpg", "pdf", "pgf", "png", "ps", "raw", "rgba",
                  "svg", "svgz", "tif", "tiff", "webp")  # fmt: skip


# --------------------------------------------------------------------------- atomic writes


def _new_file_mode(target: Path) -> int:
    """The mode of the existing target, else 0666 less the umask."""
    with contextlib.suppress(OSError):
        return stat.S_IMODE(target.stat().st_mode)
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path: str | PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success rename it to ``path``.

    On any failure (an exception, Ctrl-C) the temporary file is removed and ``path`` is left as
    it was. The temporary name keeps the suffix of ``path`` so that writers that look at it
    (matplotlib) pick the right format.
    """
    target = Path(path)
    folder = target.parent
    if not folder.is_dir():
        raise FileNotFoundError(
            errno.ENOENT, f"output folder {str(folder)!r} does not exist", str(target)
        )
    if target.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a folder, not a file", str(target))
    try:
        fd, tmp_name = tempfile.mkstemp(
            prefix=f".{target.name}.", suffix=f".tmp{target.suffix}", dir=folder
        )
    except OSError as exc:  # name the target, not the temporary file
        raise type(exc)(exc.errno, exc.strerror, str(target)) from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp makes the file private (0600): give it the mode a plain open() would.
        os.chmod(tmp, _new_file_mode(target))
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


# --------------------------------------------------------------------------- checks


def _probe_folder(folder: Path, target: Path) -> None:
    """Create and remove a file in ``folder``: the one sure test that a write will work."""
    try:
        fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".probe", dir=folder)
    except OSError as exc:
        raise OutputError(
            f"{target}: cannot write in folder '{folder}': {exc.strerror or exc}"
        ) from None
    os.close(fd)
    os.unlink(name)


def is_symlink_loop(path: str | PathLike[str]) -> bool:
    """True if resolving ``path`` runs into a loop of symbolic links (``exists()`` is then
    merely False: a message should say what is wrong)."""
    try:
        os.stat(path)
    except OSError as exc:
        return exc.errno == errno.ELOOP
    return False


def input_file(path: str | PathLike[str], what: str = "dataset file") -> Path:
    """An input file must exist and be a file; a loop of symbolic links is named as such."""
    p = Path(path)
    if is_symlink_loop(p):
        raise DataError(f"{p}: {what} is a loop of symbolic links")
    if not p.exists():
        raise DataError(f"{p}: {what} not found")
    if p.is_dir():
        raise DataError(f"{p}: is a folder, not a {what}")
    return p


def check_output_file(
    path: str | PathLike[str], what: str = "output file", suffixes: Sequence[str] = ()
) -> Path:
    """Refuse, before any work is done, an output file that cannot be written.

    The folder must exist (nothing creates folders silently) and accept a new file; ``path``
    must not be a folder, a read-only file nor a loop of symbolic links; with ``suffixes``, its
    suffix must be one of them (a figure format). Raises OutputError naming the path.
    """
    target = Path(path)
    if is_symlink_loop(target):
        raise OutputError(f"{target}: {what} is a loop of symbolic links")
    if target.is_dir():
        raise OutputError(f"{target}: {what} is a folder; give a file name")
    if suffixes and target.suffix.lower().lstrip(".") not in suffixes:
        raise OutputError(
            f"{target}: {what} needs a suffix that names its format "
            f"({', '.join('.' + s for s in suffixes)})"
        )
    folder = target.parent
    if is_symlink_loop(folder):
        raise OutputError(f"{target}: folder '{folder}' is a loop of symbolic links")
    if not folder.exists():
        raise OutputError(f"{target}: folder '{folder}' does not exist (create it first)")
    if not folder.is_dir():
        raise OutputError(f"{target}: '{folder}' is not a folder")
    if target.exists() and not os.access(target, os.W_OK):
        raise OutputError(f"{target}: {what} exists and is read-only")
    _probe_folder(folder, target)
    return target


def check_output_folder(path: str | PathLike[str], what: str = "output folder") -> Path:
    """Refuse an output folder that cannot be written: a file in the way, a missing parent
    (only the folder itself may be created) or no permission. Raises OutputError."""
    target = Path(path)
    if is_symlink_loop(target):
        raise OutputError(f"{target}: {what} is a loop of symbolic links")
    if target.exists() and not target.is_dir():
        raise OutputError(f"{target}: {what} exists and is not a folder")
    if target.is_dir():
        _probe_folder(target, target / "probe")
        return target
    parent = target.parent
    if not parent.is_dir():
        raise OutputError(f"{target}: folder '{parent}' does not exist (create it first)")
    _probe_folder(parent, target)
    return target


# --------------------------------------------------------------------------- the writer's lock


def lock_path(path: str | PathLike[str]) -> Path:
    """The lock file of an output: ``.NAME.lock`` in the same folder."""
    target = Path(path)
    return target.with_name(f".{target.name}.lock")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    except OSError:
        return False
    return True


def _describe(holder: dict) -> str:
    parts = [f"pid {holder.get('pid', '?')}"]
    if holder.get("host") and holder["host"] != socket.gethostname():
        parts[0] += f" on {holder['host']}"
    if holder.get("command"):
        parts.append(str(holder["command"]))
    if holder.get("since"):
        parts.append(f"since {holder['since']}")
    return ", ".join(parts)


class OutputLock:
    """The exclusive right of this process to write ``path`` (see the module's notes).

    ``acquire()`` raises OutputError if another live process holds it, and returns a note
    (for a warning) when it took over a stale lock, else None; ``release()`` removes the lock
    file. A context manager too.
    """

    def __init__(self, path: str | PathLike[str], what: str = "output file") -> None:
        self.path = Path(path)
        self.what = what
        self.file = lock_path(self.path)
        self._fd: int | None = None

    # the record of the holder
    def _record(self) -> bytes:
        command = " ".join(["vbi-bayes", *sys.argv[1:]])[:200]
        return json.dumps({
            "pid": os.getpid(), "host": socket.gethostname(), "command": command,
            "since": time.strftime("%Y-%m-%d %H:%M:%S"),
        }).encode()  # fmt: skip

    def _read(self, fd: int) -> dict:
        try:
            os.lseek(fd, 0, os.SEEK_SET)
            data = os.read(fd, 4096)
            holder = json.loads(data.decode()) if data.strip() else {}
        except (OSError, ValueError):
            return {}
        return holder if isinstance(holder, dict) else {}

    def _held_error(self, holder: dict) -> OutputError:
        return OutputError(
            f"{self.path}: {self.what} is being written by another process ({_describe(holder)}; "
            f"lock {self.file.name}): wait for it to end, or write another file"
        )

    def acquire(self) -> str | None:
        if self._fd is not None:
            return None
        for _ in range(10):  # a lock file removed between open and flock: try again
            try:
                fd = os.open(self.file, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise OutputError(
                    f"{self.path}: cannot create the lock file {self.file.name}: "
                    f"{exc.strerror or exc}"
                ) from None
            try:
                note = self._lock(fd)
            except BaseException:
                os.close(fd)
                raise
            if note is _RETRY:
                os.close(fd)
                continue
            self._fd = fd
            return note  # type: ignore[return-value]
        raise OutputError(f"{self.path}: cannot take the lock {self.file.name} (it keeps moving)")

    def _lock(self, fd: int) -> object:
        flocked = False
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                flocked = True
            except BlockingIOError:
                raise self._held_error(self._read(fd)) from None
            except OSError as exc:  # no flock here (ENOLCK, EOPNOTSUPP): the pid decides
                if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL):
                    raise
        try:  # the file we locked must still be the lock file
            same = os.path.samestat(os.fstat(fd), os.stat(self.file))
        except FileNotFoundError:
            same = False
        if not same:
            return _RETRY
        holder = self._read(fd)
        pid = holder.get("pid")
        if not flocked and isinstance(pid, int) and pid != os.getpid() and _pid_alive(pid) \
                and holder.get("host") in (None, socket.gethostname()):  # fmt: skip
            raise self._held_error(holder)
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, self._record())
        if holder.get("pid") is not None:
            return f"{self.path}: took over the lock of a writer that is gone ({_describe(holder)})"
        return None

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            with contextlib.suppress(OSError):
                if os.path.samestat(os.fstat(fd), os.stat(self.file)):
                    self.file.unlink()
        finally:
            os.close(fd)  # releases the flock

    def __enter__(self) -> OutputLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


_RETRY = object()
