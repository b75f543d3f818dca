"""The whitened likelihood's noise model at a varying speed: a time-varying Kalman filter.

At a constant speed both axles advance one sample per grid point and the rear axle's
interpolation weights are the same everywhere, which makes the residual noise a stationary
recursion (`noise_model`, `kalman_reference`). At a varying speed the grid is still the front
axle's samples, but the rear axle reaches grid point g at a fractional sample of its own: its
first tap r_g advances by 0, 1, 2, ... samples from one grid point to the next, and its weights
c_g change. The residual noise is still the output of a linear state-space model driven by the
white sensor noise, now with a transition and an observation per grid point:

    state X_g = [front channels' (a, v, z) at sample k_f + g]
              + [rear channels' (a, v, z) at sample r_g + T - 1 (the newest tap)]
              + [rear input profile u_2 at samples r_g .. r_g + T - 2 (the older taps)],
    e_g = h_f . front - c_g[T-1] h_r . rear - sum_t c_g[t] u_2[r_g + t],

X_g = F(D_g) X_{g-1} + noise, where D_g = r_g - r_{g-1} rear steps are taken (each one moves
the chains on by a Newmark step and shifts the held taps), and the front chains one step.
The Kalman filter gives the exact prediction-error decomposition (Q = sum nu^2 / s,
logdet = sum log s), as `KalmanNoiseModel` does at a constant speed; the gains are data-
independent, computed once per vehicle and noise model. The noise model: white with unit
variance per sample and channel, or per channel the state-space form its noise model gives
(`noise.base.ChannelNoise`: the chain's noise states then carry its memory,
`kalman._channel_transition`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from vbi_bayes.errors import DataError
from vbi_bayes.noise.kalman import noise_state_space, update_lanes
from vbi_bayes.noise.layout import NoiseLayout

#: Relative change of the gain below which a time-invariant stretch is in its steady state.
STEADY_TOLERANCE = 1e-14


def varying_layout(problem) -> tuple[NoiseLayout, np.ndarray, np.ndarray]:
    """The first grid point's layout, the rear steps D_g (n_grid,) and weights (n_grid, T)."""
    idx, w = problem.sample_index, problem.sample_weight
    if idx.shape[0] != 2 or not np.all(np.diff(idx[0]) == 1):
        raise DataError("whitened likelihood needs the front axle on consecutive grid samples")
    if not (np.all(w[0, :, 0] == 1.0) and np.all(w[0, :, 1:] == 0.0)):
        raise DataError("whitened likelihood needs the front axle on the grid samples")
    steps = np.r_[0, np.diff(idx[1])]
    if np.any(steps < 0):
        raise DataError("whitened likelihood: the rear axle's samples run backwards")
    layout = NoiseLayout(
        float(problem.measurement.dt), int(idx[0, 0]), int(idx[1, 0]),
        np.array(w[1, 0], dtype=float), int(idx.shape[1]),
    )  # fmt: skip
    return layout, steps.astype(np.int64), np.ascontiguousarray(w[1])


def _transitions(F: np.ndarray, G: np.ndarray, n_front: int, n_front_ch: int, max_step: int):
    """Per number of rear steps D = 0..max_step: F(D) and the noise covariance G G^T (D)."""
    n = F.shape[0]
    Ff, Gf = F[:n_front, :n_front], G[:n_front, :n_front_ch]
    Fr, Gr = F[n_front:, n_front:], G[n_front:, n_front_ch:]
    Fs = np.zeros((max_step + 1, n, n))
    Ws = np.zeros((max_step + 1, n, n))
    Fd, Wd = np.eye(n - n_front), np.zeros((n - n_front,) * 2)
    for d in range(max_step + 1):
        Fs[d, :n_front, :n_front] = Ff
        Ws[d, :n_front, :n_front] = Gf @ Gf.T
        Fs[d, n_front:, n_front:] = Fd
        Ws[d, n_front:, n_front:] = Wd
        Fd, Wd = Fr @ Fd, Fr @ Wd @ Fr.T + Gr @ Gr.T
    return Fs, Ws


def stationary_from(H: np.ndarray, steps: np.ndarray) -> int:
    """First grid point from which the transition and the observation no longer change."""
    same = np.r_[False, np.all(H[1:] == H[:-1], axis=1) & (steps[1:] == steps[:-1])]
    changes = np.flatnonzero(~same)
    return int(changes[-1]) if changes.size else 0


