"""A model discrepancy on the road mismatch: a Matern Gaussian process in position, as states.

What the physics still misses (a tyre damper it does not have, a vehicle off its nominal
values, a gain, ...) leaves a smooth, correlated error in the residual e = R_1 - R_2 that the
sensor-noise model cannot explain; the whitened likelihood then reads it as information about
the bridge. Here the residual is modelled as e_g = (sensor noise)_g + delta(x_g), with delta a
zero-mean Gaussian process in position x, independent of the sensor noise, of Matern
covariance (amplitude s_d in m, length scale l_d in m, r = |x - x'|):

    matern32: s_d^2 (1 + sqrt(3) r / l_d) exp(-sqrt(3) r / l_d)
    matern52: s_d^2 (1 + sqrt(5) r / l_d + 5 r^2 / (3 l_d^2)) exp(-sqrt(5) r / l_d)

Each kernel is exactly the stationary output of a linear SDE of order p (2 or 3): the state
(delta, delta', ...) with d/dx s = Fc s + L w, delta = s_1, sampled on the uniform grid of the
map (step dx) as s_{g+1} = A s_g + q_g, A = expm(Fc dx), q_g ~ N(0, Qd) (Van Loan's formula,
no cancellation when dx << l_d), s_0 ~ N(0, Pinf), Pinf the stationary covariance. These p
states are appended to the residual noise's state space (`noise.kalman.NoiseStateSpace`),
their observation row adds delta to e: the Kalman filter of `noise.kalman` then gives the
exact Gaussian likelihood of e under sensor-noise covariance + Matern covariance, with p more
states (13 -> 15 or 16 on the paper's half car). `matern_covariance` is the dense form the
tests compare against.

`DiscrepancyBandedModel` gives the same likelihood (to about 1e-11 relative in Q) on 2 + p +
k states (6 for matern32 on the paper grid): the sensor noise in the innovations form of its
banded factor (`noise.banded`), whose state is (n_g, n_{g-1}) and the last p innovations, with
the discrepancy's k states appended. Its gains depend on the noise and the hyper-parameters
only, once per node; the residual-dependent part is one linear pass per set, and
`DiscrepancyNodes` runs the nodes of a mixture in one compiled pass (`_whiten_nodes`, on the
explicit vectors of `noise.vector8`). `DiscrepancyKalmanModel` stays the reference.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from numba import njit
from numba.np.numpy_support import carray

from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.identify.kernel_tools import stack_f64 as _stack_f64
from vbi_bayes.noise.banded import BandedNoiseModel
from vbi_bayes.noise.kalman import KalmanNoiseModel, NoiseStateSpace, noise_state_space
from vbi_bayes.noise.layout import NoiseLayout
from vbi_bayes.noise.vector8 import WIDTH, data_pointer, vaxpy, vscale, vsquare_acc, vsub

__all__ = [
    "DISCREPANCY_KERNELS",
    "DiscrepancyBandedModel",
    "DiscrepancyKalmanModel",
    "matern_covariance",
    "matern_state_space",
    "with_discrepancy",
]

#: Kernel name -> order p of its state space (Matern nu = p - 1/2). "none": no discrepancy.
DISCREPANCY_KERNELS = {"matern32": 2, "matern52": 3}


def _kernel_order(kernel: str) -> int:
    if kernel not in DISCREPANCY_KERNELS:
        raise ConfigError(
            f"discrepancy: unknown kernel {kernel!r} "
            f"(valid: none, {', '.join(DISCREPANCY_KERNELS)})"
        )
    return DISCREPANCY_KERNELS[kernel]


def _check_hyper(sd: float, length: float) -> None:
    if not (np.isfinite(sd) and sd > 0.0 and np.isfinite(length) and length > 0.0):
        raise ConfigError(f"discrepancy: sd and length must be > 0, got {sd!r}, {length!r}")


def matern_covariance(x: np.ndarray, kernel: str, sd: float, length: float) -> np.ndarray:
    """The dense Matern covariance of delta at positions x (m): (n, n), in m^2."""
    p = _kernel_order(kernel)
    _check_hyper(sd, length)
    x = np.asarray(x, dtype=float)
    r = np.abs(x[:, None] - x[None, :])
    a = math.sqrt(2 * p - 1) * r / length
    poly = 1.0 + a if p == 2 else 1.0 + a + a * a / 3.0
    return sd * sd * poly * np.exp(-a)


def matern_state_space(
    kernel: str, sd: float, length: float, dx: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, Qd, Pinf, c) of the kernel sampled at step dx: s_{g+1} = A s_g + N(0, Qd), s_0 ~
    N(0, Pinf), delta_g = c . s_g.

    Fc is the companion matrix of (d/dx + lam)^p, lam = sqrt(2 nu) / l_d, driven by white
    noise of spectral density q = 2 s_d^2 sqrt(pi) lam^(2 nu) Gamma(nu + 1/2) / Gamma(nu)
    (which makes Var delta = s_d^2)."""
    p = _kernel_order(kernel)
    _check_hyper(sd, length)
    nu = p - 0.5
    lam = math.sqrt(2.0 * nu) / length
    Fc = np.zeros((p, p))
    Fc[np.arange(p - 1), np.arange(1, p)] = 1.0
    Fc[-1] = -np.array([math.comb(p, k) * lam ** (p - k) for k in range(p)])
    q = 2.0 * sd * sd * math.sqrt(math.pi) * lam ** (2 * nu) * math.gamma(nu + 0.5) / math.gamma(nu)
    W = np.zeros((p, p))
    W[-1, -1] = q
    Pinf = scipy.linalg.solve_continuous_lyapunov(Fc, -W)
    Pinf = 0.5 * (Pinf + Pinf.T)
    # Van Loan: expm([[-Fc, W], [0, Fc^T]] dx) = [[., E12], [0, E22]], A = E22^T, Qd = A E12.
    M = np.zeros((2 * p, 2 * p))
    M[:p, :p], M[:p, p:], M[p:, p:] = -Fc, W, Fc.T
    E = scipy.linalg.expm(M * dx)
    A = E[p:, p:].T
    Qd = A @ E[:p, p:]
    c = np.zeros(p)
    c[0] = 1.0
    return A, 0.5 * (Qd + Qd.T), Pinf, c


