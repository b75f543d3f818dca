"""Kalman filter of the residual's sensor noise on the integrator states (the reference).

White sensor noise (unit variance per sample and channel) enters the inverse map linearly:
each axle's input profile is u = h . (a, v, z) over the channels of its contact equation, with
(v, z) the Newmark integrals of the accelerations a, and the rear axle's grid value is the
interpolation sum_t c_t u_2[r0 + g + t]. The residual noise e_g is therefore the output of a
linear state-space model driven by white noise, X_{g+1} = F X_g + G w_{g+1}, e_g = H X_g:

    state = [front channels' (a, v, z) at sample k_f + g]
          + [rear channels' (a, v, z) at sample r0 + g + T - 1 (the newest tap)]
          + [rear input profile u_2 at samples r0 + g .. r0 + g + T - 2 (the older taps)].

Through a damped tyre (c_u > 0) the input profile is the exponential-rule filter of
k_u u + c_u u' = g (docs/model.md section 9): sum_j a_j u_{k-j} = sum_j b_j x_{k-j} with
x = h . (a, v, z), of order p (3). In direct form II transposed u_k = b_0 x_k + s_1 (the
state s at k - 1): each axle's chains take p more states (`_tyre_chains`), u reads
(b_0 h, 1, 0, ...) from them, and the static start gives s_{-1} its rest value. An IIR
filter: the banded recursion (`noise.banded`), which needs finite support, does not apply,
and the whitened likelihood runs the time-varying filter of `noise.varying` instead.

Coloured noise takes each channel's state-space form from its noise model
(`noise.base.ChannelNoise`: a = c . s with s_k = A s_{k-1} + b w_k): the channel's chain is
then (s, v, z), and a = c . s where white noise has a itself (`_channel_transition`).

A Kalman filter gives the exact prediction errors nu_g and variances s_g. This is the first,
plain implementation of the whitened likelihood: the fast one (`noise_model`) takes its
factor from these gains, and the tests and `benchmarks/bench_likelihood.py` compare against
`KalmanNoiseModel` directly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from vbi_bayes.errors import DataError
from vbi_bayes.noise.base import UNIT_WHITE, ChannelNoise, first_order_channels
from vbi_bayes.noise.layout import NoiseLayout, axle_coefficients
from vbi_bayes.physics.newmark import tyre_filter_coefficients, tyre_static_state


@dataclass(frozen=True)
class NoiseStateSpace:
    """Residual noise as X_{g+1} = F X_g + G w_{g+1}, e_g = H X_g, w ~ N(0, I), X_0 ~ N(0, P0).

    The first n_front states are the front axle's chains (their noise the first
    n_front_inputs columns of G), then the rear axle's (n_rear states), then the held rear
    taps; h_front (n_front,) and h_rear (n_rear,) read each axle's input profile u from its
    chains' states."""

    F: np.ndarray
    G: np.ndarray
    H: np.ndarray
    P0: np.ndarray
    n_front: int
    n_front_inputs: int
    h_front: np.ndarray
    h_rear: np.ndarray


#: The noise of a group of channels: one `ChannelNoise` each, or the (scales, phis) arrays
#: of first-order (white or AR(1)) noise per channel.
Noise = Sequence[ChannelNoise] | tuple[np.ndarray, np.ndarray]


def channel_noises(noise: Noise | None, n_ch: int | None = None) -> tuple[ChannelNoise, ...]:
    """`noise` as one `ChannelNoise` per channel (None: white unit noise on each of n_ch)."""
    if noise is None:
        if n_ch is None:
            raise ValueError("channel_noises: no noise and no number of channels")
        return (UNIT_WHITE,) * n_ch
    if all(isinstance(c, ChannelNoise) for c in noise):
        out = tuple(noise)
    else:
        out = first_order_channels(*noise)
    if n_ch is not None and len(out) != n_ch:
        raise ValueError(f"noise of {len(out)} channels given for {n_ch}")
    return out


def _channel_transition(dt: float, noise: ChannelNoise) -> tuple[np.ndarray, np.ndarray]:
    """Newmark integration of one channel: state (s_k, v_k, z_k), input the new noise w_k.

    The noise a_k = c . s_k, s_k = A s_{k-1} + b w_k (`ChannelNoise`); the integrals take
    v_k = v_{k-1} + dt (a_{k-1} + a_k) / 2 and z_k = z_{k-1} + dt v_{k-1} + dt^2 (a_{k-1} +
    a_k) / 4. With AR(1) noise (one state, A = phi, b = sd sqrt(1 - phi^2)) the state is
    (a, v, z); phi = 0, sd = 1 is white unit noise.
    """
    p = noise.order
    ca = noise.c + noise.c @ noise.A  # a_{k-1} + a_k, less the new noise, from s_{k-1}
    F = np.zeros((p + 2, p + 2))
    F[:p, :p] = noise.A
    F[p, :p] = 0.5 * dt * ca
    F[p, p] = 1.0
    F[p + 1, :p] = 0.25 * dt * dt * ca
    F[p + 1, p] = dt
    F[p + 1, p + 1] = 1.0
    cb = noise.c @ noise.b
    G = np.r_[noise.b, cb * np.array([0.5 * dt, 0.25 * dt * dt])]
    return F, G


