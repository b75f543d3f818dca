"""The whitened likelihood's Q with channel gains or delay_body free, without a map and a
noise model per set.

The residual is affine in the sensor parameters' taps (`identify.sensor_map`), and they scale
the noise of the channels they correct: a gain g_c by s_c = g0_c / g_c, the delay's taps the
body channels by x = sqrt(sum w^2) (docs/model.md section 10), so that the noise covariance is
S(x) = S_0 + sum_c x_c^2 S_c, and Q = e^T S(x)^-1 e needs the noise's factor at each set's x:
a Kalman filter over the grid, 10-16 ms of CPU a set on the paper grid (the per-set path,
`WhitenedLikelihood(..., sensor_path="reference")`). For a fixed residual e, t -> e^T S(t)^-1 e
is analytic except where S(t) is singular, which is only at imaginary t (each S_c is positive
semi-definite, and S(t) positive definite for every real non-zero t): on a gain's default
range 0.8..1.2 (s in 1/1.2..1/0.8) the nearest singularity is 0.83 from it, and a Chebyshev
interpolant in x converges like 10^-N. So Q is the barycentric interpolation of
Q_j = e^T S(t_j)^-1 e over `NODES` Chebyshev nodes t_j per variable (a tensor grid for several
gains), each node's noise model (the per-set path's, at that node) built and conditioned on the
residual's fixed rows once (`BandedNoiseModel.condition_on_affine`). Measured on the paper
record (gain_z_s1, 0.01 % noise): 4e-11 relative from 8 nodes on (the nodes' own round-off),
1.4e-8 at 6. Sets outside the range take the per-set path.
"""

from __future__ import annotations

import itertools

import numpy as np

from vbi_bayes.identify.inverse import InverseProblem
from vbi_bayes.identify.parameters import MULTIPLIER_RANGES
from vbi_bayes.identify.sensor_map import (
    DELAY_SCALE_RANGE,
    DelayResidualMap,
    GainResidualMap,
    delay_only,
    gains_only,
)
from vbi_bayes.noise.banded import BandedNoiseModel

__all__ = ["MAX_GAINS", "NODES", "InterpolatedSensorQ", "interpolated_sensor_q"]

#: Chebyshev nodes per variable (8 already reach the nodes' round-off, 4e-11; 2 to spare).
NODES = 10
#: Most free gains on the interpolated path (NODES^k noise models): more take the per-set one.
MAX_GAINS = 2


def chebyshev_nodes(lo: float, hi: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev points of the first kind on [lo, hi] and their barycentric weights."""
    k = np.arange(n)
    angle = np.pi * (2 * k + 1) / (2 * n)
    return 0.5 * (lo + hi) + 0.5 * (hi - lo) * np.cos(angle), (-1.0) ** k * np.sin(angle)


def barycentric_matrix(x: np.ndarray, nodes: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(n_x, n_nodes): row i holds the interpolation weights of the value at x[i] (exact at
    a node)."""
    d = x[:, None] - nodes[None, :]
    hit = d == 0.0
    d[hit] = 1.0
    c = weights[None, :] / d
    c /= c.sum(axis=1, keepdims=True)
    rows = np.flatnonzero(hit.any(axis=1))
    c[rows] = hit[rows].astype(float)
    return c


def interpolated_sensor_q(problem: InverseProblem) -> InterpolatedSensorQ | None:
    """The interpolated Q of a problem where it applies (gains or delay_body free at a constant
    speed through spring-only tyres, no vehicle parameter, the fast bridge solver), else None
    (the per-set path)."""
    if (problem.solver != "fast" or problem.measurement.x_front is not None
            or np.any(problem.tyre_tau > 0.0)):  # fmt: skip
        return None
    if gains_only(problem) and len(problem.space.sensor_names) <= MAX_GAINS:
        lo, hi = MULTIPLIER_RANGES["gain_"]
        smap = GainResidualMap(problem)
        return InterpolatedSensorQ(problem, smap, [(1.0 / hi, 1.0 / lo)] * len(smap.names))
    if delay_only(problem):
        return InterpolatedSensorQ(problem, DelayResidualMap(problem), [DELAY_SCALE_RANGE])
    return None


class InterpolatedSensorQ:
    """Q of every set inside the interpolation's box, for the whitened likelihood of a problem
    with sensor parameters free (module docstring); smap: its `identify.sensor_map` map,
    ranges: (lo, hi) of each interpolation variable."""

    def __init__(self, problem: InverseProblem, smap, ranges: list[tuple[float, float]]):
        self.map = smap
        self.ranges = np.array(ranges, dtype=float)
        self._nodes = [chebyshev_nodes(lo, hi, NODES) for lo, hi in ranges]
        pts = smap.bridge_points
        self._g0, self._g1 = int(pts[0]), int(pts[-1]) + 1
        self._cols = pts - self._g0
        fixed = smap.fixed_rows
        self._fixed_stretch = np.ascontiguousarray(fixed[:, self._g0 : self._g1])
        self.models, self.splits = [], []
        for node in itertools.product(*(n for n, _ in self._nodes)):
            sub = smap.node_problem(np.array(node))
            model = BandedNoiseModel(sub, sub.vehicle)
            self.models.append(model)
            self.splits.append(model.condition_on_affine(fixed, self._g0, self._g1))
        self._rest = [i for i, n in enumerate(problem.space.names) if n not in smap.names]

    def variables(self, sensor: dict[str, np.ndarray]):
        """(x, c, inside): the interpolation variables, the terms' coefficients and where the
        sets lie inside the box, from physical sensor values (`PhysicalBatch.sensor`)."""
        n = len(next(iter(sensor.values())))
        ok = np.ones(n, dtype=bool)
        if isinstance(self.map, DelayResidualMap):
            ok = self.map.inside(sensor["delay_body"])
            sensor = {k: np.where(ok, v, 0.0) for k, v in sensor.items()}
        x, c = self.map.variables(sensor)
        lo, hi = self.ranges[:, 0], self.ranges[:, 1]
        ok &= np.all((x >= lo * (1 - 1e-12)) & (x <= hi * (1 + 1e-12)), axis=1)
        return x, c, ok

    def __call__(self, theta: np.ndarray, x: np.ndarray, c: np.ndarray) -> np.ndarray:
        """Q (n_sets,) for parameter sets theta (n_sets, n_free) with their interpolation
        variables x and terms' coefficients c (`variables`), all inside the box."""
        e = c @ self._fixed_stretch
        e[:, self._cols] = self.map.bridge_residual(theta[:, self._rest], c)
        Qj = np.array([m.affine_stretch_mahalanobis(sp, c, e)
                       for m, sp in zip(self.models, self.splits, strict=True)])  # fmt: skip
        w = np.ones((x.shape[0], 1))
        for j, (nodes, weights) in enumerate(self._nodes):  # tensor grid, first variable slowest
            wj = barycentric_matrix(x[:, j], nodes, weights)
            w = (w[:, :, None] * wj[:, None, :]).reshape(x.shape[0], -1)
        Q = np.einsum("sj,js->s", w, Qj)
        Q[~np.all(np.isfinite(e), axis=1)] = np.inf
        return Q
