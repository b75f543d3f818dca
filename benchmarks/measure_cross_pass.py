"""What cross-pass road consistency would add to a two-pass posterior (issue 11, point 2).

Every pass sees the same road, so the road that pass 1 back-calculates (the mean of its two
tyres' roads, R_bar) must match pass 2's at the same positions. This script measures how much
that third contrast d = R_bar_1 - R_bar_2 adds to what the two passes' own mismatches
e_k = R_1 - R_2 say about EI and rhoA, by the Fisher information at the truth:
F = sum over residuals r of J_r^T Cov(r)^-1 J_r, J_r = dr/dtheta (central differences of the
inverse map's roads, `InverseProblem.roads`).

Exact noise models (white sensor noise, each pass its own sd: the 0.01 % uniform noise's
A / sqrt(3)): e_k by its Kalman filter (`kalman_reference`); d by one Kalman filter over both
passes' integrator states, the observation (u_1 + taps u_2) / 2 of pass 1 minus that of pass 2.
To put both passes on one grid point by point, pass 2 runs at 12.5 m/s with dt = 0.8 ms (the
same 1 cm per sample as pass 1 at 10 m/s with 1 ms, from the same start). The three residuals'
noises are treated as independent: d shares each pass's channels with its e_k, but for a
vehicle with equal axles the stationary parts of e_k's and R_bar_k's noises are uncorrelated
(Cov(n_1 - n_2, n_1 + n_2) = Cov(n_1) - Cov(n_2)), which leaves the start of the record.

Cases: the same vehicle twice, and a second vehicle with a 1.5x body mass (what a fleet gives).
Prints, per case, the posterior sds of EI and rhoA (the inverse Fisher information's) of each
pass alone, from e_1 + e_2 and from e_1 + e_2 + d, and their ratio; last line one JSON object.

    python benchmarks/measure_cross_pass.py
"""

from __future__ import annotations

import json
import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402

from vbi_bayes.config import load_model  # noqa: E402
from vbi_bayes.identify.inverse import InverseProblem, Measurement  # noqa: E402
from vbi_bayes.noise.kalman import (  # noqa: E402
    KalmanNoiseModel,
    _filter,
    _kalman_gains,
    noise_state_space,
    sparse_rows,
)
from vbi_bayes.noise.layout import NoiseLayout, axle_coefficients  # noqa: E402
from vbi_bayes.simulation import simulate  # noqa: E402

FREE = ("EI", "rhoA")
STEP = 1e-4  # central differences in the multipliers (the roads are linear to round-off there)


def make_pass(overrides: list[str], seed: int):
    model = load_model(
        "paper2021", ["measurement.noise_percent=0.01", f"measurement.seed={seed}", *overrides]
    )
    ds = simulate(model, warn=False).to_dataset()
    meas = Measurement.from_dataset(ds, list(ds["channel"].values))
    problem = InverseProblem(meas, model, list(FREE))
    return problem, float(ds.attrs["noise_amplitude"]) / np.sqrt(3.0)


def road_jacobians(problem: InverseProblem) -> tuple[np.ndarray, np.ndarray]:
    """d e / d theta and d R_bar / d theta at the truth, each (n_free, n_grid)."""
    d = len(FREE)
    X = np.ones((2 * d, d)) + STEP * np.vstack([np.eye(d), -np.eye(d)])
    est = problem.roads(X)
    e, rbar = est.residual, est.road.mean(axis=1)
    return (e[:d] - e[d:]) / (2 * STEP), (rbar[:d] - rbar[d:]) / (2 * STEP)