def _sqrt_psd(S: np.ndarray) -> np.ndarray:
    """A factor G with G G^T = S (symmetric, positive semi-definite up to round-off)."""
    w, V = np.linalg.eigh(S)
    return V * np.sqrt(np.clip(w, 0.0, None))


def with_discrepancy(
    ss: NoiseStateSpace, kernel: str, sd: float, length: float, dx: float
) -> NoiseStateSpace:
    """The residual's state space `ss` with the discrepancy's p states appended (last), their
    own p noise inputs (last columns of G) and delta added to the observation: e = H X + delta.
    sd in the unit of ss's output (m per unit sensor noise), length and dx in m."""
    A, Qd, Pinf, c = matern_state_space(kernel, sd, length, dx)
    n, m, p = ss.F.shape[0], ss.G.shape[1], A.shape[0]
    F = np.zeros((n + p, n + p))
    F[:n, :n], F[n:, n:] = ss.F, A
    G = np.zeros((n + p, m + p))
    G[:n, :m], G[n:, m:] = ss.G, _sqrt_psd(Qd)
    P0 = np.zeros((n + p, n + p))
    P0[:n, :n], P0[n:, n:] = ss.P0, Pinf
    return NoiseStateSpace(
        F, G, np.r_[ss.H, c], P0, ss.n_front, ss.n_front_inputs, ss.h_front, ss.h_rear
    )


def grid_step(problem) -> float:
    """The spacing of the map's uniform grid (m); ConfigError where it is not uniform."""
    dx = np.diff(np.asarray(problem.x, dtype=float))
    if dx.size == 0 or not np.allclose(dx, dx[0], rtol=1e-9, atol=0.0):
        raise ConfigError("discrepancy: needs the uniform grid of a constant speed")
    return float(dx[0])


@njit(cache=True, nogil=True)
def _filter_lanes(e, f_ptr, f_col, f_val, H, K, s, x_prior, g0, g1):
    """`kalman._filter` with the sets side by side (innermost: vectorised), the same Q and
    posterior state: e (n_grid, n_sets) transposed, x_prior (n, n_sets)."""
    n, n_sets = x_prior.shape
    Q = np.zeros(n_sets)
    x = x_prior.copy()
    xp = np.empty((n, n_sets))
    nu = np.empty(n_sets)
    for g in range(g0, g1):
        if g > 0:
            for i in range(n):
                for b in range(n_sets):
                    xp[i, b] = 0.0
                for p in range(f_ptr[i], f_ptr[i + 1]):
                    c, j = f_val[p], f_col[p]
                    for b in range(n_sets):
                        xp[i, b] += c * x[j, b]
        else:
            xp[:, :] = x
        for b in range(n_sets):
            nu[b] = e[g, b]
        for i in range(n):
            h = H[i]
            if h != 0.0:
                for b in range(n_sets):
                    nu[b] -= h * xp[i, b]
        inv = 1.0 / s[g]
        for b in range(n_sets):
            Q[b] += nu[b] * nu[b] * inv
        for i in range(n):
            k = K[g, i]
            for b in range(n_sets):
                x[i, b] = xp[i, b] + k * nu[b]
    return Q, x


