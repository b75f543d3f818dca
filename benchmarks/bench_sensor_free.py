"""Free sensor parameters (issue 19): ms per parameter set of the whitened log-likelihood,
before and after, in one run.

The paper2021 scenario with 0.01 % uniform noise (seed 1), each record with its error (gain_z_s1
1.02, speed_scale 1.01, delay_body 5.6 ms: a fractional 5.6 samples) and identified by the
nominal model with the matching parameter free beside EI and rhoA. Fresh random sets in every
batch (EI, rhoA 1 +- 0.2 %, the sensor parameter over its default prior: a sampler's worst case,
no cache hits), CPU time of this process on one core (the machine may be shared), median of
`--repeat` batches after a warm-up. Columns:

- before: the per-set path as of the issue (each set's own InverseProblem and noise model,
  `WhitenedLikelihood(..., sensor_path="reference")`, with the noise models' dense Kalman
  kernels of then, `legacy_kalman_gains` and `legacy_factor_from_kalman` below, patched in);
- reference: the same path with today's noise kernels (sparse F, `noise.kalman`);
- after: the default path (`sensor_path="fast"`: gains and delay_body interpolated,
  `likelihood.sensor_interpolated`; speed_scale stays on the per-set path).

Then J (what `identify.fit` minimises, a study replicate's point estimate): the per-set path
(`InverseProblem.objective`) against `identify.sensor_map.sensor_objective`, same batches.

    python benchmarks/bench_sensor_free.py [--batch 64] [--slow-batch 8] [--repeat 5]
"""

from __future__ import annotations

import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import contextlib  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

import vbi_bayes.noise.banded as banded  # noqa: E402
import vbi_bayes.noise.kalman as kalman  # noqa: E402
from vbi_bayes.config import load_model  # noqa: E402
from vbi_bayes.identify.inverse import InverseProblem, Measurement  # noqa: E402
from vbi_bayes.identify.sensor_map import sensor_objective  # noqa: E402
from vbi_bayes.likelihood.whitened import WhitenedLikelihood  # noqa: E402
from vbi_bayes.simulation import simulate  # noqa: E402

#: Per case: the record's error and the free sensor parameter's draw (its default prior).
CASES = {
    "EI, rhoA": ({}, None),
    "EI, rhoA, gain_z_s1": ({"gain_z_s1": 1.02}, (0.8, 1.2)),
    "EI, rhoA, speed_scale": ({"speed_scale": 1.01}, (0.9, 1.1)),
    "EI, rhoA, delay_body": ({"delay_body": 0.0056}, (0.0, 0.02)),
}


@njit(cache=True, nogil=True)
def legacy_kalman_gains(F, GGt, M, P0, n_grid):
    """`noise.kalman._kalman_gains` as of the issue (dense products): the baseline."""
    n, m = F.shape[0], M.shape[0]
    K = np.empty((n_grid, m, n))
    s = np.empty((n_grid, m))
    P = P0.copy()
    for g in range(n_grid):
        if g > 0:
            P = F @ P @ F.T + GGt
        for j in range(m):
            PH = P @ M[j]
            sj = M[j] @ PH
            s[g, j] = sj
            K[g, j] = PH / sj
            P = P - np.outer(K[g, j], PH)
        P = 0.5 * (P + P.T)
    return K, s


def legacy_factor_from_kalman(kalman_model, p: int) -> np.ndarray:
    """`noise.banded.factor_from_kalman` as of the issue (K F^T per power): the baseline."""
    ss, K = kalman_model.ss, kalman_model.K
    n = K.shape[0]
    Le = np.zeros((p + 1, n))
    Le[0] = 1.0
    W = K.copy()
    for m in range(1, p + 1):
        W = W @ ss.F.T
        Le[m] = W @ ss.H
    Lrow = np.zeros((n, p))
    for j in range(1, p + 1):
        g = np.arange(j, n)
        c = g - j
        at = [Le[j, c], Le[j - 1, c], Le[j - 2, c] if j >= 2 else np.zeros(c.size)]
        Lrow[g, j - 1] = np.where(g >= 2, at[0] - 2.0 * at[1] + at[2], at[0])
    return Lrow


@contextlib.contextmanager
def legacy_kernels():
    """The noise models built with the issue's kernels."""
    saved = kalman._kalman_gains, banded.factor_from_kalman
    kalman._kalman_gains, banded.factor_from_kalman = legacy_kalman_gains, legacy_factor_from_kalman
    try:
        yield
    finally:
        kalman._kalman_gains, banded.factor_from_kalman = saved


def ms_per_set(lik, draw, n: int, repeat: int) -> float:
    """Median CPU ms per set over `repeat` batches of n fresh sets (after one warm-up)."""
    lik(draw(n))
    times = []
    for _ in range(repeat):
        theta = draw(n)
        t0 = time.process_time()
        lik(theta)
        times.append(time.process_time() - t0)
    return 1e3 * statistics.median(times) / n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--slow-batch", type=int, default=8)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    base = load_model("paper2021")
    rng = np.random.default_rng(0)
    rows, jrows = {}, {}
    for case, (error, prior) in CASES.items():
        true = dataclasses.replace(base, measurement=dataclasses.replace(
            base.measurement, noise_percent=0.01, seed=1, **error))  # fmt: skip
        sim = simulate(true, warn=False)
        ds = sim.to_dataset()
        meas = Measurement.from_dataset(ds, list(sim.vehicle.dof_names))
        sigma = float(ds.attrs["noise_amplitude"]) / np.sqrt(3.0)
        free = case.split(", ")

        def draw(n, prior=prior):
            cols = [1.0 + 0.002 * rng.standard_normal((n, 2))]
            return np.hstack(cols + ([] if prior is None else [rng.uniform(*prior, (n, 1))]))

        def lik(path, meas=meas, free=free, sigma=sigma):
            return WhitenedLikelihood(InverseProblem(meas, base, free), sigma, sensor_path=path)

        fast = ms_per_set(lik("fast"), draw, args.batch, args.repeat)
        if prior is None:  # no sensor parameter: one path
            rows[case] = {"before": fast, "reference": fast, "after": fast}
            continue
        reference = ms_per_set(lik("reference"), draw, args.slow_batch, args.repeat)
        with legacy_kernels():
            before = ms_per_set(lik("reference"), draw, args.slow_batch, args.repeat)
        rows[case] = {"before": before, "reference": reference, "after": fast}
        problem = InverseProblem(meas, base, free)
        objective = sensor_objective(problem)
        if objective is not None:
            per_set = ms_per_set(problem.objective, draw, args.slow_batch, args.repeat)
            jrows[case] = {"per-set": per_set, "after": ms_per_set(objective, draw, args.batch,
                                                                   args.repeat)}  # fmt: skip
    base_ms = rows["EI, rhoA"]["after"]
    print("| free | before (ms/set) | per-set path today | after | after / EI, rhoA |")
    print("|---|---|---|---|---|")
    for case, r in rows.items():
        print(f"| {case} | {r['before']:.3g} | {r['reference']:.3g} | {r['after']:.3g} | "
              f"{r['after'] / base_ms:.1f} |")  # fmt: skip
    print("\n| J, free | per-set path (ms/set) | after |\n|---|---|---|")
    for case, r in jrows.items():
        print(f"| {case} | {r['per-set']:.3g} | {r['after']:.3g} |")
    print(
        json.dumps(
            {k: {c: round(v, 4) for c, v in r.items()} for k, r in rows.items()}
            | {f"J {k}": {c: round(v, 4) for c, v in r.items()} for k, r in jrows.items()}
        )
    )


if __name__ == "__main__":
    main()
