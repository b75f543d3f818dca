"""Average-acceleration Newmark against exact results for single- and multi-DOF oscillators.

References: the scheme is the trapezoidal rule (bilinear transform), so undamped free
vibration is exactly cos(Omega t_k) with Omega = (2/dt) arctan(omega dt / 2) and the discrete
energy 1/2 v^T M v + 1/2 s^T K s is conserved; a damped oscillator under a step load follows
the closed-form step response and settles at F/k; the trapezoid rule integrates a linear
function exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

from vbi_bayes.physics.newmark import (
    discrete_frequency,
    integrate_acceleration,
    newmark_linear,
    period_elongation,
)


def sdof(m, c, k):
    return np.array([[m]]), np.array([[c]]), np.array([[k]])


def test_undamped_free_vibration_is_exactly_the_discrete_cosine():
    omega, dt, n = 2 * np.pi * 2.0, 0.01, 2000  # 5 % of a period per step
    M, C, K = sdof(3.0, 0.0, 3.0 * omega**2)
    s, v, a = newmark_linear(M, C, K, np.zeros((n, 1)), dt, s0=np.array([1.0]))
    t = dt * np.arange(n)
    Omega = 2 / dt * np.arctan(omega * dt / 2)
    err = np.max(np.abs(s[:, 0] - np.cos(Omega * t)))
    print(f"\n[newmark] SDOF free vibration vs cos(Omega t_k), max abs. error: {err:.1e}")
    assert err < 1e-11
    assert discrete_frequency(omega, dt) == pytest.approx(Omega, rel=1e-15)
    assert period_elongation(omega, dt) == pytest.approx(omega / Omega - 1, rel=1e-12)
    # Far from the discrete frequency the continuous solution is off by much more.
    assert np.max(np.abs(s[:, 0] - np.cos(omega * t))) > 1e3 * err


def test_discrete_energy_is_conserved_multi_dof():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 3))
    M = A @ A.T + 3 * np.eye(3)
    B = rng.normal(size=(3, 3))
    K = 1e3 * (B @ B.T + np.eye(3))
    n, dt = 5000, 0.02
    s, v, _ = newmark_linear(M, np.zeros((3, 3)), K, np.zeros((n, 3)), dt, s0=rng.normal(size=3))
    energy = 0.5 * np.einsum("ti,ij,tj->t", v, M, v) + 0.5 * np.einsum("ti,ij,tj->t", s, K, s)
    drift = np.max(np.abs(energy / energy[0] - 1))
    print(f"[newmark] 3-DOF undamped, relative energy drift over {n} steps: {drift:.1e}")
    assert drift < 1e-12


def test_damped_step_response():
    m, k, zeta, F = 2.0, 800.0, 0.05, 100.0
    omega = np.sqrt(k / m)
    c = 2 * zeta * m * omega
    dt, n = 1e-3, 40000  # 40 s: the transient has decayed by exp(-40) by the end
    s, _, _ = newmark_linear(*sdof(m, c, k), np.full((n, 1), F), dt)
    t = dt * np.arange(n)
    wd = omega * np.sqrt(1 - zeta**2)
    exact = (
        F
        / k
        * (1 - np.exp(-zeta * omega * t) * (np.cos(wd * t) + zeta * omega / wd * np.sin(wd * t)))
    )
    err = np.max(np.abs(s[:, 0] - exact)) / (F / k)
    final = abs(s[-1, 0] / (F / k) - 1)
    print(f"[newmark] damped step response: max error / static {err:.1e}, final {final:.1e}")
    assert final < 1e-12
    # The phase lag grows as (omega dt)^2 / 12 per radian while the transient decays as
    # exp(-zeta omega t): the error peaks near t = 1 / (zeta omega) at (omega dt)^2 / (12 zeta e).
    predicted = (omega * dt) ** 2 / (12 * zeta * np.e)
    assert 0.8 * predicted < err < 1.2 * predicted


def test_integrate_linear_acceleration_exactly():
    dt, n = 0.01, 1001
    t = dt * np.arange(n)
    c0, c1 = 0.7, -2.3
    acc = np.stack([np.full(n, c0), c0 + c1 * t], axis=-1)
    vel, disp = integrate_acceleration(acc, dt, axis=0)
    # Velocity: the trapezoid rule is exact for linear acceleration.
    np.testing.assert_allclose(vel[:, 1], c0 * t + c1 * t**2 / 2, rtol=1e-13, atol=1e-13)
    # Displacement: exact for constant acceleration ...
    np.testing.assert_allclose(disp[:, 0], c0 * t**2 / 2, rtol=1e-13, atol=1e-13)
    # ... and off by exactly c1 t dt^2 / 12 for linear acceleration (trapezoid of a parabola).
    exact = c0 * t**2 / 2 + c1 * t**3 / 6
    np.testing.assert_allclose(disp[:, 1], exact + c1 * t * dt**2 / 12, rtol=1e-12, atol=1e-13)


def test_integrate_polynomial_converges_second_order():
    def max_error(dt):
        t = np.arange(0.0, 2.0 + dt / 2, dt)
        _, disp = integrate_acceleration(3 * t**2 - t**3, dt)
        return np.max(np.abs(disp - (t**4 / 4 - t**5 / 20)))

    ratio = max_error(0.01) / max_error(0.005)
    assert ratio == pytest.approx(4.0, rel=0.02)


def test_integrate_acceleration_inverts_newmark_linear():
    """The inverse map's integration recovers Newmark's velocities and displacements."""
    rng = np.random.default_rng(3)
    M = np.diag([9e3, 5e2])
    C = np.array([[2e3, -2e3], [-2e3, 2e3]])
    K = np.array([[4.5e3, -4.5e3], [-4.5e3, 6.45e4]])
    n, dt = 3000, 1e-3
    Q = np.cumsum(rng.normal(scale=50.0, size=(n, 2)), axis=0)
    s, v, a = newmark_linear(M, C, K, Q, dt)
    vel, disp = integrate_acceleration(a, dt, axis=0)
    err_v = np.max(np.abs(vel - v)) / np.max(np.abs(v))
    err_s = np.max(np.abs(disp - s)) / np.max(np.abs(s))
    print(f"[newmark] integrate_acceleration vs newmark_linear: vel {err_v:.1e}, disp {err_s:.1e}")
    assert err_v < 1e-12 and err_s < 1e-12
