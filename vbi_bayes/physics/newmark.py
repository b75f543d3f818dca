"""Newmark-beta time integration, average acceleration (gamma = 1/2, beta = 1/4).

docs/model.md section 6: A s''_k = Q_k - C (s'_{k-1} + dt/2 s''_{k-1}) - K (s_{k-1} + dt s'_{k-1} +
dt^2/4 s''_{k-1}), A = M + dt/2 C + dt^2/4 K, then the velocity and displacement updates. The
same update integrates measured accelerations in the inverse map (`integrate_acceleration`).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import scipy.linalg
import scipy.signal

GAMMA = 0.5
BETA = 0.25


def integrate_acceleration(
    acc: np.ndarray, dt: float, axis: int = -1
) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and displacement from accelerations by the Newmark update, from rest.

    s'_k = s'_{k-1} + dt/2 (a_{k-1} + a_k) and s_k = s_{k-1} + dt s'_{k-1} + dt^2/4 (a_{k-1} + a_k)
    = s_{k-1} + dt/2 (s'_{k-1} + s'_k): two cumulative trapezoid sums along `axis`.
    """
    a = np.moveaxis(np.asarray(acc, dtype=float), axis, -1)

    def trapezoid(f: np.ndarray) -> np.ndarray:
        out = np.zeros_like(f)
        np.cumsum(0.5 * dt * (f[..., 1:] + f[..., :-1]), axis=-1, out=out[..., 1:])
        return out

    vel = trapezoid(a)
    disp = trapezoid(vel)
    return np.moveaxis(vel, -1, axis), np.moveaxis(disp, -1, axis)


#: Adams-Moulton weights of f_k, f_{k-1}, ... in u_k - u_{k-1} = dt sum_j w_j f_{k-j}, by the
#: number of steps: 1 is the trapezoidal rule (the Newmark integrals' own), 3 the fourth-order
#: rule that the tyre filter uses (`TYRE_FILTER_STEPS`, docs/model.md section 9).
ADAMS_MOULTON = {
    1: np.array([1.0, 1.0]) / 2.0,
    2: np.array([5.0, 8.0, -1.0]) / 12.0,
    3: np.array([9.0, 19.0, -5.0, 1.0]) / 24.0,
    4: np.array([251.0, 646.0, -264.0, 106.0, -19.0]) / 720.0,
}
#: Samples before the newest one that the tyre filter's interpolant of x takes (its order in dt
#: is one more). The trapezoidal rule (the Newmark integrals' own, `adams_moulton_coefficients`
#: with 1 step) leaves a model error that the whitened likelihood weighs like twice the 0.01 %
#: noise (EI and rhoA 6.5 % high along their ridge on clean records with c_u = 1000 N s/m); a
#: fourth-order rule (3) cuts the input profile's error 70-fold.
TYRE_FILTER_STEPS = 3


def adams_moulton_coefficients(tau: float, dt: float, steps: int):
    """(b, a) with a[0] = 1 of the Adams-Moulton rule of `steps` steps on u' = (x - u) / tau,
    u_k - u_{k-1} = dt sum_j w_j f_{k-j}: with r = dt / tau, a = e_0 - e_1 + r w and b = r w,
    scaled by 1 / a_0. Kept as the comparison of the tests: for steps >= 3 the rule is not
    A-stable and diverges when r > 3 (c_u < k_u dt / 3, 20 N s/m for the paper's tyre at 1 ms),
    which the exponential rule of `tyre_filter_coefficients` does not."""
    r = dt / tau
    w = ADAMS_MOULTON[steps]
    a = r * w
    a[0] += 1.0
    a[1] -= 1.0
    return r * w / a[0], a / a[0]


