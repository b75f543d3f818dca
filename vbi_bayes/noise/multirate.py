"""A Kalman filter over several noise chains that advance at their own rates (multi-rate).

Each chain k is a `GridStateSpace` on its own grid: X_g = Fs[steps[g]] X_{g-1} + w. The joint
state is the chains side by side, each followed by `memory` held values of its mean-road row
(m_k: the newest is Hbar[g-1] . X_{g-1}, the one before it, ...), so that an observation can
use a chain's past grid points. The filter runs a schedule of events; each event optionally
advances one chain by one of its grid points (and shifts its held values), then observes one
linear row of the joint state (in CSR form, without measurement noise: each innovation is
conditioned on everything observed before it). The gains are data-independent: computed once,
then the data pass runs the sets side by side (innermost), as `cross_pass` needs for a batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from vbi_bayes.errors import DataError
from vbi_bayes.noise.kalman import update_lanes
from vbi_bayes.noise.varying import stacked_sparse_rows


@njit(cache=True, nogil=True)
def _advance_matrix(Fs, Hbar, steps, k, g, a, m):
    """The block transition of chain k from grid point g - 1 to g: its states, then its held
    values (shifted by one, the newest being its mean road at g - 1)."""
    A = np.zeros((a + m, a + m))
    A[:a, :a] = Fs[k, steps[k, g], :a, :a]
    for t in range(m - 1):
        A[a + t, a + t + 1] = 1.0
    if m > 0:
        A[a + m - 1, :a] = Hbar[k, g - 1, :a]
    return A


@njit(cache=True, nogil=True)
def _event_gains(S0, off, nx, nm, Fs, W_root, steps, Hbar, ev_chain, ev_g, r_ptr, r_col, r_val):
    """Gains K (n_events, n) and innovation variances s (n_events,) of the schedule.

    The covariance is carried as a factor, P = S S^T (S0: of the prior), and each
    observation (without measurement noise) projects it: S <- S (I - f f^T / s) with
    f = S^T h, s = f . f (Potter's square-root update). Every observation leaves P singular
    along what it saw; the plain update P - K h^T P then drifts to slightly negative
    variances there, which a later, nearly aligned observation turns into s < 0 (seen with
    six passes and nearly redundant rows). The factor keeps P positive semi-definite and s
    a sum of squares. The transition's noise enters as columns W_root (W = W_root W_root^T)
    appended to S, which is re-triangularised (QR) when it gets wide."""
    n = S0.shape[0]
    n_ev = ev_chain.size
    r_max = W_root.shape[3]
    cap = 2 * n + r_max
    S = np.zeros((n, cap))
    S[:, :n] = S0
    w = n
    K = np.empty((n_ev, n))
    s = np.empty(n_ev)
    for i in range(n_ev):
        k, g = ev_chain[i], ev_g[i]
        if k >= 0 and g > 0:
            o, a, m = off[k], nx[k], nm[k]
            b = a + m
            if w + r_max > cap:
                R = np.linalg.qr(np.ascontiguousarray(S[:, :w].T))[1]  # S S^T = R^T R
                S[:, :] = 0.0
                S[:, : R.shape[0]] = R.T
                w = R.shape[0]
            A = _advance_matrix(Fs, Hbar, steps, k, g, a, m)
            S[o : o + b, :w] = A @ np.ascontiguousarray(S[o : o + b, :w])
            S[:, w : w + r_max] = 0.0
            S[o : o + a, w : w + r_max] = W_root[k, steps[k, g], :a]
            w += r_max
        f = np.zeros(w)
        for p in range(r_ptr[i], r_ptr[i + 1]):
            f += r_val[p] * S[r_col[p], :w]
        si = f @ f
        PH = np.ascontiguousarray(S[:, :w]) @ f
        s[i] = si
        K[i] = PH / si
        S[:, :w] -= np.outer(K[i], f)
    return K, s


def _root(P: np.ndarray) -> np.ndarray:
    """A factor L (n, rank) with L L^T = P of a positive semi-definite P (its eigenvectors
    scaled; the rank counts eigenvalues above round-off)."""
    vals, vecs = np.linalg.eigh(0.5 * (P + P.T))
    keep = vals > 1e-15 * max(vals.max(), 0.0)
    return vecs[:, keep] * np.sqrt(vals[keep])


@njit(cache=True, nogil=True)
def _event_mahalanobis(obs, obs_index, ev_chain, ev_g, off, nx, nm, steps, f_ptr, f_col, f_val,
                       Hbar, r_ptr, r_col, r_val, K, s):  # fmt: skip
    """sum over the events of nu^2 / s for the observations obs (n_obs, n_sets), sets
    innermost; each chain's transitions F(D) in padded CSR form (f_ptr (chains, D, n + 1))."""
    n_sets = obs.shape[1]
    n = K.shape[1]
    Q = np.zeros(n_sets)
    x = np.zeros((n, n_sets))
    tmp = np.empty((np.max(nx), n_sets))
    newest = np.empty(n_sets)
    nu = np.empty(n_sets)
    for i in range(ev_chain.size):
        k, g = ev_chain[i], ev_g[i]
        if k >= 0 and g > 0:
            o, a, m = off[k], nx[k], nm[k]
            if m > 0:
                newest[:] = 0.0
                for j in range(a):
                    c = Hbar[k, g - 1, j]
                    if c != 0.0:
                        for b in range(n_sets):
                            newest[b] += c * x[o + j, b]
                for t in range(m - 1):
                    x[o + a + t, :] = x[o + a + t + 1, :]
                x[o + a + m - 1, :] = newest
            d = steps[k, g]
            for r in range(a):
                tmp[r, :] = 0.0
                for p in range(f_ptr[k, d, r], f_ptr[k, d, r + 1]):
                    c, col = f_val[k, d, p], o + f_col[k, d, p]
                    for b in range(n_sets):
                        tmp[r, b] += c * x[col, b]
            x[o : o + a, :] = tmp[:a, :]
        nu[:] = obs[obs_index[i]]
        for p in range(r_ptr[i], r_ptr[i + 1]):
            c, col = r_val[p], r_col[p]
            for b in range(n_sets):
                nu[b] -= c * x[col, b]
        update_lanes(x, K[i], nu, 1.0 / s[i], Q)
    return Q


@dataclass
class Chain:
    """One chain of the joint filter: a `GridStateSpace`'s arrays with its mean-road rows
    Hbar (n_grid, n) and `memory` held values of them."""

    Fs: np.ndarray
    Ws: np.ndarray
    steps: np.ndarray
    P0: np.ndarray
    Hbar: np.ndarray
    memory: int


class Schedule:
    """The events of a multi-rate filter, appended in order (see the module docstring).

    Each chain starts before its grid point 0; `advance(k, row)` moves chain k to its next
    grid point and observes `row` there, `observe(row)` observes without moving. A row is a
    pair of arrays (columns of the joint state, values), built by the caller from `current`
    (each chain's grid point), `state_columns` and `held_column` (where a past grid point's
    mean road is held); `obs` is the observation's index in the data pass's array."""

    def __init__(self, chains: list[Chain]) -> None:
        self.chains = chains
        sizes = [c.P0.shape[0] + c.memory for c in chains]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.current = [-1] * len(chains)
        self._chain: list[int] = []
        self._g: list[int] = []
        self._cols: list[np.ndarray] = []
        self._vals: list[np.ndarray] = []
        self._obs: list[int] = []

    def state_columns(self, k: int) -> np.ndarray:
        """The joint state's columns of chain k's states."""
        return self.offsets[k] + np.arange(self.chains[k].P0.shape[0])

    def held_column(self, k: int, g: int) -> int:
        """The joint state's column that holds chain k's mean road at its grid point g."""
        chain, back = self.chains[k], self.current[k] - g
        if not 1 <= back <= chain.memory:
            raise ValueError(f"chain {k} at grid point {self.current[k]} does not hold {g}")
        return int(self.offsets[k]) + chain.P0.shape[0] + chain.memory - back

    def advance(self, k: int, cols: np.ndarray, vals: np.ndarray, obs: int) -> None:
        """Move chain k to its next grid point, then observe the row (cols, vals) there."""
        self.current[k] += 1
        self._append(k, self.current[k], cols, vals, obs)

    def observe(self, cols: np.ndarray, vals: np.ndarray, obs: int) -> None:
        """Observe the row (cols, vals) with every chain where it is."""
        self._append(-1, 0, cols, vals, obs)

    def _append(self, k, g, cols, vals, obs) -> None:
        keep = vals != 0.0
        self._chain.append(k)
        self._g.append(g)
        self._cols.append(np.asarray(cols, dtype=np.int64)[keep])
        self._vals.append(np.asarray(vals, dtype=float)[keep])
        self._obs.append(obs)

    def filter(self) -> MultirateFilter:
        """The filter of these events (its gains computed now)."""
        return MultirateFilter(self)


def _padded(arrays: list[np.ndarray], shape: tuple[int, ...], dtype=float) -> np.ndarray:
    out = np.zeros((len(arrays), *shape), dtype=dtype)
    for i, a in enumerate(arrays):
        out[(i, *(slice(0, d) for d in a.shape))] = a
    return out


class MultirateFilter:
    """The gains of a `Schedule` and its data pass: log N(obs; 0, Cov) per set."""

    def __init__(self, schedule: Schedule) -> None:
        chains = schedule.chains
        nx = np.array([c.P0.shape[0] for c in chains], dtype=np.int64)
        nm = np.array([c.memory for c in chains], dtype=np.int64)
        off = schedule.offsets
        a_max, d_max = int(nx.max()), max(c.Fs.shape[0] for c in chains)
        g_max = max(c.steps.size for c in chains)
        Fs = _padded([c.Fs for c in chains], (d_max, a_max, a_max))
        Ws = _padded([c.Ws for c in chains], (d_max, a_max, a_max))
        steps = _padded([c.steps for c in chains], (g_max,), np.int64)
        Hbar = _padded([c.Hbar for c in chains], (g_max, a_max))
        S0 = np.zeros((off[-1], off[-1]))
        for k, c in enumerate(chains):
            root = _root(c.P0)
            S0[off[k] : off[k] + nx[k], off[k] : off[k] + root.shape[1]] = root
        roots = [[_root(Ws[k, d]) for d in range(d_max)] for k in range(Ws.shape[0])]
        W_root = np.zeros((*Ws.shape[:3], max(1, max(r.shape[1] for rs in roots for r in rs))))
        for k, rs in enumerate(roots):
            for d, r in enumerate(rs):
                W_root[k, d, :, : r.shape[1]] = r
        ev_chain = np.array(schedule._chain, dtype=np.int64)
        ev_g = np.array(schedule._g, dtype=np.int64)
        r_ptr = np.concatenate([[0], np.cumsum([c.size for c in schedule._cols])]).astype(np.int64)
        r_col = np.concatenate(schedule._cols).astype(np.int64)
        r_val = np.concatenate(schedule._vals)
        K, s = _event_gains(S0, off, nx, nm, Fs, W_root, steps, Hbar, ev_chain, ev_g, r_ptr,
                            r_col, r_val)  # fmt: skip
        if not np.all(s > 0):
            raise DataError("cross-pass term: singular noise covariance of the road contrasts")
        # Each chain's transitions in CSR form, padded to one shape (columns within the block).
        ptr, col, val = stacked_sparse_rows(Fs.reshape(-1, a_max, a_max))
        f_ptr = ptr.reshape(len(chains), d_max, a_max + 1)
        f_col = col.reshape(len(chains), d_max, -1)
        f_val = val.reshape(len(chains), d_max, -1)
        self.obs_index = np.array(schedule._obs, dtype=np.int64)
        self._args = (ev_chain, ev_g, off, nx, nm, steps, f_ptr, f_col, f_val, Hbar, r_ptr,
                      r_col, r_val, np.ascontiguousarray(K), s)  # fmt: skip
        self.n_events = s.size
        self.logdet = float(np.sum(np.log(s)))

    def log_density(self, obs: np.ndarray) -> np.ndarray:
        """log N(obs; 0, Cov) per set for observations obs (n_sets, n_obs)."""
        lanes = np.ascontiguousarray(np.atleast_2d(obs).T)
        q = _event_mahalanobis(lanes, self.obs_index, *self._args)
        return -0.5 * (q + self.logdet + self.n_events * np.log(2.0 * np.pi))
