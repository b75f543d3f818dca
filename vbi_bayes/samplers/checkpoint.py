"""What every sampler's checkpoint shares: the resume rules, Ctrl-C deferred while a file is
written, and the run's prelude stored beside the checkpoint.

Prelude (``FILE.prelude.json`` beside the sampler's checkpoint FILE, whatever the sampler):
what was computed before sampling (the MAP fit, the likelihood scan and the modes it found),
stored so that a resume continues from exactly the same start instead of recomputing it, with
the target's fingerprint (data sha256, likelihood, free parameters, priors).
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.io import atomic_path
from vbi_bayes.samplers.base import check_fingerprint


def require_resumable(path: Path | None, resume: bool) -> None:
    """--resume needs a checkpoint file that exists; a fresh run needs none there."""
    if resume and path is None:
        raise ConfigError("sampler.resume: needs a checkpoint file")
    if resume and not Path(path).exists():
        raise ConfigError(f"checkpoint file '{path}' does not exist: nothing to resume")
    if not resume and path is not None and Path(path).exists():
        raise ConfigError(
            f"checkpoint file '{path}' exists: pass --resume to continue it, or delete it"
        )


@contextlib.contextmanager
def deferred_interrupt() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) until the block is done, then raise it: a file write inside is
    never cut in half. Outside the main thread (where no signal arrives) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[Any] = []
    previous = signal.signal(signal.SIGINT, lambda *args: caught.append(args))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:  # deliver it now, to whatever handled Ctrl-C before the block
        signal.raise_signal(signal.SIGINT)


def prelude_path(checkpoint: Path) -> Path:
    return checkpoint.with_name(checkpoint.name + ".prelude.json")


def load_prelude(checkpoint: Path, fingerprint: Mapping[str, Any]) -> dict[str, Any] | None:
    """The prelude stored beside `checkpoint` (None if there is none); ConfigError when it
    was written for another target."""
    path = prelude_path(checkpoint)
    if not path.exists():
        return None
    try:
        saved = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise DataError(f"checkpoint prelude '{path}' is unreadable ({err})") from None
    check_fingerprint(path, saved.get("fingerprint", {}), fingerprint)
    return saved["prelude"]


def save_prelude(
    checkpoint: Path, fingerprint: Mapping[str, Any], prelude: Mapping[str, Any]
) -> None:
    path = prelude_path(checkpoint)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        Path(tmp).write_text(
            json.dumps({"fingerprint": dict(fingerprint), "prelude": dict(prelude)}),
            encoding="utf-8",
        )
