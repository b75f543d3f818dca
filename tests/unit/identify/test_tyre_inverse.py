"""The inverse map through a damped tyre (docs/model.md section 9, step 2).

- The tyre filter (the exponential rule on a cubic interpolant) is of fourth order, stable
  for every damping (where Adams-Moulton of that order diverges), and the identity for a
  spring-only tyre.
- On noise-free data of our own simulator with c_u1 = c_u2 = 1000 N s/m, the back-calculated
  input profiles match the simulator's and J at the truth is below 1e-4 of J at a 1 % error of
  EI (what the discretisation leaves against the simulator's exact road rate), where the
  undamped map leaves J(truth) above J(EI + 1 %).
- The per-vehicle path (c_u free) equals the nominal path at the nominal values.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.signal

from vbi_bayes.config import load_model
from vbi_bayes.errors import DataError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.physics.newmark import (
    adams_moulton_coefficients,
    tyre_filter,
    tyre_filter_coefficients,
    tyre_static_state,
)
from vbi_bayes.simulation import simulate

CU = 1000.0


def with_tyres(model, c1, c2):
    return dataclasses.replace(model, vehicle=dataclasses.replace(model.vehicle, c_u1=c1, c_u2=c2))


@pytest.fixture(scope="module")
def damped():
    m = with_tyres(load_model("paper2021"), CU, CU)
    sim = simulate(m, warn=False)
    sc = m.scenario
    return m, sim, Measurement(sim.acceleration_clean, sc.dt, sc.speed, sc.x0)


def test_tyre_filter_is_a_fourth_order_rule():
    """u = sin^4(w t) (at rest before t = 0 to its third derivative): the filter of
    x = u + tau u' returns u with an error that falls 16-fold per halving of dt (the
    exponential rule on a cubic interpolant is of order 4); the trapezoidal rule's falls
    4-fold."""
    tau, w, T = 1000.0 / 6e4, 2 * np.pi * 12.0, 0.5
    errors = {}
    for steps in (1, 3):
        for dt in (1e-3, 5e-4):
            t = np.arange(int(round(T / dt)) + 1) * dt
            u = np.sin(w * t) ** 4
            x = u + tau * 4 * w * np.sin(w * t) ** 3 * np.cos(w * t)
            if steps == 3:
                got = tyre_filter(x, tau, dt)
            else:
                b, a = adams_moulton_coefficients(tau, dt, steps=1)
                got = scipy.signal.lfilter(b, a, x, zi=tyre_static_state(b, a) * x[0])[0]
            errors[steps, dt] = np.max(np.abs(got - u))
    order4 = errors[3, 1e-3] / errors[3, 5e-4]
    order2 = errors[1, 1e-3] / errors[1, 5e-4]
    print(
        f"\n[tyre filter] max error at dt = 1 ms: {errors[3, 1e-3]:.1e} (trapezoidal "
        f"{errors[1, 1e-3]:.1e}); ratio per halving {order4:.1f} ({order2:.1f})"
    )
    assert 14.0 < order4 < 18.0 and 3.5 < order2 < 4.5
    assert errors[3, 1e-3] < errors[1, 1e-3] / 30.0
    # Two rows, two time constants; tau = 0 returns the input bit for bit.
    both = tyre_filter(np.stack([x, x]), np.array([tau, 0.0]), 5e-4)
    np.testing.assert_array_equal(both[0], tyre_filter(x, tau, 5e-4))
    np.testing.assert_array_equal(both[1], x)


def test_tyre_filter_is_stable_for_every_damping():
    """Stiff tyres (tau << dt): the exponential rule stays within 5e-5 of the exact u (peak 1) for
    c_u = 1..20 N s/m (dt k_u / c_u = 3..60), where the three-step Adams-Moulton rule of the
    same order diverges (its stability ends at dt / tau = 3), and c_u -> 0 gives u = x."""
    w, dt = 2 * np.pi * 12.0, 1e-3
    t = np.arange(501) * dt
    u = np.sin(w * t) ** 4
    du = 4 * w * np.sin(w * t) ** 3 * np.cos(w * t)
    for c in (1.0, 5.0, 20.0):
        tau = c / 6e4
        x = u + tau * du
        assert np.max(np.abs(tyre_filter(x, tau, dt) - u)) < 5e-5
        b, a = adams_moulton_coefficients(tau, dt, steps=3)
        if c < 20.0:
            am = scipy.signal.lfilter(b, a, x, zi=tyre_static_state(b, a) * x[0])[0]
            assert not np.all(np.abs(am - u) < 1.0)  # diverges
    b, a = tyre_filter_coefficients(1e-12, dt)  # b - e_0 = O(tau / dt)
    np.testing.assert_allclose(b, [1.0, 0.0, 0.0, 0.0], atol=1e-8)
    np.testing.assert_allclose(a, [1.0, 0.0, 0.0, 0.0], atol=1e-12)


def test_damped_map_recovers_the_simulated_profiles(damped):
    m, sim, meas = damped
    problem = InverseProblem(meas, m, ["EI", "rhoA"])
    u, P, _ = problem.vehicle_terms([problem.vehicle])
    scale = np.max(np.abs(sim.input_profile))
    err_u = np.max(np.abs(u[0].T - sim.input_profile)) / scale
    err_P = np.max(np.abs(P[0].T - sim.contact_force)) / np.max(np.abs(sim.contact_force))
    J = problem.objective(np.array([[1.0, 1.0], [1.01, 1.0]]))
    undamped = InverseProblem(meas, with_tyres(m, 0.0, 0.0), ["EI", "rhoA"])
    J0 = undamped.objective(np.array([[1.0, 1.0], [1.01, 1.0]]))
    print(f"\n[tyre inverse] u error {err_u:.1e} of the peak, P {err_P:.1e}; J(truth) "
          f"{J[0]:.3e}, J(EI + 1 %) {J[1]:.3e} (ratio {J[0] / J[1]:.1e}); undamped map "
          f"{J0[0]:.3e}, {J0[1]:.3e}")  # fmt: skip
    assert err_u < 1e-4
    assert err_P < 1e-9
    assert J[0] < 1e-4 * J[1]
    assert J0[0] > J0[1]  # the spring-only map prefers a wrong EI
    ref = InverseProblem(meas, m, ["EI", "rhoA"], solver="reference")
    np.testing.assert_allclose(ref.objective(np.array([[1.0, 1.0], [1.01, 1.0]])), J, rtol=1e-6)


def test_free_tyre_damping_path_equals_the_nominal_path(damped):
    m, _, meas = damped
    held = InverseProblem(meas, m, ["EI", "rhoA"])
    free = InverseProblem(meas, m, ["EI", "rhoA", "c_u1", "k_u2"])
    assert free.tyre_varies and not held.tyre_varies
    theta = np.array([[1.0, 1.0], [1.02, 0.99]])
    nominal = np.c_[theta, np.ones((2, 2))]
    # To the rounding of the profiles (~1e-2 m): the filter runs on other sums of the rows.
    np.testing.assert_allclose(free.residual(nominal), held.residual(theta), rtol=0, atol=1e-15)
    np.testing.assert_allclose(free.objective(nominal), held.objective(theta), rtol=1e-9)
    np.testing.assert_allclose(free.bridge_residual(nominal), held.bridge_residual(theta),
                               rtol=0, atol=1e-15)  # fmt: skip
    # Another c_u1 and k_u2: the same as a model file with those values held.
    other = InverseProblem(meas, dataclasses.replace(m, vehicle=dataclasses.replace(
        m.vehicle, c_u1=1.3 * CU, k_u2=0.9 * m.vehicle.k_u2)), ["EI", "rhoA"])  # fmt: skip
    np.testing.assert_allclose(free.objective(np.array([[1.02, 0.99, 1.3, 0.9]])),
                               other.objective(theta[1:]), rtol=1e-9)  # fmt: skip
    with pytest.raises(DataError, match="fixed tyre filters"):
        free.batch_inputs({"c_u1": np.array([CU])})
