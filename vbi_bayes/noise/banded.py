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
`likelihood`). With vehicle parameters free every set has its own: `NoiseGram` gives the band
of Cov(t) as a quadratic form in the vehicle's contact coefficients, and
`whitened_mahalanobis_batch` factorises it directly and filters in one compiled pass per set,
freezing the factor once its rows settle (`STEADY_TOLERANCE`). That direct factorisation of
Cov(t) loses digits in double precision (the white acceleration term makes t nearly
non-invertible, a double zero near z = 1): log L comes out within about 5e-3 of the exact
value (of 3e4..7e4), the stated tolerance of that path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numba.np.numpy_support import carray

from vbi_bayes.errors import DataError
from vbi_bayes.identify.kernel_tools import stack_f64 as _stack_f64
from vbi_bayes.noise.kalman import KalmanNoiseModel
from vbi_bayes.noise.layout import NoiseLayout

#: Quantities per channel, in the order of the coefficients h: acceleration, velocity, position.
_QUANTITIES = 3
#: Rows of the factor change by less than this (relative, per grid point) in the steady state.
STEADY_TOLERANCE = 1e-11
#: Sets filtered side by side in the compiled loop.
_LANES = 8
#: Largest bandwidth p the compiled filter holds (rear taps + 1).
_MAX_BAND = 16
_HIST_SIZE = _MAX_BAND * _LANES
# The vehicle-free kernel keeps the last rows of the factor in a ring of _RING rows (a power of
# two above _MAX_BAND, so that a row's slot is g & _RING_MASK).
_RING = 32
_RING_MASK = _RING - 1
_RING_SIZE = _RING * _MAX_BAND * _LANES
_DRING_SIZE = _RING * _LANES
_GAMMA_SIZE = (_MAX_BAND + 1) * _LANES
#: The vehicle-free kernel sums log D and checks for the steady state every this many points.
_CHECK_EVERY = 8
#: Most terms of the vehicle-only residual the kernel forms off the bridge (2 axles x (1 + 8)).
_MAX_TERMS = 32
_TERMS_SIZE = _MAX_TERMS * _LANES


# ------------------------------------------------------------------ covariance of t


def _second_difference_weights(dt: float) -> np.ndarray:
    """W (3, 3): the second difference of (a, v, z)_k is sum_j W[x, j] a_{k-j} (Newmark)."""
    h = 0.25 * dt * dt
    return np.array([[1.0, -2.0, 1.0], [0.5 * dt, 0.0, -0.5 * dt], [h, 2.0 * h, h]])


def _integrator_rows(k: int, n: int, dt: float) -> np.ndarray:
    """(3, n): coefficients of a_0..a_{n-1} in a_k, v_k, z_k (Newmark from rest, a_0 = w_0)."""
    rows = np.zeros((_QUANTITIES, n))
    rows[0, k] = 1.0
    if k >= 1:
        m = np.arange(1, k)
        rows[1, 0] = rows[1, k] = 0.5 * dt
        rows[1, m] = dt
        rows[2, 0] = 0.25 * dt * dt * (2 * k - 1)
        rows[2, m] = dt * dt * (k - m)
        rows[2, k] = 0.25 * dt * dt
    return rows


def _axle_basis(start: int, taps: np.ndarray, layout: NoiseLayout, n: int) -> np.ndarray:
    """(head, 3, n): per row of t and quantity, its coefficients on one channel's noise."""
    W = _second_difference_weights(layout.dt)
    basis = np.zeros((layout.head, _QUANTITIES, n))
    for r in range(layout.head):
        for t, c in enumerate(taps):
            k = start + r + t
            if r < 2:
                basis[r] += c * _integrator_rows(k, n, layout.dt)
            else:
                for j in range(3):
                    basis[r, :, k - j] += c * W[:, j]
    return basis


def _gram(basis: np.ndarray) -> np.ndarray:
    """(head, head, 3, 3): inner products of the basis rows over the noise samples."""
    b = basis.reshape(-1, basis.shape[-1])
    g = b @ b.T
    h = basis.shape[0]
    return g.reshape(h, _QUANTITIES, h, _QUANTITIES).transpose(0, 2, 1, 3)