def _exponential_moments(r: float, n_max: int) -> np.ndarray:
    """m_n = int_0^1 r exp(-r (1 - s)) s^n ds for n = 0..n_max: by the series
    r sum_k (-r)^k n! / (n + k + 1)! for r < 1 (no cancellation), else by the recurrence
    m_n = 1 - n m_{n-1} / r from m_0 = 1 - exp(-r) (each step amplifies errors by n / r <= 3)."""
    if r < 1.0:
        out = np.empty(n_max + 1)
        for n in range(n_max + 1):
            total, k = 0.0, 0
            term = math.factorial(n) / math.factorial(n + 1)
            while abs(term) > 1e-18 * abs(total) or k == 0:
                total += term
                k += 1
                term *= -r / (n + k + 1)
            out[n] = r * total
        return out
    m = [-math.expm1(-r)]
    for n in range(1, n_max + 1):
        m.append(1.0 - n * m[-1] / r)
    return np.array(m)


def tyre_filter_coefficients(tau: float, dt: float, steps: int = TYRE_FILTER_STEPS):
    """(b, a) with a[0] = 1 of the tyre filter sum_j a_j u_{k-j} = sum_j b_j x_{k-j}.

    From k u + c u' = g with x = g / k and tau = c / k: u' = (x - u) / tau, solved exactly over
    each step with x interpolated by the polynomial through x_k .. x_{k-steps} (an exponential
    integrator, docs/model.md section 9): u_k = exp(-r) u_{k-1} + sum_j b_j x_{k-j}, r = dt / tau,
    b_j = int_0^1 r exp(-r (1 - s)) L_j(s) ds with L_j the Lagrange basis on the nodes
    s = 1, 0, -1, ... (x_{k-j} at s = 1 - j). Of order steps + 1 in dt, stable for every tau
    (its pole exp(-r) lies in (0, 1)), and u -> x as tau -> 0 (b -> e_0) where the
    Adams-Moulton rule of the same order diverges (`adams_moulton_coefficients`). Its gain
    at zero frequency is 1 (sum b = 1 - exp(-r) = sum a).
    """
    r = dt / tau
    b = _lagrange_basis(steps) @ _exponential_moments(r, steps)
    a = np.zeros(steps + 1)
    a[0], a[1] = 1.0, -math.exp(-r)
    return b, a


@functools.cache
def _lagrange_basis(steps: int) -> np.ndarray:
    """(steps + 1, steps + 1): row j the power coefficients (lowest first) of the Lagrange
    basis polynomial L_j on the nodes s = 1, 0, -1, ... (the same for every tau: computed once,
    which makes a filter's coefficients ~20x cheaper where c_u changes from set to set)."""
    nodes = 1.0 - np.arange(steps + 1.0)
    out = np.empty((steps + 1, steps + 1))
    for j in range(steps + 1):
        others = np.delete(nodes, j)
        out[j] = (np.poly(others) / np.prod(nodes[j] - others))[::-1]
    out.setflags(write=False)
    return out


def tyre_filter_gain(tau: float, dt: float) -> float:
    """The factor by which the tyre filter scales the innovation sd of a stationary input (1
    for a spring-only tyre): its numerator's Mahler measure |b_0| prod max(1, |z_k|) over the
    zeros z_k of B (Kolmogorov-Szego; the pole exp(-r) lies inside the unit circle). B is
    minimum-phase, and the factor b_0 alone, only at large r = dt / tau (c_u below about 20
    N s/m for the paper's tyre at 1 ms): at smaller r one zero of its cubic lies near -2.3,
    and b_0 alone would undercount the residual's log-determinant change by 2 n log 2.3
    (13,000 nats between c_u = 14 and 1000 N s/m on the paper grid; with the Mahler measure
    the corrected log-determinant stays within 30 nats from 14 to 2000 N s/m)."""
    if tau == 0.0:
        return 1.0
    b = tyre_filter_coefficients(tau, dt)[0]
    zeros = np.roots(b)
    return float(abs(b[0]) * np.prod(np.maximum(1.0, np.abs(zeros))))


