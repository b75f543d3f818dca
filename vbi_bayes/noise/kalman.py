"""Kalman filter of the residual's sensor noise on the integrator states (the reference).

White sensor noise (unit variance per sample and channel) enters the inverse map linearly:
each axle's input profile is u = h . (a, v, z) over the channels of its contact equation, with
(v, z) the Newmark integrals of the accelerations a, and the rear axle's grid value is the
interpolation sum_t c_t u_2[r0 + g + t]. The residual noise e_g is therefore the output of a
linear state-space model driven by white noise, X_{g+1} = F X_g + G w_{g+1}, e_g = H X_g:

    state = [front channels' (a, v, z) at sample k_f + g]
          + [rear channels' (a, v, z) at sample r0 + g + T - 1 (the newest tap)]
          + [rear input profile u_2 at samples r0 + g .. r0 + g + T - 2 (the older taps)].

A Kalman filter gives the exact prediction errors nu_g and variances s_g. This is the first,
plain implementation of the whitened likelihood: the fast one (`noise_model`) takes its
factor from these gains, and the tests and `benchmarks/bench_likelihood.py` compare against
`KalmanNoiseModel` directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from vbi_bayes.errors import DataError
from vbi_bayes.noise.layout import NoiseLayout, axle_coefficients


@dataclass(frozen=True)
class NoiseStateSpace:
    """Residual noise as X_{g+1} = F X_g + G w_{g+1}, e_g = H X_g, w ~ N(0, I), X_0 ~ N(0, P0)."""

    F: np.ndarray
    G: np.ndarray
    H: np.ndarray
    P0: np.ndarray


def _channel_transition(
    dt: float, phi: float = 0.0, scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Newmark integration of one channel: state (a_k, v_k, z_k), input the new noise w_k.

    The noise a is AR(1), a_k = phi a_{k-1} + scale sqrt(1 - phi^2) w_k (stationary sd
    `scale`); phi = 0, scale = 1 is white unit noise.
    """
    F = np.array(
        [
            [phi, 0.0, 0.0],
            [0.5 * dt * (1.0 + phi), 1.0, 0.0],
            [0.25 * dt * dt * (1.0 + phi), dt, 1.0],
        ]
    )
    q = scale * np.sqrt(1.0 - phi * phi)
    G = q * np.array([1.0, 0.5 * dt, 0.25 * dt * dt])
    return F, G


def _chain_blocks(dt: float, noise: tuple[np.ndarray, np.ndarray]):
    """Block transition Fb (3 n_ch, 3 n_ch) and input Gb (3 n_ch, n_ch) of n_ch channels with
    noise = (scales, phis) per channel."""
    scales, phis = noise
    n_ch = len(scales)
    Fb = np.zeros((3 * n_ch, 3 * n_ch))
    Gb = np.zeros((3 * n_ch, n_ch))
    for c in range(n_ch):
        Fc, Gc = _channel_transition(dt, float(phis[c]), float(scales[c]))
        Fb[3 * c : 3 * c + 3, 3 * c : 3 * c + 3] = Fc
        Gb[3 * c : 3 * c + 3, c] = Gc
    return Fb, Gb


def _chain_cov(n_ch: int, steps: int, dt: float, noise=None):
    """Covariance of n_ch integration chains `steps` samples after k = 0 (a_0 stationary)."""
    noise = noise if noise is not None else (np.ones(n_ch), np.zeros(n_ch))
    Fb, Gb = _chain_blocks(dt, noise)
    P = np.diag(np.ravel(np.outer(np.asarray(noise[0], float) ** 2, [1.0, 0.0, 0.0])))
    # P_k = F^k P_0 F^kT + S_k, S_k = sum_{j<k} F^j W F^jT, by doubling over k's binary digits
    # (S_{a+b} = S_b + F^b S_a F^bT): log2(steps) products instead of `steps`.
    Fk, Sk = np.eye(Fb.shape[0]), np.zeros_like(Fb)
    Fp, Sp = Fb, Gb @ Gb.T  # F^(2^i), S_(2^i)
    k = steps
    while k:
        if k & 1:
            Fk, Sk = Fp @ Fk, Sp + Fp @ Sk @ Fp.T
        k >>= 1
        if k:
            Fp, Sp = Fp @ Fp, Sp + Fp @ Sp @ Fp.T
    return Fk @ P @ Fk.T + Sk, Fb, Gb