@dataclass(frozen=True)
class NoiseGram:
    """Vehicle-independent part of the covariance of t: per axle, (head, head, 3, 3)."""

    layout: NoiseLayout
    front: np.ndarray
    rear: np.ndarray

    @classmethod
    def build(cls, layout: NoiseLayout) -> NoiseGram:
        n = max(layout.front_start, layout.rear_start + layout.rear_taps.size) + layout.head + 1
        front = _gram(_axle_basis(layout.front_start, np.ones(1), layout, n))
        rear = _gram(_axle_basis(layout.rear_start, layout.rear_taps, layout, n))
        return cls(layout, front, rear)

    def covariance(self, h_front: np.ndarray, h_rear: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Head block (n_v, head, head) and stationary band gamma (n_v, p + 1) of Cov(t).

        h_front, h_rear: (n_v, n_channels, 3) coefficients of each axle's channels. Front and
        rear channels are distinct, so their noises are independent and the covariances add.
        """
        head = np.einsum("vcx,rsxy,vcy->vrs", h_front, self.front, h_front)
        head += np.einsum("vcx,rsxy,vcy->vrs", h_rear, self.rear, h_rear)
        p = self.layout.bandwidth
        return head, np.ascontiguousarray(head[:, 2, 2 : 3 + p])


# ------------------------------------------------------------------ compiled kernels


@njit(cache=True, nogil=True)
def _band_factor(head, gamma, n, Lrow, d):
    """LDL^T of the banded covariance of t: Lrow[g, j] = L[g, g - 1 - j], d[g] = D[g]."""
    p = gamma.size - 1
    G = head.shape[0]
    for g in range(n):
        lo = max(0, g - p)
        for j in range(lo, g):
            a = head[g, j] if g < G else gamma[g - j]
            for k in range(lo, j):
                a -= Lrow[g, g - 1 - k] * d[k] * Lrow[j, j - 1 - k]
            Lrow[g, g - 1 - j] = a / d[j]
        a = head[g, g] if g < G else gamma[0]
        for k in range(lo, g):
            a -= Lrow[g, g - 1 - k] * Lrow[g, g - 1 - k] * d[k]
        d[g] = a


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
def _lane_residuals(e, column, cl, basis, n_terms, rows, buf):
    """buf[g, v] = the residual of lane v at grid point g (see `_whiten_batch`)."""
    for g in range(column.size):
        col = column[g]
        if col >= 0:
            for v in range(_LANES):
                buf[g, v] = e[rows[v], col]
        else:
            b = basis[g, 0]
            for v in range(_LANES):
                buf[g, v] = cl[0, v] * b
            for m in range(1, n_terms):
                b = basis[g, m]
                for v in range(_LANES):
                    buf[g, v] += cl[m, v] * b


@njit(cache=True, nogil=True)
def _whiten_batch(e, column, terms, basis, heads, gammas, tol, Q, logdet):
    """Factorise and filter per set (vehicle parameters free). The residual at grid point g is
    e[:, column[g]] where column[g] >= 0, else sum_t terms[t, :] basis[g, t] (the vehicle-only
    residual off the bridge, formed as `vehicle_batch.road_difference` forms it); e (n_sets,
    n_cols), terms (n_terms, n_sets), basis (n_grid, n_terms). heads (n_sets, G, G), gammas
    (n_sets, p + 1). The factor's rows are computed on the fly for
    _LANES sets side by side (the last p + 1 rows and their inverse pivots kept in a ring)
    until, for the whole group, every set's row changes by less than tol (relative) from one
    grid point to the next (checked every _CHECK_EVERY points); the rest of the grid is
    filtered with that row. log D is summed as the log of products of _CHECK_EVERY pivots
    over gamma_0 (each ratio is at most about 1). Returns the grid point where each group
    froze (n_grid if it never did)."""
    n_sets = e.shape[0]
    n = column.size
    n_terms = terms.shape[0]
    p = gammas.shape[1] - 1
    G = heads.shape[1]
    frozen_at = np.full(n_sets, n)
    ring = carray(_stack_f64(_RING_SIZE), (_RING, _MAX_BAND, _LANES))
    dring = carray(_stack_f64(_DRING_SIZE), (_RING, _LANES))
    iring = carray(_stack_f64(_DRING_SIZE), (_RING, _LANES))  # 1 / dring
    gam = carray(_stack_f64(_GAMMA_SIZE), (_MAX_BAND + 1, _LANES))
    hist = carray(_stack_f64(_HIST_SIZE), (_MAX_BAND, _LANES))  # last p innovations, oldest first
    coef = carray(_stack_f64(_HIST_SIZE), (_MAX_BAND, _LANES))  # frozen row, oldest lag first
    a = carray(_stack_f64(_LANES), (_LANES,))
    t = carray(_stack_f64(_LANES), (_LANES,))
    x = carray(_stack_f64(_LANES), (_LANES,))
    em1 = carray(_stack_f64(_LANES), (_LANES,))
    em2 = carray(_stack_f64(_LANES), (_LANES,))
    q = carray(_stack_f64(_LANES), (_LANES,))
    ld = carray(_stack_f64(_LANES), (_LANES,))
    prod = carray(_stack_f64(_LANES), (_LANES,))
    inv_g0 = carray(_stack_f64(_LANES), (_LANES,))
    inv = carray(_stack_f64(_LANES), (_LANES,))
    cl = carray(_stack_f64(_TERMS_SIZE), (_MAX_TERMS, _LANES))
    rows = np.empty(_LANES, dtype=np.int64)
    buf = np.empty((n, _LANES))
    for b0 in range(0, n_sets, _LANES):
        for v in range(_LANES):
            rows[v] = min(b0 + v, n_sets - 1)
            for m in range(n_terms):
                cl[m, v] = terms[m, rows[v]]
            for m in range(p + 1):
                gam[m, v] = gammas[rows[v], m]
            inv_g0[v] = 1.0 / gam[0, v]
            em1[v] = 0.0
            em2[v] = 0.0
            q[v] = 0.0
            ld[v] = 0.0
            prod[v] = 1.0
            for j in range(p):
                hist[j, v] = 0.0
        _lane_residuals(e, column, cl, basis, n_terms, rows, buf)
        g_end = n  # the first grid point filtered with the frozen row
        for g in range(n):
            cur = g & _RING_MASK
            lo = max(0, g - p)
            for m in range(p):
                for v in range(_LANES):
                    ring[cur, m, v] = 0.0
            for j in range(lo, g):
                if g < G:
                    for v in range(_LANES):
                        a[v] = heads[rows[v], g, j]
                else:
                    for v in range(_LANES):
                        a[v] = gam[g - j, v]
                rj = j & _RING_MASK
                for k in range(lo, j):
                    rk = k & _RING_MASK
                    for v in range(_LANES):
                        a[v] -= ring[cur, g - 1 - k, v] * dring[rk, v] * ring[rj, j - 1 - k, v]
                for v in range(_LANES):
                    ring[cur, g - 1 - j, v] = a[v] * iring[rj, v]
            if g < G:
                for v in range(_LANES):
                    a[v] = heads[rows[v], g, g]
            else:
                for v in range(_LANES):
                    a[v] = gam[0, v]
            for k in range(lo, g):
                rk = k & _RING_MASK
                for v in range(_LANES):
                    c = ring[cur, g - 1 - k, v]
                    a[v] -= c * c * dring[rk, v]
            for v in range(_LANES):
                dring[cur, v] = a[v]
                iring[cur, v] = 1.0 / a[v]
                prod[v] *= a[v] * inv_g0[v]
            # Filter grid point g with row g.
            for v in range(_LANES):
                x[v] = buf[g, v]
            if g >= 2:
                for v in range(_LANES):
                    t[v] = x[v] - 2.0 * em1[v] + em2[v]
            else:
                for v in range(_LANES):
                    t[v] = x[v]
            for j in range(p):
                for v in range(_LANES):
                    t[v] -= ring[cur, p - 1 - j, v] * hist[j, v]
            for v in range(_LANES):
                q[v] += t[v] * t[v] * iring[cur, v]
                em2[v] = em1[v]
                em1[v] = x[v]
            for j in range(p - 1):
                for v in range(_LANES):
                    hist[j, v] = hist[j + 1, v]
            for v in range(_LANES):
                hist[p - 1, v] = t[v]
            if (g + 1) % _CHECK_EVERY == 0:
                for v in range(_LANES):
                    ld[v] += np.log(prod[v])
                    prod[v] = 1.0
                if g > G + p:
                    prev = (g - 1) & _RING_MASK
                    moved = 0
                    for v in range(_LANES):
                        if abs(dring[cur, v] - dring[prev, v]) > tol * abs(dring[cur, v]):
                            moved += 1
                        for m in range(p):
                            c = ring[cur, m, v]
                            if abs(c - ring[prev, m, v]) > tol * max(abs(c), 1e-300):
                                moved += 1
                    if moved == 0:
                        g_end = g + 1
                        break
        # The steady state: every later row is row g_end - 1.
        last = (g_end - 1) & _RING_MASK
        for v in range(_LANES):
            ld[v] += np.log(prod[v]) + g_end * np.log(gam[0, v])
            inv[v] = iring[last, v]
            ld[v] += (n - g_end) * np.log(dring[last, v])
            for j in range(p):
                coef[j, v] = ring[last, p - 1 - j, v]
        for g in range(g_end, n):
            for v in range(_LANES):
                x[v] = buf[g, v]
                t[v] = x[v] - 2.0 * em1[v] + em2[v]
            for j in range(p):
                for v in range(_LANES):
                    t[v] -= coef[j, v] * hist[j, v]
            for v in range(_LANES):
                q[v] += t[v] * t[v] * inv[v]
                em2[v] = em1[v]
                em1[v] = x[v]
            for j in range(p - 1):
                for v in range(_LANES):
                    hist[j, v] = hist[j + 1, v]
            for v in range(_LANES):
                hist[p - 1, v] = t[v]
        for v in range(_LANES):
            Q[rows[v]] = q[v]
            logdet[rows[v]] = ld[v]
            frozen_at[rows[v]] = g_end
    return frozen_at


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
    Le = np.zeros((p + 1, n))  # Le[m, c] = L_e[c + m, c] = (H F^m) . K_c
    Le[0] = 1.0
    h = np.array(ss.H, dtype=float)
    for m in range(1, p + 1):  # the row H F^m, then all gains at once (not K F^T per power)
        h = ss.F.T @ h
        Le[m] = K @ h

    def at(m: int, c: np.ndarray) -> np.ndarray:
        return Le[m, c] if m >= 0 else np.zeros(c.size)

    Lrow = np.zeros((n, p))
    for j in range(1, p + 1):
        g = np.arange(j, n)
        c = g - j
        second = g >= 2
        Lrow[g, j - 1] = np.where(second, at(j, c) - 2.0 * at(j - 1, c) + at(j - 2, c), at(j, c))
    return Lrow


@dataclass(frozen=True)
class AffineSplit:
    """`BandedNoiseModel.condition_on_affine`'s precomputation: the stretch [g0, g1); the fixed
    rows' quadratic form outside it (n_terms, n_terms), their state entering it (n_terms,
    n_state), and the terms in the state s leaving it: 2 s cross c + s q_state s."""

    g0: int
    g1: int
    q_fixed: np.ndarray
    state_before: np.ndarray
    cross: np.ndarray
    q_state: np.ndarray


class BandedNoiseModel:
    """Exact Gaussian likelihood of the residual under white sensor noise, for one vehicle.

    With `condition_on` (the residual at the grid points that no bridge parameter changes),
    only the bridge-dependent stretch [g0, g1) is filtered per evaluation: the state entering
    it is fixed, and the innovations after it are affine in the state leaving it (the last two
    residuals and p innovations), so their sum of squares is a precomputed quadratic form.
    """

    def __init__(self, problem, vehicle):
        if np.any(vehicle.tyre_time_constants > 0.0):
            raise DataError("the banded recursion needs finite support: a damped tyre's filter "
                            "is IIR (use noise.varying.VaryingKalmanNoiseModel)")  # fmt: skip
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

    def condition_on_affine(self, basis: np.ndarray, g0: int, g1: int) -> AffineSplit:
        """`condition_on` for residuals whose values outside [g0, g1) are a combination
        c @ basis of fixed rows, basis (n_terms, n_grid), c per set (a free sensor gain:
        `identify.sensor_map`). The recursion is linear, so the part before g0 is a quadratic
        form in c and the state entering the stretch is c @ state; after g1 the innovations
        are affine in (c, the state leaving it)."""
        basis = np.atleast_2d(np.asarray(basis, dtype=float))
        n_terms, ns = basis.shape[0], self.state_size
        _, before, nu = self._run(basis[:, :g0], 0, innovations=True)
        q_before = (nu * self.inv_d[:g0]) @ nu.T
        data = np.zeros((n_terms + ns, self.n - g1))
        data[:n_terms] = basis[:, g1:]
        state = np.vstack([np.zeros((n_terms, ns)), np.eye(ns)])
        _, _, nu = self._run(data, g1, state, innovations=True)
        inv_d = self.inv_d[g1:]
        nu0, B = nu[:n_terms], nu[n_terms:]  # (n_terms, m), (ns, m)
        return AffineSplit(g0, g1, q_before + (nu0 * inv_d) @ nu0.T, before,
                           (B * inv_d) @ nu0.T, (B * inv_d) @ B.T)  # fmt: skip

    def affine_stretch_mahalanobis(
        self, split: AffineSplit, c: np.ndarray, e_stretch: np.ndarray
    ) -> np.ndarray:
        """Q of residuals that are c @ basis outside [g0, g1) (`condition_on_affine`) and
        e_stretch (n_sets, g1 - g0) on it; c (n_sets, n_terms)."""
        c = np.atleast_2d(c)
        state = c @ split.state_before
        q, s, _ = self._run(e_stretch, split.g0, state)
        return (q + np.einsum("si,ij,sj->s", c, split.q_fixed, c)
                + 2.0 * np.einsum("si,ij,sj->s", s, split.cross, c)
                + np.einsum("si,ij,sj->s", s, split.q_state, s))  # fmt: skip

    def innovations(self, e: np.ndarray) -> np.ndarray:
        """The whitened innovations nu_g / sqrt(d_g) of residuals e (n_sets, n_grid) over the
        whole grid (whatever `condition_on` fixed): their sum of squares is Q."""
        return self._run(e, 0, innovations=True)[2] * np.sqrt(self.inv_d)

    def mahalanobis(self, e: np.ndarray) -> np.ndarray:
        """sum_g nu_g^2 / d_g for residuals e (n_sets, n_grid)."""
        e = np.atleast_2d(e)
        if self._split is None:
            return self._run(e, 0)[0]
        g0, g1 = self._split[:2]
        return self.stretch_mahalanobis(e[:, g0:g1])


def whitened_mahalanobis_batch(
    gram: NoiseGram,
    e: np.ndarray,
    h_front: np.ndarray,
    h_rear: np.ndarray,
    tol: float = STEADY_TOLERANCE,
    off_bridge: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Q, logdet, frozen_at) per set, each set with its own vehicle coefficients.

    e (n_sets, n_grid); h_front, h_rear (n_sets, n_channels, 3). With off_bridge = (column,
    c, basis), e holds only some grid points: grid point g is e[:, column[g]] where
    column[g] >= 0 and c @ basis[g] elsewhere (c (n_sets, n_terms), basis (n_grid,
    n_terms)), so that the residual off the bridge is never stored. A set whose residual or
    covariance is not finite and positive gives Q = inf.
    """
    heads, gammas = gram.covariance(h_front, h_rear)
    return banded_filter_batch(e, heads, gammas, tol, off_bridge)