class DiscrepancyKalmanModel(KalmanNoiseModel):
    """`KalmanNoiseModel` of unit white sensor noise plus a Matern discrepancy of sd `sd`
    (m per unit of sensor-noise sd, i.e. s_d / sigma) and length scale `length` (m); its data
    pass runs the sets side by side (`_filter_lanes`, the same numbers)."""

    def __init__(self, problem, vehicle, kernel: str, sd: float, length: float):
        ss = noise_state_space(vehicle, NoiseLayout.from_problem(problem))
        ss = with_discrepancy(ss, kernel, sd, length, grid_step(problem))
        super().__init__(problem, vehicle, state_space=ss)
        self.kernel, self.sd, self.length = kernel, float(sd), float(length)

    def _run(self, e, x_prior, g0, g1):
        eT = np.ascontiguousarray(e[:, :g1].T)
        Q, x = _filter_lanes(eT, *self._csr, self.ss.H, self.K, self.s,
                             np.ascontiguousarray(x_prior.T), g0, g1)  # fmt: skip
        return Q, x.T


@njit(cache=True, nogil=True)
def _innovation_form_gains(Lrow, d, A, Qd, Pinf, c):
    """Gains K (n_grid, m) and innovation variances s (n_grid,) of the filter of
    `DiscrepancyBandedModel` (data-independent), m = 2 + p + k for the noise's banded factor
    (Lrow (n_grid, p), d) and the discrepancy's (A, Qd, Pinf, c) of order k."""
    n, p = Lrow.shape
    k = A.shape[0]
    o = 2 + p  # the discrepancy's first state
    m = o + k
    P = np.zeros((m, m))
    P[o:, o:] = Pinf  # X_{-1}: no noise yet, the discrepancy stationary
    F = np.zeros((m, m))
    F[1, 0] = 1.0
    for j in range(1, p):
        F[2 + j, 1 + j] = 1.0
    F[o:, o:] = A
    W = np.zeros((m, m))
    W[o:, o:] = Qd
    h = np.zeros(m)
    h[0] = 1.0
    h[o:] = c
    K = np.empty((n, m))
    s = np.empty(n)
    for g in range(n):
        if g >= 2:
            F[0, 0], F[0, 1] = 2.0, -1.0
        for j in range(p):
            F[0, 2 + j] = Lrow[g, j]
        W[0, 0] = W[0, 2] = W[2, 0] = W[2, 2] = d[g]
        P = F @ P @ F.T + W
        Ph = P @ h
        sg = h @ Ph
        s[g] = sg
        K[g] = Ph / sg
        P = P - np.outer(K[g], Ph)
        P = 0.5 * (P + P.T)
    return K, s


#: Sets side by side in `_whiten_nodes` (one vector of `noise.vector8`), and the most states
#: its buffers hold.
_LANES = 2 * WIDTH
_MAX_STATES = 24
_STATE_SIZE = _MAX_STATES * _LANES
_DISC_SIZE = 4 * _LANES  # the discrepancy's predicted states (k <= 3)