def _chain_blocks(dt: float, noise: Noise):
    """Block transition Fb (N, N) and input Gb (N, n_ch) of n_ch channels' chains (N: their
    states, p + 2 per channel of noise order p), noise as `channel_noises` takes it."""
    noises = channel_noises(noise)
    start = np.r_[0, np.cumsum([c.order + 2 for c in noises])]
    Fb = np.zeros((start[-1], start[-1]))
    Gb = np.zeros((start[-1], len(noises)))
    for c, cn in enumerate(noises):
        Fc, Gc = _channel_transition(dt, cn)
        Fb[start[c] : start[c + 1], start[c] : start[c + 1]] = Fc
        Gb[start[c] : start[c + 1], c] = Gc
    return Fb, Gb


def _chain_start(noises: Sequence[ChannelNoise]) -> np.ndarray:
    """The chains' covariance at k = 0: each noise stationary, its integrals zero."""
    start = np.r_[0, np.cumsum([c.order + 2 for c in noises])]
    P = np.zeros((start[-1], start[-1]))
    for c, cn in enumerate(noises):
        P[start[c] : start[c] + cn.order, start[c] : start[c] + cn.order] = cn.P
    return P


def _observation(h: np.ndarray, noises: Sequence[ChannelNoise]) -> np.ndarray:
    """The row that reads u = sum_c h_c . (a, v, z)_c from the chains' states, h (n_ch, 3)."""
    return np.concatenate([np.r_[hc[0] * cn.c, hc[1:]] for hc, cn in zip(h, noises, strict=True)])


def _tyre_chains(Fb, Gb, P, h, tau: float, dt: float):
    """An axle's chains (Fb, Gb, their covariance P at k = 0, observation h of x = g / k)
    through its tyre filter (module docstring): p more states, the filter's DF2T state
    s_{k-1}, whose next value is (b_i - a_i b_0) h . X_k - a_i s_1 + s_{i+1}; the observation
    of u is (b_0 h, 1, 0, ...); at k = 0 s_{-1} = z (h . X_0), z the static state per unit
    input (the static start). tau = 0 returns them as they are."""
    if tau == 0.0:
        return Fb, Gb, P, h
    b, a = tyre_filter_coefficients(tau, dt)
    n, p = h.size, b.size - 1
    F = np.zeros((n + p, n + p))
    F[:n, :n] = Fb
    F[n:, :n] = np.outer(b[1:] - a[1:] * b[0], h)
    F[n:, n] = -a[1:]
    F[n + np.arange(p - 1), n + 1 + np.arange(p - 1)] += 1.0  # s_{i+1} moves up
    T = np.vstack([np.eye(n), np.outer(tyre_static_state(b, a), h)])
    G = np.vstack([Gb, np.zeros((p, Gb.shape[1]))])
    return F, G, T @ P @ T.T, np.r_[b[0] * h, 1.0, np.zeros(p - 1)]


def _chain_cov(
    n_ch: int, steps: int, dt: float, noise: Noise | None = None,
    h: np.ndarray | None = None, tau: float = 0.0,
):  # fmt: skip
    """Covariance of n_ch integration chains `steps` samples after k = 0 (the noise
    stationary), with the tyre filter's state when tau > 0 (h: the observation of x)."""
    noises = channel_noises(noise, n_ch)
    Fb, Gb = _chain_blocks(dt, noises)
    P = _chain_start(noises)
    if tau > 0.0:
        Fb, Gb, P, _ = _tyre_chains(Fb, Gb, P, h, tau, dt)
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
    vehicle,
    layout: NoiseLayout,
    scales: np.ndarray | None = None,
    phi: np.ndarray | None = None,
    noise: Sequence[ChannelNoise] | None = None,
) -> NoiseStateSpace:
    """State-space model of the residual noise on the grid.

    noise: one `ChannelNoise` per vehicle channel (n_dof), what a noise model gives
    (`NoiseModel.channel_noise`); or scales, phi: per vehicle channel (n_dof,), the noise's
    sd and AR(1) coefficient. Default: white unit noise on every channel. A damped tyre
    (vehicle.contact_c > 0) adds its filter's state to that axle's chains (`_tyre_chains`).
    """
    ch_f, hf, ch_r, hr = axle_coefficients(vehicle)
    tau_f, tau_r = (float(t) for t in vehicle.tyre_time_constants[:2])
    n_dof = vehicle.n_dof
    if noise is None:
        scales = np.ones(n_dof) if scales is None else np.asarray(scales, dtype=float)
        phi = np.zeros(n_dof) if phi is None else np.asarray(phi, dtype=float)
        noise = first_order_channels(scales, phi)
    noise = channel_noises(noise, n_dof)
    front_noise, rear_noise = [noise[c] for c in ch_f], [noise[c] for c in ch_r]
    x_f, x_r = _observation(hf, front_noise), _observation(hr, rear_noise)  # of x = g / k
    n_cf, n_cr = hf.shape[0], hr.shape[0]
    dt = layout.dt
    front = _tyre_chains(*_chain_blocks(dt, front_noise), _chain_start(front_noise), x_f, tau_f, dt)
    rear = _tyre_chains(*_chain_blocks(dt, rear_noise), _chain_start(rear_noise), x_r, tau_r, dt)
    h_f, h_r = front[3], rear[3]  # the observations of u
    taps = layout.rear_taps
    n_old = taps.size - 1  # older rear taps held as values
    nf, nr = h_f.size, h_r.size
    n = nf + nr + n_old
    F = np.zeros((n, n))
    G = np.zeros((n, n_cf + n_cr))
    F[:nf, :nf], G[:nf, :n_cf] = front[:2]
    F[nf : nf + nr, nf : nf + nr], G[nf : nf + nr, n_cf:] = rear[:2]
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
    P0[:nf, :nf] = _chain_cov(n_cf, layout.front_start, dt, front_noise, x_f, tau_f)[0]
    # Rear: the chain at the first tap, then n_old steps that append each tap's value.
    P, Fb, Gb = _chain_cov(n_cr, layout.rear_start, dt, rear_noise, x_r, tau_r)
    for m in range(n_old):
        A = np.zeros((nr + m + 1, nr + m))
        A[:nr, :nr] = Fb
        A[nr : nr + m, nr : nr + m] = np.eye(m)
        A[nr + m, :nr] = h_r
        B = np.zeros((nr + m + 1, n_cr))
        B[:nr] = Gb
        P = A @ P @ A.T + B @ B.T
    P0[nf:, nf:] = P
    return NoiseStateSpace(F, G, H, P0, nf, n_cf, h_f, h_r)


