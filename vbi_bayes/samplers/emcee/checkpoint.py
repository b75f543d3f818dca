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
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import emcee
import h5py
import numpy as np

from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.io import atomic_path

RUN_ATTR = "vbi_bayes_run"
EVALUATIONS_ATTR = "vbi_bayes_evaluations"
WALL_ATTR = "vbi_bayes_wall_s"


def _check_fingerprint(path: Path, saved: Mapping[str, Any], expected: Mapping[str, Any]) -> None:
    # imported here: the engines package imports this module while it registers its engines
    from vbi_bayes.samplers.base import check_fingerprint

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
    """emcee's HDF5 backend, buffered, whose writes cannot be split by Ctrl-C.

    emcee opens the file about four times per step: with a fast likelihood that costs more
    than the step itself. Here steps wait in memory and are written together once
    `flush_s` seconds have passed since the last write, before anything opens the file (a
    read sees every step taken) and when the run records its totals. Each write holds
    whole steps with the random state after the last, so the file on disk is always a
    resumable run; a kill -9 loses at most the last `flush_s` seconds of steps.
    """

    def __init__(self, filename: str, name: str, flush_s: float) -> None:
        super().__init__(filename, name=name)
        self.flush_s = flush_s
        self._pending: list[tuple[Any, ...]] = []
        self._checked = False
        self._written_at = time.monotonic()

    def open(self, mode="r"):  # noqa: ANN001, ANN201, D102  (emcee's signature)
        self.flush()
        return super().open(mode)

    def grow(self, ngrow, blobs):  # noqa: ANN001, D102
        with deferred_interrupt():
            super().grow(ngrow, blobs)

    def save_step(self, state, accepted):  # noqa: ANN001, D102
        if not self._checked:  # the shapes of one sampler's steps do not change
            self._check(state, accepted)
            self._checked = True
        blobs = None if state.blobs is None else np.array(state.blobs)
        self._pending.append(
            (np.array(state.coords), np.array(state.log_prob), blobs, np.array(accepted),
             state.random_state)
        )  # fmt: skip
        if time.monotonic() - self._written_at >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        """Write the steps waiting in memory (nothing if none)."""
        if not self._pending:
            return
        coords, log_prob, blobs, accepted, states = zip(*self._pending, strict=True)
        with deferred_interrupt(), super().open("a") as f:
            g = f[self.name]
            i, n = int(g.attrs["iteration"]), len(coords)
            g["chain"][i : i + n] = np.stack(coords)
            g["log_prob"][i : i + n] = np.stack(log_prob)
            if blobs[0] is not None:
                g["blobs"][i : i + n] = np.stack(blobs)
            g["accepted"][:] += np.sum(accepted, axis=0)
            for j, value in enumerate(states[-1]):
                g.attrs[f"random_state_{j}"] = value
            g.attrs["iteration"] = i + n
        self._pending.clear()
        self._written_at = time.monotonic()


class EmceeCheckpoint:
    """The HDF5 checkpoint file of the emcee engine: one group per ensemble plus metadata."""

    def __init__(
        self, path: Path, fingerprint: dict[str, Any], resume: bool, flush_s: float = 1.0
    ) -> None:
        self.path = path
        self.flush_s = flush_s  # the most seconds of steps a kill -9 can lose
        self._backends: list[_SafeHDFBackend] = []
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
        backend = _SafeHDFBackend(str(self.path), name=f"ensemble_{k}", flush_s=self.flush_s)
        self._backends.append(backend)
        return backend

    def record(self, evaluations: int, wall_s: float) -> None:
        """Write every waiting step and store the totals so far of this run, earlier
        sessions included."""
        for backend in self._backends:
            backend.flush()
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
