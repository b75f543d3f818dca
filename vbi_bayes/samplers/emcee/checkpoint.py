"""The emcee sampler's checkpoint: an HDF5 file, buffered (`samplers.checkpoint` holds what
every sampler's checkpoint shares, the prelude among it).

emcee checkpoint: emcee's HDFBackend group ``ensemble_<k>`` per ensemble (chain, log_prob,
blobs = (log_likelihood, log_prior), accepted, and the random state after each step) plus root
attributes ``vbi_bayes_run`` (JSON of everything a resume must keep: sampler settings and the
target's fingerprint) and the running totals ``vbi_bayes_evaluations`` and ``vbi_bayes_wall_s``.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from pathlib import Path
from typing import Any

import emcee
import h5py
import numpy as np

from vbi_bayes.errors import DataError
from vbi_bayes.samplers.base import check_fingerprint
from vbi_bayes.samplers.checkpoint import (
    deferred_interrupt,
    require_resumable,
)

RUN_ATTR = "vbi_bayes_run"


EVALUATIONS_ATTR = "vbi_bayes_evaluations"


WALL_ATTR = "vbi_bayes_wall_s"

#: Held while the checkpoint file is open (reentrant: a read first writes the waiting steps).
_FILE_LOCK = threading.RLock()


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

    @contextlib.contextmanager
    def open(self, mode="r"):  # noqa: ANN001, ANN201, D102  (emcee's signature)
        # One thread at a time in the file: ensembles may run side by side on threads.
        with _FILE_LOCK:
            self.flush()
            with super().open(mode) as f:
                yield f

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
        with _FILE_LOCK, deferred_interrupt(), super().open("a") as f:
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
    """The HDF5 checkpoint file of the emcee sampler: one group per ensemble plus metadata."""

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
        check_fingerprint(self.path, saved, fingerprint)

    def backend(self, k: int) -> emcee.backends.HDFBackend:
        backend = _SafeHDFBackend(str(self.path), name=f"ensemble_{k}", flush_s=self.flush_s)
        self._backends.append(backend)
        return backend

    def record(self, evaluations: int, wall_s: float) -> None:
        """Write every waiting step and store the totals so far of this run, earlier
        sessions included."""
        for backend in self._backends:
            backend.flush()
        with _FILE_LOCK, deferred_interrupt(), h5py.File(self.path, "a") as f:
            f.attrs[EVALUATIONS_ATTR] = evaluations
            f.attrs[WALL_ATTR] = wall_s