@njit(cache=True, nogil=True, error_model="numpy")
def _whiten_nodes(e, Lrow, A, c, K, inv_s, g0, state, nu_out):
    """sum nu_g^2 / s_g over grid points g0 .. g0 + m - 1 of `DiscrepancyBandedModel`'s filter,
    for J nodes at once (the residual read once per group of sets): e (n_sets, m); the noise's
    factor Lrow (n_grid, p); per node j the discrepancy's A[j] (k, k) and c[j] (k,), gains
    K[j] (n_grid, 2 + p + k) and 1 / s in inv_s[j]. state (J, n_sets, 2 + p + k): the
    posterior means at g0 - 1 on entry (zeros at g0 = 0), at the end of the range on return
    (linear in (e, state)); nu_out (J, n_sets, m) the innovations, or empty. Returns Q (J,
    n_sets). _LANES sets side by side, each state two vectors of them (`noise.vector8`, on
    stack buffers, two independent chains per step); a last partial group repeats its last
    set.

    Each step writes every state once: the prediction (n_g from the second difference and the
    noise's innovations, the innovations shifted by one, the newest zero, A s) plus K nu."""
    n_sets, m = e.shape
    n_nodes = K.shape[0]
    p = Lrow.shape[1]
    k = A.shape[1]
    o = 2 + p
    L = _LANES
    Q = np.zeros((n_nodes, n_sets))
    keep = nu_out.shape[0] > 0
    X = _stack_f64(_STATE_SIZE)  # state i of lane v at i * L + v
    x = carray(X, (_MAX_STATES, L))
    SD = _stack_f64(_DISC_SIZE)  # the discrepancy's predicted states
    N0 = _stack_f64(_LANES)  # n_g's prediction
    T = _stack_f64(_LANES)
    NU = _stack_f64(_LANES)
    nu = carray(NU, (L,))
    ACC = _stack_f64(_LANES)
    acc = carray(ACC, (L,))
    rows = np.empty(L, dtype=np.int64)
    buf = np.empty((m, L))  # the group's residuals, lanes innermost, read by every node
    B = data_pointer(buf)
    for b0 in range(0, n_sets, L):
        for v in range(L):
            rows[v] = min(b0 + v, n_sets - 1)
        for r in range(m):
            for v in range(L):
                buf[r, v] = e[rows[v], r]
        for jn in range(n_nodes):
            for v in range(L):
                acc[v] = 0.0
                for i in range(o + k):
                    x[i, v] = state[jn, rows[v], i]
            for r in range(m):
                g = g0 + r
                for h in range(0, L, WIDTH):  # the group's vectors, interleaved
                    # n_g's prediction: sum_j L[g, g-1-j] nu_{g-1-j} (+ 2 n_{g-1} - n_{g-2})
                    vscale(N0, h, Lrow[g, 0], X, 2 * L + h)
                    for j in range(1, p):
                        vaxpy(N0, h, Lrow[g, j], X, (2 + j) * L + h, N0, h)
                    if g >= 2:
                        vscale(T, h, 2.0, X, h)
                        vsub(T, h, T, h, X, L + h)
                        vaxpy(N0, h, 1.0, T, h, N0, h)
                    for i in range(k):
                        vscale(SD, i * L + h, A[jn, i, 0], X, o * L + h)
                        for j in range(1, k):
                            vaxpy(SD, i * L + h, A[jn, i, j], X, (o + j) * L + h, SD, i * L + h)
                    # the innovation of e_g = n_g + c . s_g
                    vsub(NU, h, B, r * L + h, N0, h)
                    for i in range(k):
                        vaxpy(NU, h, -c[jn, i], SD, i * L + h, NU, h)
                    vsquare_acc(ACC, h, NU, h, inv_s[jn, g])
                    # the update, each state from its prediction (oldest innovations first)
                    for i in range(k):
                        vaxpy(X, (o + i) * L + h, K[jn, g, o + i], NU, h, SD, i * L + h)
                    for i in range(o - 1, 2, -1):
                        vaxpy(X, i * L + h, K[jn, g, i], NU, h, X, (i - 1) * L + h)
                    vscale(X, 2 * L + h, K[jn, g, 2], NU, h)
                    vaxpy(X, L + h, K[jn, g, 1], NU, h, X, h)
                    vaxpy(X, h, K[jn, g, 0], NU, h, N0, h)
                if keep:
                    for v in range(L):
                        nu_out[jn, rows[v], r] = nu[v]
            for v in range(L):
                b = rows[v]
                Q[jn, b] = acc[v]
                for i in range(o + k):
                    state[jn, b, i] = x[i, v]
    return Q


