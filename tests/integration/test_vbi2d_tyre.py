"""Tyre damping against an independent simulator: VBI-2D's record case2 (c_T = 1000 N s/m per
tyre; /work/shared/data/vbi2d and its README), one noise seed of our own at 0.01 %.

The spring-only model (c_u = 0) puts EI far above the truth (z ~ +23); the damped model
(c_u1 = c_u2 = 1000 N s/m) covers EI = rhoA = 1 (|z| < 3, exact grid posterior); with the
dampings free in their own unit (the model's c_u = 0) the MAP finds c_u within 3 % of 1000
and EI within 3 sd of the truth. The five-seed check is benchmarks/verify_tyre_damping.py.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from vbi_bayes.config import load_model
from vbi_bayes.io import read_csv_measurement
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.calibration import grid_intervals
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.samplers.laplace import ascend

RECORD = Path("/work/shared/data/vbi2d/case2_cu1000.csv.gz")
PRIORS = {"EI": "uniform:0.5:1.5", "rhoA": "uniform:0.5:1.5"}

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not RECORD.is_file(), reason="the VBI-2D records are not on this machine"),
]


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    csv = tmp_path_factory.mktemp("vbi2d") / "case2_cu1000.csv"
    csv.write_bytes(gzip.decompress(RECORD.read_bytes()))
    ds = read_csv_measurement(csv, ["z_s1", "z_s2", "z_u1", "z_u2"], speed=10.0, x0=-20.0)
    acc = ds["acceleration"].values
    amp = 1e-4 * np.max(np.abs(acc[:, 2:]))  # add_noise.py: 0.01 % of the largest unsprung
    ds["acceleration"].values[:] = acc + np.random.default_rng(11).uniform(-amp, amp, acc.shape)
    return ds


def model(cu: float):
    return load_model("paper2021", ["engine.amplitude=0", "bridge.n_elements=30",
                                    f"vehicle.c_u1={cu}", f"vehicle.c_u2={cu}"])  # fmt: skip


def grid_z(ds, cu: float) -> tuple[np.ndarray, np.ndarray]:
    post = build_posterior(ds, model(cu), InferenceSettings(free=("EI", "rhoA"), priors=PRIORS))
    g = grid_intervals(post, post.fit(seed=0, maxiter=30), n=41)
    w = g.density.ravel() / g.density.sum()
    mean = np.array([np.sum(w * x.ravel()) for x in g.grids])
    sd = np.sqrt([np.sum(w * (x.ravel() - m) ** 2) for x, m in zip(g.grids, mean, strict=True)])
    return (mean - 1.0) / sd, sd


def test_damped_tyre_model_covers_the_truth_on_vbi2d(record):
    z0, _ = grid_z(record, 0.0)
    z1, sd1 = grid_z(record, 1000.0)
    post = build_posterior(record, model(0.0), InferenceSettings(
        free=("EI", "rhoA", "c_u1", "c_u2"), priors=PRIORS))  # fmt: skip
    mode = ascend(post.log_posterior, np.array([1.0, 1.0, 900.0, 900.0]))
    print(f"\n[vbi2d tyre] z (EI, rhoA): spring-only {np.round(z0, 1)}, c_u = 1000 "
          f"{np.round(z1, 1)}; c_u free: MAP EI {mode[0]:.4f}, rhoA {mode[1]:.4f}, c_u "
          f"{mode[2]:.1f}, {mode[3]:.1f} N s/m")  # fmt: skip
    assert z0[0] > 10.0
    assert np.all(np.abs(z1) < 3.0)
    np.testing.assert_allclose(mode[2:], 1000.0, rtol=0.03)
    assert abs(mode[0] - 1.0) < 3.0 * sd1[0]
