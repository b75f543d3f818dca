"""Results do not depend on whether numba compiled its kernels in this process or loaded them
from its cache (issue 8.2): the log-likelihood of a batch, bit for bit, in a process with an
empty cache directory (everything compiled fresh) and in a second one that loads that cache.

Why it failed before: the engine's kernels allowed floating-point contraction (fastmath
"contract"), so LLVM fused a * b + c into one FMA wherever the optimisation context allowed;
a kernel compiled together with its freshly compiled callees (inlined) fused differently from
one that called the callees loaded from the cache, and J moved in the last bits.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

SCRIPT = r"""
import hashlib
import numpy as np
from vbi_bayes.config import load_model, model_to_dict, parse_model
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood import make_likelihood

d = model_to_dict(load_model("paper2021"))
d["scenario"].update(dt=0.01, duration=6.0, speed=9.7)
model = parse_model(d)
rng = np.random.default_rng(0)
n = round(6.0 / 0.01)
acc = 1e-2 * rng.standard_normal((n, 4))  # any data: the kernels are what is compared
meas = Measurement(acc, 0.01, 9.7, -20.0)
out = []
for free in (["EI", "rhoA"], ["EI", "rhoA", "k_s1"]):
    problem = InverseProblem(meas, model, free)
    theta = rng.uniform(0.9, 1.1, size=(20, len(free)))
    out.append(problem.objective(theta))
    out.append(make_likelihood("whitened", problem)(theta))
print(hashlib.sha256(np.concatenate(out).tobytes()).hexdigest())
"""


def run(cache: str) -> str:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    done = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                          text=True, check=True)  # fmt: skip
    return done.stdout.strip().splitlines()[-1]


@pytest.mark.slow
def test_cold_and_warm_kernels_give_the_same_bits(tmp_path):
    cache = str(tmp_path / "numba")
    cold = run(cache)  # empty cache: every kernel compiled in this process
    assert os.listdir(cache)  # the first process filled the cache
    warm = run(cache)  # every kernel loaded from that cache
    assert cold == warm
