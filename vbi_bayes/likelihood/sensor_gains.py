"""The whitened likelihood's Q with channel gains free, without a noise model per set.

A free gain g_c scales channel c of the record by s_c = g0_c / g_c before the map, data and
noise alike (docs/model.md section 10): the residual is affine in s (`identify.sensor_map`)
and its noise covariance is S(s) = sum_c s_c^2 S_c, so that Q = e^T S(s)^-1 e needs the
noise's factor at each set's s, which costs a Kalman filter over the grid (the per-set path,
`WhitenedLikelihood(..., sensor_path="reference")`: 20-50 ms a set). For a fixed residual e,
t -> e^T S(t)^-1 e is analytic in t except where S(t) is singular, which is only at imaginary
t (S_c are positive semi-definite, their sum with every s_c real and non-zero positive
definite): on the gains' default range 0.8..1.2 (s in 1/1.2..1/0.8) the nearest singularity
is 0.83 from it, and a Chebyshev interpolant in s converges like 10^-N. So Q is the
barycentric interpolation of Q_j = e^T S(t_j)^-1 e over `NODES` Chebyshev nodes t_j per gain
(a tensor grid for several gains), each node's noise model (the per-set path's, at that
node) built and conditioned on the residual's fixed rows once. Measured on the paper record
(gain_z_s1, 0.01 % noise): 4e-11 relative from 8 nodes on (the nodes' own round-off), 1.4e-8
at 6. Sets whose gains lie outside the range take the per-set path.
"""

from __future__ import annotations

import itertools

import numpy as np

from vbi_bayes.identify.inverse import InverseProblem
from vbi_bayes.identify.parameters import MULTIPLIER_RANGES
from vbi_bayes.identify.sensor_map import GainResidualMap
from vbi_bayes.noise.banded import BandedNoiseModel

__all__ = ["GainInterpolatedQ", "NODES", "MAX_GAINS"]

#: Chebyshev nodes per free gain (8 already reach the nodes' round-off, 4e-11; 2 to spare).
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


class GainInterpolatedQ:
    """Q of every set with its gains inside the default range, for the whitened likelihood
    of a problem with channel gains free (module docstring)."""

    def __init__(self, problem: InverseProblem):
        self.map = GainResidualMap(problem)
        self.range = tuple(1.0 / m for m in MULTIPLIER_RANGES["gain_"][::-1])  # s = 1 / mult
        nodes, self._weights = chebyshev_nodes(*self.range, NODES)
        self._nodes = nodes
        gm = self.map
        pts = gm.bridge_points
        self._g0, self._g1 = int(pts[0]), int(pts[-1]) + 1
        self._cols = pts - self._g0
        fixed = gm.fixed_rows
        self._fixed_stretch = np.ascontiguousarray(fixed[:, self._g0 : self._g1])
        self.models, self.splits = [], []
        for node in itertools.product(nodes, repeat=len(gm.names)):
            sub = problem.sensor_problem({n: float(g / s) for n, g, s in zip(
                gm.names, gm.nominal, node, strict=True)})  # fmt: skip
            model = BandedNoiseModel(sub, sub.vehicle)
            self.models.append(model)
            self.splits.append(model.condition_on_affine(fixed, self._g0, self._g1))

    def inside(self, scales: np.ndarray) -> np.ndarray:
        """(n_sets,) True where every scale lies in the interpolation's range."""
        lo, hi = self.range
        return np.all((scales >= lo * (1 - 1e-12)) & (scales <= hi * (1 + 1e-12)), axis=1)

    def __call__(self, theta_rest: np.ndarray, gains: np.ndarray) -> np.ndarray:
        """Q (n_sets,) for the other parameters' sets (n_sets, n_rest) and the physical gains
        (n_sets, n_gains), all inside the range (`inside`)."""
        gm = self.map
        s = gm.scales(gains)
        c = gm.coefficients(s)
        e = c @ self._fixed_stretch
        e[:, self._cols] = gm.bridge_residual(theta_rest, c)
        Qj = np.array([m.affine_stretch_mahalanobis(sp, c, e)
                       for m, sp in zip(self.models, self.splits, strict=True)])  # fmt: skip
        w = np.ones((s.shape[0], 1))
        for j in range(s.shape[1]):  # the tensor grid's weights, first gain slowest
            wj = barycentric_matrix(s[:, j], self._nodes, self._weights)
            w = (w[:, :, None] * wj[:, None, :]).reshape(s.shape[0], -1)
        Q = np.einsum("sj,js->s", w, Qj)
        Q[~np.all(np.isfinite(e), axis=1)] = np.inf
        return Q
