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
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from numba import njit

from vbi_bayes.errors import ConfigError
from vbi_bayes.noise.kalman import KalmanNoiseModel, NoiseStateSpace, noise_state_space
from vbi_bayes.noise.layout import NoiseLayout

__all__ = [
    "DISCREPANCY_KERNELS",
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