@njit(cache=True, nogil=True)
def _gains(f_ptr, f_col, f_val, Ws, H, steps, P0, g_stat, tol):
    """Gains K (n_grid, n) and innovation variances s (n_grid,) of the time-varying filter.

    From g_stat on the model is time-invariant: once the gain and variance change by less
    than tol (relative) from one point to the next, the rest are copies (the steady state).
    F(D) in CSR form (`stacked_sparse_rows`: 16-20 of 144 entries on the paper's vehicle), in
    preallocated buffers: the covariance's time update costs 2 nnz n multiply-adds instead of
    two dense products and their temporaries (12x faster with a damped tyre, where the
    filter runs most of the grid before it settles)."""
    n_grid, n = H.shape
    K = np.empty((n_grid, n))
    s = np.empty(n_grid)
    P = P0.copy()
    A = np.empty((n, n))
    PH = np.empty(n)
    for g in range(n_grid):
        if g > g_stat + 1:
            dk = np.max(np.abs(K[g - 1] - K[g - 2])) <= tol * np.max(np.abs(K[g - 1]))
            if dk and abs(s[g - 1] - s[g - 2]) <= tol * s[g - 1]:
                for r in range(g, n_grid):
                    K[r] = K[g - 1]
                    s[r] = s[g - 1]
                break
        if g > 0:
            d = steps[g]
            W = Ws[d]
            for i in range(n):  # A = F P
                for j in range(n):
                    A[i, j] = 0.0
                for q in range(f_ptr[d, i], f_ptr[d, i + 1]):
                    c, v = f_col[d, q], f_val[d, q]
                    for j in range(n):
                        A[i, j] += v * P[c, j]
            for i in range(n):  # P = A F^T + W, symmetric: the upper triangle, mirrored
                for j in range(i, n):
                    acc = W[i, j]
                    for q in range(f_ptr[d, j], f_ptr[d, j + 1]):
                        acc += A[i, f_col[d, q]] * f_val[d, q]
                    P[i, j] = acc
                    P[j, i] = acc
        h = H[g]
        sg = 0.0
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += P[i, j] * h[j]
            PH[i] = acc
            sg += h[i] * acc
        s[g] = sg
        for i in range(n):
            K[g, i] = PH[i] / sg
        for i in range(n):  # P -= K PH^T, symmetric
            for j in range(i, n):
                v = 0.5 * (P[i, j] + P[j, i]) - 0.5 * (K[g, i] * PH[j] + K[g, j] * PH[i])
                P[i, j] = v
                P[j, i] = v
    return K, s