class SumFilter:
    """Exact Kalman filter of d = R_bar_1 - R_bar_2 under both passes' white sensor noise."""

    def __init__(self, passes: list[tuple[InverseProblem, float]]):
        blocks = []
        for problem, sd in passes:
            ss = noise_state_space(problem.vehicle, NoiseLayout.from_problem(problem))
            H = ss.H.copy()
            # e = u_1 - sum_t c_t u_2: the front channels' entries are +h_f, every rear entry
            # is negative; R_bar = (u_1 + sum_t c_t u_2) / 2 flips the rear ones.
            front = self._front_size(problem)
            H[front:] = -H[front:]
            blocks.append((ss.F, sd**2 * (ss.G @ ss.G.T), 0.5 * H, sd**2 * ss.P0))
        self.F = scipy.linalg.block_diag(*(b[0] for b in blocks))
        GGt = scipy.linalg.block_diag(*(b[1] for b in blocks))
        self.H = np.concatenate([blocks[0][2], -blocks[1][2]])
        P0 = scipy.linalg.block_diag(*(b[3] for b in blocks))
        self.n = NoiseLayout.from_problem(passes[0][0]).n_grid
        K, s = _kalman_gains(self.F, GGt, self.H[None, :], P0, self.n)
        self.K, self.s = np.ascontiguousarray(K[:, 0]), np.ascontiguousarray(s[:, 0])
        self.csr = sparse_rows(self.F)

    @staticmethod
    def _front_size(problem: InverseProblem) -> int:
        return 3 * axle_coefficients(problem.vehicle)[1].shape[0]

    def mahalanobis(self, r: np.ndarray) -> np.ndarray:
        r = np.ascontiguousarray(np.atleast_2d(r), dtype=float)
        x0 = np.zeros((r.shape[0], self.H.size))
        return _filter(r, *self.csr, self.H, self.K, self.s, x0, 0, self.n)[0]


def fisher(columns: np.ndarray, mahalanobis) -> np.ndarray:
    """J^T Cov^-1 J from Mahalanobis terms of the columns and their pairwise sums."""
    d = columns.shape[0]
    q = mahalanobis(columns)
    F = np.diag(q)
    for i in range(d):
        for j in range(i + 1, d):
            F[i, j] = F[j, i] = 0.5 * (mahalanobis(columns[i] + columns[j])[0] - q[i] - q[j])
    return F


def case(label: str, second: list[str]) -> dict:
    first = ["scenario.speed=10.0", "scenario.dt=0.001", "scenario.duration=8.0"]
    passes = [make_pass(first, 1), make_pass(second, 2)]
    if not np.allclose(passes[0][0].x, passes[1][0].x, rtol=0, atol=1e-9):
        raise SystemExit("the two passes' grids differ: the comparison needs one grid")
    F_e = np.zeros((2, 2))
    jac_bar, single = [], []
    for problem, sd in passes:
        je, jbar = road_jacobians(problem)
        kalman = KalmanNoiseModel(problem, problem.vehicle)
        F_k = fisher(je, kalman.mahalanobis) / sd**2
        single.append(np.sqrt(np.diag(np.linalg.inv(F_k))))
        F_e += F_k
        jac_bar.append(jbar)
    F_d = fisher(jac_bar[0] - jac_bar[1], SumFilter(passes).mahalanobis)
    sd_e = np.sqrt(np.diag(np.linalg.inv(F_e)))
    sd_all = np.sqrt(np.diag(np.linalg.inv(F_e + F_d)))
    print(f"{label}: one pass alone: sd EI {single[0][0]:.3g} / {single[1][0]:.3g}, rhoA "
          f"{single[0][1]:.3g} / {single[1][1]:.3g} (pass 1 / pass 2)")  # fmt: skip
    print(f"{label}: sd from e_1 + e_2: EI {sd_e[0]:.3g}, rhoA {sd_e[1]:.3g}; with d: EI "
          f"{sd_all[0]:.3g}, rhoA {sd_all[1]:.3g}; ratio {sd_all[0] / sd_e[0]:.3f}, "
          f"{sd_all[1] / sd_e[1]:.3f}")  # fmt: skip
    return {"case": label, "sd_single": [x.tolist() for x in single], "sd_e": sd_e.tolist(),
            "sd_e_and_d": sd_all.tolist(), "ratio": (sd_all / sd_e).tolist()}  # fmt: skip


def main() -> None:
    second = ["scenario.speed=12.5", "scenario.dt=0.0008", "scenario.duration=6.4"]
    out = [
        case("same vehicle, 10 and 12.5 m/s", second),
        case("1.5x body mass on pass 2", [*second, "vehicle.m_s=13500.0", "vehicle.I_s=30375.0"]),
    ]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