class DiscrepancyBandedModel(BandedNoiseModel):
    """`DiscrepancyKalmanModel`'s likelihood (the same numbers to round-off) on 2 + p + k
    states instead of n + k (6 instead of 15 on the paper's half car, matern32).

    The sensor noise n enters through its own banded factor (`noise.banded`): its innovations
    form n_g = 2 n_{g-1} - n_{g-2} + sum_j L[g, g-j] nu_{g-j} + nu_g (g >= 2; without the
    second difference before), nu_g ~ N(0, d_g) independent, is the same Gaussian law as the
    integrator states' model, on the state (n_g, n_{g-1}, nu_g, ..., nu_{g-p+1}); the
    discrepancy's k states are appended and e_g = n_g + c . s_g is observed. The filter's
    gains depend on the noise and the hyper-parameters only (`_innovation_form_gains`, once per
    node); per evaluation one linear pass per set (`_whiten_nodes`, several nodes in one pass
    with `DiscrepancyNodes`). The noise's factor is that of the whitened likelihood's model,
    shared by every node. `condition_on`, `stretch_mahalanobis`, `mahalanobis`,
    `innovations`: `BandedNoiseModel`'s (they need only a pass linear in data and state)."""

    def __init__(self, noise: BandedNoiseModel, kernel: str, sd: float, length: float, dx: float):
        """noise: the sensor noise's banded model (its factor Lrow, d); sd in the unit of the
        residual (m per unit sensor noise), length and dx in m. Built from that factor, not
        from a problem: `BandedNoiseModel.__init__` (a Kalman filter per model) is not run."""
        A, Qd, Pinf, c = matern_state_space(kernel, sd, length, dx)
        if noise.Lrow.shape[1] + 2 + A.shape[0] > _MAX_STATES:
            raise DataError(f"discrepancy: at most {_MAX_STATES - 6} rear-axle taps")
        self.kernel, self.sd, self.length = kernel, float(sd), float(length)
        self.layout, self.n = noise.layout, noise.n
        self.Lrow, self.A, self.c = noise.Lrow, np.ascontiguousarray(A), c
        self.K, self.d = _innovation_form_gains(noise.Lrow, noise.d, self.A, Qd, Pinf, c)
        if not np.all(self.d > 0):
            raise DataError("discrepancy: singular residual covariance")
        self.inv_d = 1.0 / self.d
        self.logdet = float(np.sum(np.log(self.d)))
        self._split = None

    @property
    def state_size(self) -> int:
        return self.K.shape[1]

    def _run(self, e, g0, state=None, innovations=False):
        e = np.ascontiguousarray(np.atleast_2d(e), dtype=float)
        if state is None:
            state = np.zeros((e.shape[0], self.state_size))
        nu = np.empty((1, *e.shape) if innovations else (0, 0, 0))
        Q = _whiten_nodes(e, self.Lrow, self.A[None], self.c[None], self.K[None],
                          self.inv_d[None], g0, state[None], nu)  # fmt: skip
        return Q[0], state, nu[0] if innovations else nu


class DiscrepancyNodes:
    """Several conditioned `DiscrepancyBandedModel`s of one kernel and noise (the nodes of
    `likelihood.discrepancy`), evaluated in one pass (`_whiten_nodes`): the residual is read
    once per group of sets for all of them."""

    def __init__(self, models: list[DiscrepancyBandedModel]):
        if any(m._split is None for m in models):
            raise ValueError("DiscrepancyNodes: condition every model first")
        if len({(m.kernel, m.Lrow.ctypes.data, m._split[:2]) for m in models}) > 1:
            raise ValueError("DiscrepancyNodes: one kernel, noise and stretch for every model")
        self.models = list(models)
        self.logdet = np.array([m.logdet for m in models])
        if not models:
            return
        self.Lrow = models[0].Lrow
        self.A = np.stack([m.A for m in models])
        self.c = np.stack([m.c for m in models])
        self.K = np.stack([m.K for m in models])
        self.inv_d = np.stack([m.inv_d for m in models])
        self.g0 = models[0]._split[0]
        self.state = np.stack([m._split[3][0] for m in models])  # (J, n_states)
        # the constant, linear and quadratic terms of the innovations after the stretch
        self._const = np.array([m._split[2] + m._split[4] for m in models])
        self._linear = 2.0 * np.stack([m._split[5] for m in models])
        self._quadratic = np.stack([m._split[6] for m in models])

    def stretch_mahalanobis(self, e_stretch: np.ndarray) -> np.ndarray:
        """Q of each model (n_sets, J) for residuals that differ from the conditioned ones only
        on its stretch (`BandedNoiseModel.stretch_mahalanobis`)."""
        e = np.ascontiguousarray(np.atleast_2d(e_stretch), dtype=float)
        if not self.models:
            return np.empty((e.shape[0], 0))
        state = np.repeat(self.state[:, None, :], e.shape[0], axis=1)
        q = _whiten_nodes(e, self.Lrow, self.A, self.c, self.K, self.inv_d, self.g0, state,
                          np.empty((0, 0, 0)))  # fmt: skip
        out = q.T + self._const + np.einsum("jsi,ji->sj", state, self._linear)
        return out + np.einsum("jsi,jik,jsk->sj", state, self._quadratic, state)