def noise_state_space(
    vehicle, layout: NoiseLayout, scales: np.ndarray | None = None, phi: np.ndarray | None = None
) -> NoiseStateSpace:
    """State-space model of the residual noise on the grid.

    scales, phi: per vehicle channel (n_dof,), the noise's sd and AR(1) coefficient (default:
    white unit noise on every channel).
    """
    ch_f, hf, ch_r, hr = axle_coefficients(vehicle)
    n_dof = vehicle.n_dof
    scales = np.ones(n_dof) if scales is None else np.asarray(scales, dtype=float)
    phi = np.zeros(n_dof) if phi is None else np.asarray(phi, dtype=float)
    h_f, h_r = hf.ravel(), hr.ravel()
    n_cf, n_cr = hf.shape[0], hr.shape[0]
    taps = layout.rear_taps
    n_old = taps.size - 1  # older rear taps held as values
    nf, nr = 3 * n_cf, 3 * n_cr
    n = nf + nr + n_old
    front_noise, rear_noise = (scales[ch_f], phi[ch_f]), (scales[ch_r], phi[ch_r])
    F = np.zeros((n, n))
    G = np.zeros((n, n_cf + n_cr))
    F[:nf, :nf], G[:nf, :n_cf] = _chain_blocks(layout.dt, front_noise)
    F[nf : nf + nr, nf : nf + nr], G[nf : nf + nr, n_cf:] = _chain_blocks(layout.dt, rear_noise)
    old = nf + nr
    for t in range(n_old - 1):  # the tap values shift by one sample per grid point
        F[old + t, old + t + 1] = 1.0
    if n_old:
        F[n - 1, nf:old] = h_r  # the newest tap becomes the youngest held value
    H = np.zeros(n)
    H[:nf] = h_f
    H[nf:old] = -taps[-1] * h_r
    H[old:] = -taps[:-1]
    P0 = np.zeros((n, n))
    P0[:nf, :nf] = _chain_cov(n_cf, layout.front_start, layout.dt, front_noise)[0]
    # Rear: the chain at the first tap, then n_old steps that append each tap's value.
    P, Fb, Gb = _chain_cov(n_cr, layout.rear_start, layout.dt, rear_noise)
    for m in range(n_old):
        A = np.zeros((nr + m + 1, nr + m))
        A[:nr, :nr] = Fb
        A[nr : nr + m, nr : nr + m] = np.eye(m)
        A[nr + m, :nr] = h_r
        B = np.zeros((nr + m + 1, n_cr))
        B[:nr] = Gb
        P = A @ P @ A.T + B @ B.T
    P0[nf:, nf:] = P
    return NoiseStateSpace(F, G, H, P0)


@njit(cache=True, nogil=True)
def _kalman_gains(F, GGt, M, P0, n_grid):
    """Gains K (n_grid, m, n) and innovation variances s (n_grid, m) of the filter
    (data-independent) that observes the m rows of M at every grid point, one row after the
    other (no measurement noise: each row's innovation is conditioned on the rows before it;
    m = 1 for the residual e alone, more for the cross-pass contrasts)."""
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


@njit(cache=True, nogil=True)
def update_lanes(x, gain, nu, inv_s, Q):
    """One scalar observation's update of sets side by side (innermost): Q += nu^2 / s and
    x += gain nu, for the states x (n, n_sets), the innovations nu (n_sets,) and gain (n,)."""
    for b in range(nu.size):
        Q[b] += nu[b] * nu[b] * inv_s
    for j in range(gain.size):
        c = gain[j]
        if c != 0.0:
            for b in range(nu.size):
                x[j, b] += c * nu[b]