def stacked_sparse_rows(Fs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each F(D) of a stack (D, n, n) in CSR form, padded to one shape: ptr (D, n + 1), col
    and val (D, nnz)."""
    nz = Fs != 0.0
    counts = nz.sum(axis=2)
    ptr = np.zeros((Fs.shape[0], Fs.shape[1] + 1), dtype=np.int64)
    ptr[:, 1:] = np.cumsum(counts, axis=1)
    width = int(ptr[:, -1].max())
    col = np.zeros((Fs.shape[0], width), dtype=np.int64)
    val = np.zeros((Fs.shape[0], width))
    for d in range(Fs.shape[0]):
        r, c = np.nonzero(nz[d])
        col[d, : r.size], val[d, : r.size] = c, Fs[d][r, c]
    return ptr, col, val


@njit(cache=True, nogil=True)
def _mahalanobis(e, f_ptr, f_col, f_val, H, steps, K, s):
    """sum_g nu_g^2 / s_g for residuals e (n_grid, n_sets): the sets side by side, innermost
    (the loops over them vectorise); F(D) in CSR form (mostly zeros)."""
    n_grid, n_sets = e.shape
    n = H.shape[1]
    Q = np.zeros(n_sets)
    x = np.zeros((n, n_sets))
    xp = np.empty((n, n_sets))
    nu = np.empty(n_sets)
    for g in range(n_grid):
        if g > 0:
            d = steps[g]
            for i in range(n):
                xp[i, :] = 0.0
                for p in range(f_ptr[d, i], f_ptr[d, i + 1]):
                    c, col = f_val[d, p], f_col[d, p]
                    for b in range(n_sets):
                        xp[i, b] += c * x[col, b]
            x, xp = xp, x
        nu[:] = e[g]
        for i in range(n):
            h = H[g, i]
            if h != 0.0:
                for b in range(n_sets):
                    nu[b] -= h * x[i, b]
        update_lanes(x, K[g], nu, 1.0 / s[g], Q)
    return Q


@dataclass(frozen=True)
class GridStateSpace:
    """The residual's noise on the grid of any `InverseProblem` as a time-varying model:
    X_g = Fs[steps[g]] X_{g-1} + w, Cov(w) = Ws[steps[g]], e_g = H[g] . X_g, X_0 ~ N(0, P0);
    the first n_front states are the front axle's chains (the rest the rear axle's)."""

    layout: NoiseLayout
    steps: np.ndarray
    Fs: np.ndarray
    Ws: np.ndarray
    H: np.ndarray
    P0: np.ndarray
    n_front: int


def grid_state_space(problem, vehicle, scales=None, phi=None, noise=None) -> GridStateSpace:
    """The `GridStateSpace` of a problem's grid (constant or varying speed) under a vehicle;
    noise (one `ChannelNoise` per vehicle channel) or scales, phi as in `noise_state_space`
    (default: white unit noise on every channel)."""
    layout, steps, weights = varying_layout(problem)
    if scales is None and noise is None:  # the map's own channel scales (sensor gains, ...)
        scales = getattr(problem, "channel_noise_scale", None)
    ss = noise_state_space(vehicle, layout, scales, phi, noise)
    n_front, n_rear = ss.n_front, ss.h_rear.size
    Fs, Ws = _transitions(ss.F, ss.G, n_front, ss.n_front_inputs, int(steps.max()))
    # The observation of grid point g: the fixed front part, the rear part with its weights.
    H = np.zeros((layout.n_grid, ss.H.size))
    H[:, :n_front] = ss.h_front
    H[:, n_front : n_front + n_rear] = -weights[:, -1:] * ss.h_rear
    H[:, n_front + n_rear :] = -weights[:, :-1]
    return GridStateSpace(layout, steps, Fs, Ws, H, ss.P0, n_front)


class VaryingKalmanNoiseModel:
    """Q and logdet of the residual's sensor noise on any grid of the map (exact, per vehicle).

    noise: one `ChannelNoise` per vehicle channel, what a noise model gives
    (`NoiseModel.channel_noise`); or scales, phi: per vehicle channel (n_dof,), the sensor
    noise's sd and AR(1) coefficient. Default: white unit noise on every channel, the
    whitened likelihood's model. Made for a varying speed; at a constant speed it is
    `KalmanNoiseModel` with these noise options.
    """

    def __init__(self, problem, vehicle, scales=None, phi=None, noise=None):
        ss = grid_state_space(problem, vehicle, scales, phi, noise)
        self.layout, self.steps, self.Fs, self.H = ss.layout, ss.steps, ss.Fs, ss.H
        g_stat = stationary_from(self.H, self.steps)
        self._csr = stacked_sparse_rows(self.Fs)
        self.K, self.s = _gains(*self._csr, ss.Ws, self.H, self.steps, ss.P0, g_stat,
                                STEADY_TOLERANCE)  # fmt: skip
        if not np.all(self.s > 0):
            raise DataError("whitened likelihood: singular residual noise covariance")
        self.n = ss.layout.n_grid
        self.logdet = float(np.sum(np.log(self.s)))

    def mahalanobis(self, e: np.ndarray) -> np.ndarray:
        """sum_g nu_g^2 / s_g for residuals e (n_sets, n_grid)."""
        lanes = np.ascontiguousarray(np.atleast_2d(e).T, dtype=float)
        return _mahalanobis(lanes, *self._csr, self.H, self.steps, self.K, self.s)

    def innovations(self, e: np.ndarray) -> np.ndarray:
        """The whitened innovations nu_g / sqrt(s_g) of residuals e (n_sets, n_grid): white,
        unit variance under the model (the model checks of `posterior.adequacy` read them).
        Plain numpy, for a handful of sets."""
        e = np.atleast_2d(np.asarray(e, dtype=float))
        x = np.zeros((self.H.shape[1], e.shape[0]))
        out = np.empty(e.shape)
        for g in range(self.n):
            if g > 0:
                x = self.Fs[self.steps[g]] @ x
            nu = e[:, g] - self.H[g] @ x
            x = x + np.outer(self.K[g], nu)
            out[:, g] = nu / np.sqrt(self.s[g])
        return out
