"""The residual noise's Kalman filter for a batch of noise hyper-parameter sets, in one pass.

`VaryingKalmanNoiseModel` builds one filter (gains for every grid point, then the data pass)
per noise model: about 20-30 ms on the paper grid, too slow when every walker of a sampler
brings new hyper-parameters. Here each set's filter runs fused with its data pass in compiled
code: the covariance recursion P <- F P F^T + W skips F's zeros (each row has at most three
entries: the chains' Newmark steps and the held rear taps), the gain and innovation variance
come from P, and once they change by less than `STEADY_TOLERANCE` (relative, from one grid
point to the next) in the time-invariant part of the grid, they are frozen and only the state
is filtered on. What it costs is the transient of the covariance recursion, not the grid.

The frozen gain is the one tolerance of this path: measured on the paper grid, log L within
1e-5 of the exact filter's (about 1e5; `benchmarks/bench_noise_hyper.py`), and
tests/unit/noise/test_noise_hyper.py checks 1e-9 relative against the dense Gaussian. `FilterBatch`
takes each set's noise as its noise model gives it (one `noise.base.ChannelNoise` per vehicle
channel); the state-space model is `kalman.noise_state_space`, the transitions per number of
rear steps those of `varying` (a varying speed has no steady state before its last change).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit

from vbi_bayes.noise.base import ChannelNoise
from vbi_bayes.noise.kalman import channel_noises, noise_state_space
from vbi_bayes.noise.varying import _transitions, stationary_from, varying_layout

#: Relative change of gain and innovation variance below which the filter is frozen.
STEADY_TOLERANCE = 1e-8


#: Sets filtered side by side (the innermost, vectorised loop of the compiled kernel).
_LANES = 8


@njit(cache=True, nogil=True)
def _filter_sets(e, ptr, col, val, Ws, P0, H, steps, g_stat, tol, Q, logdet):
    """Per set b: Kalman filter of e[b] (n_grid,) under its transitions, noise covariances
    Ws[b] (D + 1, n, n) and start covariance P0[b] (n, n); fills Q and logdet.

    The transitions per number of rear steps d share one sparsity pattern: row i of F(d) is
    val[b, d, p] at columns col[d, p], p in ptr[d, i] .. ptr[d, i + 1]. H (n_grid, n); steps
    (n_grid,). _LANES sets run side by side; a group's gains are frozen once every set's
    changes by less than tol (relative). A set whose innovation variance is not positive
    gets Q = inf."""
    n_sets, n_grid = e.shape
    n = H.shape[1]
    D1, width = val.shape[1], val.shape[2]
    L = _LANES
    A = np.empty((n, n, L))
    P = np.empty((n, n, L))
    Wl = np.empty((D1, n, n, L))
    vl = np.empty((D1, width, L))
    PH = np.empty((n, L))
    K = np.empty((n, L))
    x = np.empty((n, L))
    xp = np.empty((n, L))
    s = np.empty(L)
    s_prev = np.empty(L)
    q = np.empty(L)
    ld = np.empty(L)
    nu = np.empty(L)
    kc = np.empty(L)
    km = np.empty(L)
    rows = np.empty(L, dtype=np.int64)
    bad = np.zeros(L, dtype=np.bool_)
    for b0 in range(0, n_sets, L):
        for v in range(L):
            rows[v] = min(b0 + v, n_sets - 1)
        for v in range(L):
            r = rows[v]
            for i in range(n):
                for k in range(n):
                    P[i, k, v] = P0[r, i, k]
                    for d in range(D1):
                        Wl[d, i, k, v] = Ws[r, d, i, k]
            for d in range(D1):
                for p in range(width):
                    vl[d, p, v] = val[r, d, p]
        x[:, :] = 0.0
        K[:, :] = 0.0
        s[:] = 1.0
        s_prev[:] = 0.0
        q[:] = 0.0
        ld[:] = 0.0
        frozen = False
        bad[:] = False
        for g in range(n_grid):
            d = steps[g]
            if not frozen:
                if g > 0:
                    # A = F P, then P = A F^T + W, each over F's non-zeros.
                    for i in range(n):
                        for k in range(n):
                            for v in range(L):
                                A[i, k, v] = 0.0
                        for p in range(ptr[d, i], ptr[d, i + 1]):
                            j = col[d, p]
                            for k in range(n):
                                for v in range(L):
                                    A[i, k, v] += vl[d, p, v] * P[j, k, v]
                    for k in range(n):
                        for i in range(k + 1):
                            for v in range(L):
                                nu[v] = Wl[d, i, k, v]
                            for p in range(ptr[d, k], ptr[d, k + 1]):
                                j = col[d, p]
                                for v in range(L):
                                    nu[v] += A[i, j, v] * vl[d, p, v]
                            for v in range(L):
                                P[i, k, v] = nu[v]
                                P[k, i, v] = nu[v]
                for v in range(L):
                    s[v] = 0.0
                for i in range(n):
                    for v in range(L):
                        PH[i, v] = 0.0
                    for j in range(n):
                        h = H[g, j]
                        for v in range(L):
                            PH[i, v] += P[i, j, v] * h
                    h = H[g, i]
                    for v in range(L):
                        s[v] += h * PH[i, v]
                for v in range(L):
                    if not s[v] > 0.0:  # this set is outside: its Q is inf, go on with s = 1
                        bad[v] = True
                        s[v] = 1.0
                for v in range(L):
                    kc[v] = 0.0
                    km[v] = 0.0
                for i in range(n):
                    for v in range(L):
                        kn = PH[i, v] / s[v]
                        kc[v] = max(kc[v], abs(kn - K[i, v]))
                        km[v] = max(km[v], abs(kn))
                        K[i, v] = kn
                for i in range(n):
                    for j in range(n):
                        for v in range(L):
                            P[i, j, v] -= K[i, v] * PH[j, v]
                if g > g_stat + 1:
                    steady = True
                    for v in range(L):
                        if kc[v] > tol * km[v] or abs(s[v] - s_prev[v]) > tol * s[v]:
                            steady = False
                    frozen = steady
                for v in range(L):
                    s_prev[v] = s[v]
            # The data: predict, innovate, update.
            if g > 0:
                for i in range(n):
                    for v in range(L):
                        xp[i, v] = 0.0
                    for p in range(ptr[d, i], ptr[d, i + 1]):
                        j = col[d, p]
                        for v in range(L):
                            xp[i, v] += vl[d, p, v] * x[j, v]
            else:
                xp[:, :] = x
            for v in range(L):
                nu[v] = e[rows[v], g]
            for i in range(n):
                h = H[g, i]
                for v in range(L):
                    nu[v] -= h * xp[i, v]
            for v in range(L):
                q[v] += nu[v] * nu[v] / s[v]
                ld[v] += np.log(s[v])
            for i in range(n):
                for v in range(L):
                    x[i, v] = xp[i, v] + K[i, v] * nu[v]
        for v in range(L):
            Q[rows[v]] = np.inf if bad[v] else q[v]
            logdet[rows[v]] = 0.0 if bad[v] else ld[v]


class FilterBatch:
    """What every set of a problem shares (layout, observations, steps); `loglik` per set.

    pattern: one `ChannelNoise` per vehicle channel of a typical set of the noise model (the
    sets share its state sizes, `NoiseModel.channel_noise`); default white unit noise. F's
    sparsity pattern is that of the sets seen so far, grown when a set brings a new entry."""

    def __init__(self, problem, vehicle, pattern: Sequence[ChannelNoise] | None = None):
        layout, self.steps, weights = varying_layout(problem)
        self.layout, self.vehicle = layout, vehicle
        ss = noise_state_space(vehicle, layout, noise=pattern)
        self._sizes = [c.order for c in channel_noises(pattern, vehicle.n_dof)]
        self._front = (ss.n_front, ss.n_front_inputs)
        n_front, n_rear = ss.n_front, ss.h_rear.size
        n = ss.H.size
        self.H = np.zeros((layout.n_grid, n))
        self.H[:, :n_front] = ss.h_front
        self.H[:, n_front : n_front + n_rear] = -weights[:, -1:] * ss.h_rear
        self.H[:, n_front + n_rear :] = -weights[:, :-1]
        self.g_stat = stationary_from(self.H, self.steps)
        self.n = layout.n_grid
        self._set_pattern(self._transitions(channel_noises(pattern, vehicle.n_dof))[0] != 0.0)

    def _set_pattern(self, mask: np.ndarray) -> None:
        """F(d)'s sparsity pattern (D, n, n) in padded CSR form (ptr, col) for every set."""
        self._mask = mask
        nz = mask.sum(axis=2)
        self._ptr = np.zeros((nz.shape[0], mask.shape[1] + 1), dtype=np.int64)
        self._ptr[:, 1:] = np.cumsum(nz, axis=1)
        self._col = np.zeros((nz.shape[0], max(1, int(self._ptr[:, -1].max()))), dtype=np.int64)
        for d in range(nz.shape[0]):
            c = np.nonzero(mask[d])[1]
            self._col[d, : c.size] = c

    def _transitions(self, noise: Sequence[ChannelNoise]):
        """One set's (Fs, Ws, P0): per number of rear steps, the transition and its noise."""
        if [c.order for c in noise] != self._sizes:
            raise ValueError("FilterBatch: a set's noise has other state sizes than the pattern")
        ss = noise_state_space(self.vehicle, self.layout, noise=noise)
        return (*_transitions(ss.F, ss.G, *self._front, int(self.steps.max())), ss.P0)

    def models(self, noises: Sequence[Sequence[ChannelNoise]]):
        """(values of F(d) on the pattern, Ws, P0) of each set: noises, per set one
        `ChannelNoise` per vehicle channel."""
        built = [self._transitions(channel_noises(noise, self.vehicle.n_dof)) for noise in noises]
        mask = self._mask
        for Fs, _, _ in built:
            mask = mask | (Fs != 0.0)
        if np.any(mask != self._mask):
            self._set_pattern(mask)
        vals = []
        width = self._col.shape[1]
        for Fs, _, _ in built:
            v = np.zeros((Fs.shape[0], width))
            for d in range(Fs.shape[0]):
                f = Fs[d][self._mask[d]]
                v[d, : f.size] = f
            vals.append(v)
        return np.stack(vals), np.stack([b[1] for b in built]), np.stack([b[2] for b in built])

    def loglik(self, e: np.ndarray, noises: Sequence[Sequence[ChannelNoise]],
               tol: float = STEADY_TOLERANCE) -> np.ndarray:  # fmt: skip
        """Gaussian log-density of each residual e[b] (n_sets, n_grid) under its noise
        noises[b] (one `ChannelNoise` per vehicle channel)."""
        val, Ws, P0 = self.models(noises)
        e = np.ascontiguousarray(np.atleast_2d(e), dtype=float)
        Q, logdet = np.empty(e.shape[0]), np.empty(e.shape[0])
        _filter_sets(e, self._ptr, self._col, val, Ws, P0, self.H, self.steps, self.g_stat,
                     tol, Q, logdet)  # fmt: skip
        return -0.5 * (Q + logdet + self.n * np.log(2 * np.pi))