def banded_filter_batch(
    e: np.ndarray,
    heads: np.ndarray,
    gammas: np.ndarray,
    tol: float = STEADY_TOLERANCE,
    off_bridge: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Q, logdet, frozen_at) per set from each set's covariance of t: head block (n_sets,
    head, head) and stationary band (n_sets, p + 1); e and off_bridge as in
    `whitened_mahalanobis_batch`."""
    e = np.ascontiguousarray(e, dtype=float)
    if off_bridge is None:
        column, c, basis = np.arange(e.shape[1]), np.zeros((e.shape[0], 0)), np.zeros((0, 0))
    else:
        column, c, basis = off_bridge
        if c.shape[1] > _MAX_TERMS:
            raise DataError(f"whitened likelihood: at most {_MAX_TERMS} vehicle terms")
    Q = np.empty(e.shape[0])
    logdet = np.empty(e.shape[0])
    frozen = _whiten_batch(
        e, np.ascontiguousarray(column, dtype=np.int64), np.ascontiguousarray(c.T),
        np.ascontiguousarray(basis, dtype=float), heads, gammas, tol, Q, logdet,
    )  # fmt: skip
    bad = ~(np.isfinite(Q) & np.isfinite(logdet))
    Q[bad] = np.inf
    logdet[bad] = 0.0
    return Q, logdet, frozen
