"""What checkpointing costs the emcee engine: no checkpoint, emcee's own HDF5 backend (the
file opened about four times per step) and ours (steps buffered, written once a second).

One process, the same run each time: K = 4 ensembles x 32 walkers x 500 steps on a
2-parameter Gaussian, whose likelihood is nearly free, so the figures are the sampler's and
the checkpoint's own cost per step. Prints ms per ensemble step and the overhead over no
checkpoint; last line: JSON.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import emcee
import numpy as np

from vbi_bayes.posterior.sampling import SamplerSettings, run_sampler
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers.emcee import checkpoint

PRIORS = PriorSet({"a": "uniform:-20:20", "b": "uniform:-20:20"})
ENSEMBLES, WALKERS, STEPS = 4, 32, 500


def gaussian(theta: np.ndarray) -> np.ndarray:
    return -0.5 * np.sum((theta - 1.0) ** 2, axis=1)


def timed(path: Path | None) -> float:
    settings = SamplerSettings(
        nwalkers=WALKERS, n_ensembles=ENSEMBLES, max_steps=STEPS, min_steps=STEPS, burn_in=0,
        progress=False, checkpoint=path,
    )  # fmt: skip
    t0 = time.perf_counter()
    run_sampler(gaussian, PRIORS, settings)
    return (time.perf_counter() - t0) / (ENSEMBLES * STEPS) * 1e3


def main() -> None:
    ours = checkpoint.EmceeCheckpoint.backend
    with tempfile.TemporaryDirectory() as folder:
        timed(None)  # warm up imports and caches
        none = timed(None)
        buffered = timed(Path(folder, "buffered.h5"))
        checkpoint.EmceeCheckpoint.backend = lambda self, k: emcee.backends.HDFBackend(
            str(self.path), name=f"ensemble_{k}"
        )
        try:
            every = timed(Path(folder, "every.h5"))
        finally:
            checkpoint.EmceeCheckpoint.backend = ours
    print(f"ms per ensemble step ({WALKERS} walkers, {ENSEMBLES} ensembles x {STEPS} steps):")
    print(f"  no checkpoint          {none:6.3f}")
    print(f"  emcee HDFBackend       {every:6.3f}  (+{every - none:.3f} ms per step)")
    print(f"  buffered (ours)        {buffered:6.3f}  (+{buffered - none:.3f} ms per step)")
    print(json.dumps({"none_ms": none, "emcee_hdf_ms": every, "buffered_ms": buffered}))


if __name__ == "__main__":
    main()