def tyre_static_state(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The filter's DF2T state s_{-1} per unit input at rest (u = x = 1 at every k < 0), the
    static start: s_i = sum_{j > i} (b_j - a_j) (scipy's lfilter convention, 1-based i)."""
    d = b - a
    return np.array([d[i + 1 :].sum() for i in range(b.size - 1)])


def tyre_filter(x: np.ndarray, tau: np.ndarray | float, dt: float) -> np.ndarray:
    """The input profile u through a damped tyre: k u + c u' = g, from x = g / k.

    x: (..., n_steps); tau: c / k (s), one per row of x (broadcast to x.shape[:-1]). The
    Adams-Moulton rule of `tyre_filter_coefficients` from the static start (the vehicle at
    rest before t = 0: u_j = x_j = x_0 for j < 0, hence u_0 = x_0). Rows with tau = 0 are x
    itself (a spring-only tyre, u = g / k, bit for bit).
    """
    x = np.asarray(x, dtype=float)
    n = x.shape[-1]
    taus = np.broadcast_to(np.asarray(tau, dtype=float), x.shape[:-1]).reshape(-1)
    out = x.copy()
    flat_x, flat_out = x.reshape(-1, n), out.reshape(-1, n)
    for t in np.unique(taus[taus > 0.0]):
        rows = taus == t
        b, a = tyre_filter_coefficients(float(t), dt)
        xs = flat_x[rows]
        zi = tyre_static_state(b, a)[None, :] * xs[:, :1]
        flat_out[rows] = scipy.signal.lfilter(b, a, xs, axis=-1, zi=zi)[0]
    return out


def newmark_linear(
    M: np.ndarray,
    C: np.ndarray,
    K: np.ndarray,
    Q: np.ndarray,
    dt: float,
    s0: np.ndarray | None = None,
    v0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plain step-by-step Newmark for constant matrices: the reference integrator.

    Q: (n_steps, n) loads at t_k. Returns displacement, velocity, acceleration, each
    (n_steps, n); s''_0 from the equation of motion at t = 0.
    """
    Q = np.asarray(Q, dtype=float)
    n_steps, n = Q.shape
    s = np.zeros((n_steps, n))
    v = np.zeros((n_steps, n))
    a = np.zeros((n_steps, n))
    s[0] = 0.0 if s0 is None else s0
    v[0] = 0.0 if v0 is None else v0
    a[0] = np.linalg.solve(M, Q[0] - C @ v[0] - K @ s[0])
    lu = scipy.linalg.lu_factor(M + 0.5 * dt * C + 0.25 * dt * dt * K)
    for k in range(1, n_steps):
        rhs = (
            Q[k]
            - C @ (v[k - 1] + 0.5 * dt * a[k - 1])
            - K @ (s[k - 1] + dt * v[k - 1] + 0.25 * dt * dt * a[k - 1])
        )
        a[k] = scipy.linalg.lu_solve(lu, rhs)
        v[k] = v[k - 1] + 0.5 * dt * (a[k - 1] + a[k])
        s[k] = s[k - 1] + dt * v[k - 1] + 0.25 * dt * dt * (a[k - 1] + a[k])
    return s, v, a


def discrete_frequency(omega: np.ndarray | float, dt: float) -> np.ndarray:
    """Frequency (rad/s) at which undamped average-acceleration Newmark oscillates.

    The update is the bilinear transform, so its free vibration is exactly
    cos(Omega t_k) with Omega = (2/dt) arctan(omega dt / 2): amplitude kept, period longer.
    """
    return 2.0 / dt * np.arctan(0.5 * np.asarray(omega) * dt)


def period_elongation(omega: np.ndarray | float, dt: float) -> np.ndarray:
    """Relative period error of the scheme for modes of circular frequency omega."""
    omega = np.asarray(omega, dtype=float)
    return omega / discrete_frequency(omega, dt) - 1.0