@njit(cache=True, nogil=True)
def _filter(e, f_ptr, f_col, f_val, H, K, s, x_prior, g0, g1):
    """Run the filter over grid points g0..g1-1 for a batch of residuals e (n_sets, n_grid).

    F is given in CSR form (f_ptr, f_col, f_val): it is mostly zeros. x_prior: (n_sets, n)
    posterior state at g0 - 1 (zeros with g0 = 0: the prior mean). Returns sum nu^2 / s over
    the range and the posterior state at g1 - 1.
    """
    n_sets = e.shape[0]
    n = H.size
    Q = np.zeros(n_sets)
    X = x_prior.copy()
    xp = np.empty(n)
    for b in range(n_sets):
        x = X[b]
        for g in range(g0, g1):
            if g > 0:
                for i in range(n):
                    acc = 0.0
                    for p in range(f_ptr[i], f_ptr[i + 1]):
                        acc += f_val[p] * x[f_col[p]]
                    xp[i] = acc
            else:
                xp[:] = x
            nu = e[b, g]
            for i in range(n):
                nu -= H[i] * xp[i]
            Q[b] += nu * nu / s[g]
            for i in range(n):
                x[i] = xp[i] + K[g, i] * nu
    return Q, X


def sparse_rows(F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """F in CSR form (row pointers, columns, values), as `_filter` takes it."""
    nz = F != 0.0
    return (
        np.concatenate([[0], np.cumsum(nz.sum(axis=1))]).astype(np.int64),
        np.nonzero(nz)[1].astype(np.int64),
        F[nz],
    )


class KalmanNoiseModel:
    """The whitened likelihood's Q and logdet by a Kalman filter, set by set (the reference).

    With `condition_on`, only the stretch [g0, g1) is filtered per evaluation: the state
    entering it is fixed and the innovations after it are a quadratic form in the state
    leaving it.
    """

    def __init__(self, problem, vehicle):
        layout = NoiseLayout.from_problem(problem)
        self.layout = layout
        self.ss = noise_state_space(vehicle, layout)
        ss = self.ss
        K, s = _kalman_gains(ss.F, ss.G @ ss.G.T, ss.H[None, :], ss.P0, layout.n_grid)
        self.K, self.s = np.ascontiguousarray(K[:, 0]), np.ascontiguousarray(s[:, 0])
        if not np.all(self.s > 0):
            raise DataError("whitened likelihood: singular residual noise covariance")
        self._csr = sparse_rows(ss.F)
        self.n = layout.n_grid
        self.logdet = float(np.sum(np.log(self.s)))
        self._split = None

    def _run(self, e, x_prior, g0, g1):
        return _filter(e, *self._csr, self.ss.H, self.K, self.s, x_prior, g0, g1)

    def condition_on(self, fixed: np.ndarray, g0: int, g1: int) -> None:
        """Precompute everything outside the bridge-dependent stretch [g0, g1) of the grid."""
        n = self.ss.H.size
        e = np.ascontiguousarray(np.atleast_2d(fixed), dtype=float)
        q_before, x_before = self._run(e, np.zeros((1, n)), 0, g0)
        F, H = self.ss.F, self.ss.H
        m = self.n - g1
        nu0 = np.empty(m)
        B = np.empty((m, n))
        x = np.zeros(n)
        D = np.eye(n)
        for r, g in enumerate(range(g1, self.n)):
            xp = F @ x
            Dp = F @ D
            nu0[r] = e[0, g] - H @ xp
            B[r] = -H @ Dp
            x = xp + self.K[g] * nu0[r]
            D = Dp + np.outer(self.K[g], B[r])
        inv_s = 1.0 / self.s[g1:]
        self._split = (
            g0, g1, float(q_before[0]), x_before,
            float(np.sum(nu0**2 * inv_s)), B.T @ (nu0 * inv_s), (B.T * inv_s) @ B,
        )  # fmt: skip

    def mahalanobis(self, e: np.ndarray) -> np.ndarray:
        """sum_g nu_g^2 / s_g for residuals e (n_sets, n_grid)."""
        e = np.ascontiguousarray(np.atleast_2d(e), dtype=float)
        n = self.ss.H.size
        if self._split is None:
            return self._run(e, np.zeros((e.shape[0], n)), 0, self.n)[0]
        g0, g1, q_before, x_before, c0, b, Qm = self._split
        x0 = np.repeat(x_before, e.shape[0], axis=0)
        q, x = self._run(e, x0, g0, g1)
        return q_before + q + c0 + 2.0 * x @ b + np.einsum("si,ij,sj->s", x, Qm, x)