@njit(cache=True, nogil=True)
def _kalman_gains(F, GGt, M, P0, n_grid):
    """Gains K (n_grid, m, n) and innovation variances s (n_grid, m) of the filter
    (data-independent) that observes the m rows of M at every grid point, one row after the
    other (no measurement noise: each row's innovation is conditioned on the rows before it;
    m = 1 for the residual e alone, more for the cross-pass contrasts). F P F^T runs over F's
    non-zeros only (integrator chains: about 2 per row), in place."""
    n, m = F.shape[0], M.shape[0]
    ptr = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        ptr[i + 1] = ptr[i] + np.sum(F[i] != 0.0)
    cols = np.empty(ptr[n], dtype=np.int64)
    vals = np.empty(ptr[n])
    q = 0
    for i in range(n):
        for c in range(n):
            if F[i, c] != 0.0:
                cols[q] = c
                vals[q] = F[i, c]
                q += 1
    K = np.empty((n_grid, m, n))
    s = np.empty((n_grid, m))
    P = P0.copy()
    T = np.empty((n, n))
    PH = np.empty(n)
    for g in range(n_grid):
        if g > 0:
            for i in range(n):  # T = F P
                for c in range(n):
                    acc = 0.0
                    for q in range(ptr[i], ptr[i + 1]):
                        acc += vals[q] * P[cols[q], c]
                    T[i, c] = acc
            for i in range(n):  # P = T F^T + G G^T
                for j in range(n):
                    acc = GGt[i, j]
                    for q in range(ptr[j], ptr[j + 1]):
                        acc += vals[q] * T[i, cols[q]]
                    P[i, j] = acc
        for j in range(m):
            sj = 0.0
            for i in range(n):
                acc = 0.0
                for c in range(n):
                    acc += P[i, c] * M[j, c]
                PH[i] = acc
                sj += M[j, i] * acc
            s[g, j] = sj
            for i in range(n):
                K[g, j, i] = PH[i] / sj
            for i in range(n):
                for c in range(n):
                    P[i, c] -= K[g, j, i] * PH[c]
        for i in range(n):
            for c in range(i + 1, n):
                a = 0.5 * (P[i, c] + P[c, i])
                P[i, c] = a
                P[c, i] = a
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

    def __init__(self, problem, vehicle, state_space: NoiseStateSpace | None = None):
        """state_space: the residual's model when it is not the sensor noise's alone (the
        discrepancy's states appended, `noise.discrepancy`); default `noise_state_space`."""
        layout = NoiseLayout.from_problem(problem)
        self.layout = layout
        # The map's channel scales: its noise sd relative to the recorded one (sensor gains).
        scales = getattr(problem, "channel_noise_scale", None)
        self.ss = noise_state_space(vehicle, layout, scales) if state_space is None else state_space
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

    def innovations(self, e: np.ndarray) -> np.ndarray:
        """The whitened innovations nu_g / sqrt(s_g) of residuals e (n_sets, n_grid) over the
        whole grid from the filter's start (plain numpy, the reference)."""
        e = np.atleast_2d(np.asarray(e, dtype=float))
        F, H = self.ss.F, self.ss.H
        x = np.zeros((H.size, e.shape[0]))
        out = np.empty(e.shape)
        for g in range(self.n):
            x = F @ x  # the filter's prior at g (x = 0 at the start: F 0 = 0)
            nu = e[:, g] - H @ x
            x = x + np.outer(self.K[g], nu)
            out[:, g] = nu / np.sqrt(self.s[g])
        return out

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
