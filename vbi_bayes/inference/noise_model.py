"""Exact Gaussian likelihood of the residual's sensor noise, as a banded factorisation.

White sensor noise w (unit variance per sample and channel) reaches the residual through the
inverse map: each axle's input profile is u = sum_c h_c . (a_c, v_c, z_c) over the channels c
that enter its contact equation, with (v, z) the Newmark integrals of the accelerations a, and
the rear axle's value on the grid is a fixed interpolation sum_t c_t u_2[r0 + g + t] (one tap
when the wheelbase is a whole number of samples). The residual noise e is therefore not
stationary (it integrates the noise twice), but its second difference is: Newmark gives exactly

    v_k - 2 v_{k-1} + v_{k-2} = dt/2 (a_k - a_{k-2}),
    z_k - 2 z_{k-1} + z_{k-2} = dt^2/4 (a_k + 2 a_{k-1} + a_{k-2}),

so t_g = e_g - 2 e_{g-1} + e_{g-2} (g >= 2) is a moving average of the noise over at most
p + 1 consecutive samples, p = max(2, T + 1) for T rear taps. The map e -> t (t_0 = e_0,
t_1 = e_1) is triangular with unit diagonal, so the density of e is the density of t, whose
covariance is banded with bandwidth p: stationary (gamma_0..gamma_p) except in the rows of
e_0 and e_1. Its LDL^T factorisation gives the exact prediction-error decomposition

    nu_g = t_g - sum_{j=1..p} L[g, g-j] nu_{g-j},   Q = sum_g nu_g^2 / d_g,   logdet = sum log d_g,

the same numbers as a Kalman filter on the integrator states (`kalman_reference`), at p
multiply-adds per grid point instead of a 13-state update, with the sets of a batch side by
side. The factor itself (data-independent, once per vehicle) is taken from that filter's
gains (`factor_from_kalman`), which keeps it accurate to round-off.

The factor depends on the vehicle only (the bridge's share of the noise is neglected, see
`likelihood`).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.np.numpy_support import carray

from ..errors import DataError
from ..identify.bridge_engine import _stack_f64
from .kalman_reference import KalmanNoiseModel

#: Sets filtered side by side in the compiled loop.
_LANES = 8
#: Largest bandwidth p the compiled filter holds (rear taps + 1).
_MAX_BAND = 16
_HIST_SIZE = _MAX_BAND * _LANES


# ------------------------------------------------------------------ compiled kernels


@njit(cache=True)
def _whiten(e, Lrow, inv_d, g0, state, nu_out):
    """sum nu_g^2 / d_g over grid points g0 .. g0 + m - 1 for residuals e (n_sets, m).

    state (n_sets, p + 2): [e_{g0-2}, e_{g0-1}, nu_{g0-p}, ..., nu_{g0-1}] on entry (zeros at
    g0 = 0), the same at the end of the range on return. nu_out: (n_sets, m) innovations, or
    an empty array. The recursion is linear in (e, state). Sets run in groups of _LANES side
    by side (innermost, in stack buffers), so that their independent recursions overlap and
    vectorise; a last partial group repeats its last set.
    """
    n_sets, m = e.shape
    p = Lrow.shape[1]
    Q = np.zeros(n_sets)
    keep = nu_out.shape[0] > 0
    em1 = carray(_stack_f64(_LANES), (_LANES,))
    em2 = carray(_stack_f64(_LANES), (_LANES,))
    x = carray(_stack_f64(_LANES), (_LANES,))
    t = carray(_stack_f64(_LANES), (_LANES,))
    q = carray(_stack_f64(_LANES), (_LANES,))
    # The last p innovations, oldest first: hist[j] is nu_{g-p+j}.
    hist = carray(_stack_f64(_HIST_SIZE), (_MAX_BAND, _LANES))
    rows = np.empty(_LANES, dtype=np.int64)
    for b0 in range(0, n_sets, _LANES):
        for v in range(_LANES):
            rows[v] = min(b0 + v, n_sets - 1)
            em2[v] = state[rows[v], 0]
            em1[v] = state[rows[v], 1]
            q[v] = 0.0
            for j in range(p):
                hist[j, v] = state[rows[v], 2 + j]
        for r in range(m):
            g = g0 + r
            for v in range(_LANES):
                x[v] = e[rows[v], r]
            if g >= 2:
                for v in range(_LANES):
                    t[v] = x[v] - 2.0 * em1[v] + em2[v]
            else:
                for v in range(_LANES):
                    t[v] = x[v]
            for j in range(p):
                c = Lrow[g, p - 1 - j]
                for v in range(_LANES):
                    t[v] -= c * hist[j, v]
            w = inv_d[g]
            for v in range(_LANES):
                q[v] += t[v] * t[v] * w
                em2[v] = em1[v]
                em1[v] = x[v]
            for j in range(p - 1):
                for v in range(_LANES):
                    hist[j, v] = hist[j + 1, v]
            for v in range(_LANES):
                hist[p - 1, v] = t[v]
            if keep:
                for v in range(_LANES):
                    nu_out[rows[v], r] = t[v]
        for v in range(_LANES):
            b = rows[v]
            Q[b] = q[v]
            state[b, 0] = em2[v]
            state[b, 1] = em1[v]
            for j in range(p):
                state[b, 2 + j] = hist[j, v]
    return Q


# ------------------------------------------------------------------ models


def factor_from_kalman(kalman: KalmanNoiseModel, p: int) -> np.ndarray:
    """Rows Lrow[g, j] = L[g, g - 1 - j] of the banded factor of Cov(t), from Kalman gains.

    The filter's innovations of e are those of t (the map is triangular with unit diagonal),
    so D = s and L_t = T L_e with T the second difference and L_e[r, c] = H F^{r - c} K_c
    (r > c), the weight of innovation c in the prediction of e_r. Taking the factor from the
    integrator-state filter keeps it accurate: the direct banded recursion on Cov(t) loses
    digits, because the white part of e (the acceleration term) makes t nearly
    non-invertible (a double zero near z = 1).
    """
    ss, K = kalman.ss, kalman.K
    n = K.shape[0]
    Le = np.zeros((p + 1, n))  # Le[m, c] = L_e[c + m, c]
    Le[0] = 1.0
    W = K.copy()
    for m in range(1, p + 1):
        W = W @ ss.F.T
        Le[m] = W @ ss.H

    def at(m: int, c: np.ndarray) -> np.ndarray:
        return Le[m, c] if m >= 0 else np.zeros(c.size)

    Lrow = np.zeros((n, p))
    for j in range(1, p + 1):
        g = np.arange(j, n)
        c = g - j
        second = g >= 2
        Lrow[g, j - 1] = np.where(second, at(j, c) - 2.0 * at(j - 1, c) + at(j - 2, c), at(j, c))
    return Lrow


class BandedNoiseModel:
    """Exact Gaussian likelihood of the residual under white sensor noise, for one vehicle.

    With `condition_on` (the residual at the grid points that no bridge parameter changes),
    only the bridge-dependent stretch [g0, g1) is filtered per evaluation: the state entering
    it is fixed, and the innovations after it are affine in the state leaving it (the last two
    residuals and p innovations), so their sum of squares is a precomputed quadratic form.
    """

    def __init__(self, problem, vehicle):
        kalman = KalmanNoiseModel(problem, vehicle)
        self.layout = kalman.layout
        if self.layout.bandwidth > _MAX_BAND:
            raise DataError(f"whitened likelihood: at most {_MAX_BAND - 1} rear-axle taps")
        self.n = self.layout.n_grid
        self.Lrow = factor_from_kalman(kalman, self.layout.bandwidth)
        self.d = kalman.s
        self.inv_d = 1.0 / self.d
        self.logdet = kalman.logdet
        self._split = None

    @property
    def state_size(self) -> int:
        return self.layout.bandwidth + 2

    def _run(self, e, g0, state=None, innovations=False):
        e = np.ascontiguousarray(np.atleast_2d(e), dtype=float)
        if state is None:
            state = np.zeros((e.shape[0], self.state_size))
        nu = np.empty(e.shape if innovations else (0, 0))
        Q = _whiten(e, self.Lrow, self.inv_d, g0, state, nu)
        return Q, state, nu

    def condition_on(self, fixed: np.ndarray, g0: int, g1: int) -> None:
        """Precompute everything outside the bridge-dependent stretch [g0, g1) of the grid."""
        fixed = np.asarray(fixed, dtype=float)
        q_before, state_before, _ = self._run(fixed[:g0][None], 0)
        # Innovations after g1: nu = nu0 + B s, s the state leaving the stretch (linearity:
        # the fixed data from a zero state, then zero data from each unit state).
        ns, m = self.state_size, self.n - g1
        data = np.zeros((1 + ns, m))
        data[0] = fixed[g1:]
        state = np.vstack([np.zeros((1, ns)), np.eye(ns)])
        _, _, nu = self._run(data, g1, state, innovations=True)
        nu0, B = nu[0], nu[1:].T  # (m,), (m, ns)
        inv_d = self.inv_d[g1:]
        self._split = (
            g0, g1, float(q_before[0]), state_before,
            float(np.sum(nu0**2 * inv_d)), B.T @ (nu0 * inv_d), (B.T * inv_d) @ B,
        )  # fmt: skip

    def stretch_mahalanobis(self, e_stretch: np.ndarray) -> np.ndarray:
        """Q for residuals that differ from the conditioned ones only on [g0, g1):
        e_stretch (n_sets, g1 - g0) holds their values there."""
        g0, _g1, q_before, state_before, c0, b, Qm = self._split
        e_stretch = np.atleast_2d(e_stretch)
        state = np.repeat(state_before, e_stretch.shape[0], axis=0)
        q, s, _ = self._run(e_stretch, g0, state)
        return q_before + q + c0 + 2.0 * s @ b + np.einsum("si,ij,sj->s", s, Qm, s)

    def mahalanobis(self, e: np.ndarray) -> np.ndarray:
        """sum_g nu_g^2 / d_g for residuals e (n_sets, n_grid)."""
        e = np.atleast_2d(e)
        if self._split is None:
            return self._run(e, 0)[0]
        g0, g1 = self._split[:2]
        return self.stretch_mahalanobis(e[:, g0:g1])
