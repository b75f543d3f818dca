"""Checkpoint files: the emcee HDF5 checkpoint and the run's prelude beside any engine's file.

emcee checkpoint: emcee's HDFBackend group ``ensemble_<k>`` per ensemble (chain, log_prob,
blobs = (log_likelihood, log_prior), accepted, and the random state after each step) plus root
attributes ``vbi_bayes_run`` (JSON of everything a resume must keep: engine settings and the
target's fingerprint) and the running totals ``vbi_bayes_evaluations`` and ``vbi_bayes_wall_s``.

Prelude (``FILE.prelude.json`` beside the engine's checkpoint FILE, whatever the engine): what
was computed before sampling (the MAP fit, the likelihood scan and the modes it found), stored
so that a resume continues from exactly the same start instead of recomputing it, with the
target's fingerprint (data sha256, likelihood, free parameters, priors).
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import emcee
import h5py

from ..errors import ConfigError, DataError
from ..io import atomic_path

RUN_ATTR = "vbi_bayes_run"
EVALUATIONS_ATTR = "vbi_bayes_evaluations"
WALL_ATTR = "vbi_bayes_wall_s"


def _check_fingerprint(path: Path, saved: Mapping[str, Any], expected: Mapping[str, Any]) -> None:
    # imported here: the engines package imports this module while it registers its engines
    from .engines.base import check_fingerprint

    check_fingerprint(path, saved, expected)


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


class _SafeHDFBackend(emcee.backends.HDFBackend):
    """emcee's HDF5 backend whose writes (one step, or growing the arrays) cannot be split
    by Ctrl-C: the checkpoint on disk is always a whole number of steps."""

    def grow(self, ngrow, blobs):  # noqa: ANN001, D102  (emcee's signature)
        with deferred_interrupt():
            super().grow(ngrow, blobs)

    def save_step(self, state, accepted):  # noqa: ANN001, D102
        with deferred_interrupt():
            super().save_step(state, accepted)


class EmceeCheckpoint:
    """The HDF5 checkpoint file of the emcee engine: one group per ensemble plus metadata."""

    def __init__(self, path: Path, fingerprint: dict[str, Any], resume: bool) -> None:
        self.path = path
        # (evaluations, wall_s) of earlier sessions of this run
        self.previous_totals: tuple[int, float] = (0, 0.0)
        require_resumable(path, resume)
        if resume:
            self._check_resumable(fingerprint)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            with h5py.File(path, "w") as f:
                f.attrs[RUN_ATTR] = json.dumps(fingerprint)

    def _check_resumable(self, fingerprint: dict[str, Any]) -> None:
        try:
            with h5py.File(self.path, "r") as f:
                saved = json.loads(f.attrs[RUN_ATTR])
                self.previous_totals = (
                    int(f.attrs.get(EVALUATIONS_ATTR, 0)),
                    float(f.attrs.get(WALL_ATTR, 0.0)),
                )
        except (OSError, KeyError, ValueError) as err:
            raise DataError(
                f"checkpoint file '{self.path}' is not a vbi_bayes checkpoint ({err})"
            ) from None
        _check_fingerprint(self.path, saved, fingerprint)

    def backend(self, k: int) -> emcee.backends.HDFBackend:
        return _SafeHDFBackend(str(self.path), name=f"ensemble_{k}")

    def record(self, evaluations: int, wall_s: float) -> None:
        """Store the totals so far of this run, earlier sessions included."""
        with deferred_interrupt(), h5py.File(self.path, "a") as f:
            f.attrs[EVALUATIONS_ATTR] = evaluations
            f.attrs[WALL_ATTR] = wall_s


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
    _check_fingerprint(path, saved.get("fingerprint", {}), fingerprint)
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
