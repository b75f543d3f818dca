"""The Hermite-element bridge against closed-form Euler-Bernoulli beam results.

References: natural frequencies of a uniform simply supported beam
omega_n = (n pi / L)^2 sqrt(EI / rhoA); static deflection under a point load P at x = a
(b = L - a): w(x) = -P b x (L^2 - b^2 - x^2) / (6 L EI) for x <= a (mirror image for x > a),
so w(L/2) = -P L^3 / (48 EI) under a midspan load. Displacements positive up, P downward.
"""

from __future__ import annotations

import numpy as np
import pytest

from vbi_bayes.config import BridgeConfig
from vbi_bayes.physics.bridge import Bridge, modal_damping_ratios

L, EI, RHOA = 30.0, 1.56e11, 3000.0  # the paper's bridge (Table II)


def make_bridge(n_elements=6, EI=EI, rhoA=RHOA, zeta=0.02, length=L) -> Bridge:
    EI = tuple(np.broadcast_to(np.asarray(EI, dtype=float), (n_elements,)))
    rhoA = tuple(np.broadcast_to(np.asarray(rhoA, dtype=float), (n_elements,)))
    return Bridge(BridgeConfig(length, n_elements, EI, rhoA, zeta))


def exact_omega(n, length=L, ei=EI, rhoa=RHOA):
    return (np.asarray(n) * np.pi / length) ** 2 * np.sqrt(ei / rhoa)


def frequency_errors(n_elements: int) -> np.ndarray:
    omega = make_bridge(n_elements).omega[:3]
    return omega / exact_omega(np.arange(1, 4)) - 1.0


def test_frequencies_paper_mesh():
    err = frequency_errors(6)
    print(
        f"\n[bridge] 6 elements, frequency errors modes 1-3: {err[0]:.2e} {err[1]:.2e} {err[2]:.2e}"
    )
    # Consistent-mass Hermite elements bound the frequencies from above.
    assert np.all(err > 0)
    assert err[0] < 1e-4 and err[1] < 1.5e-3 and err[2] < 6e-3
    np.testing.assert_allclose(err, [5.18e-5, 8.10e-4, 3.95e-3], rtol=0.01)


def test_frequencies_fine_mesh_converge_at_fourth_order():
    coarse, fine = frequency_errors(6), frequency_errors(20)
    print(
        f"[bridge] 20 elements, frequency errors modes 1-3: "
        f"{fine[0]:.2e} {fine[1]:.2e} {fine[2]:.2e}"
    )
    assert np.all(fine > 0)
    assert np.all(fine < 5e-5)
    # The frequency error of cubic Hermite elements falls as h^4.
    order = np.log(coarse / fine) / np.log(20 / 6)
    assert np.all((order > 3.7) & (order < 4.3)), order


def test_mode_shapes_are_mass_normalised_and_sinusoidal():
    br = make_bridge(20)
    Phi, omega = br.mode_shapes, br.omega
    n = br.n_dof
    np.testing.assert_allclose(Phi.T @ br.M @ Phi, np.eye(n), atol=1e-10)
    np.testing.assert_allclose(
        Phi.T @ br.K @ Phi, np.diag(omega**2), rtol=1e-9, atol=1e-12 * omega.max() ** 2
    )
    # Mass-normalised sin(n pi x / L) has amplitude sqrt(2 / (rhoA L)).
    x = np.linspace(0.0, L, 61)
    for mode in range(3):
        exact = np.sqrt(2.0 / (RHOA * L)) * np.sin((mode + 1) * np.pi * x / L)
        shape = br.mode_shape(x, mode)
        shape *= np.sign(shape @ exact)
        assert np.max(np.abs(shape - exact)) < 1e-3 * np.max(exact)


def static_deflection(br: Bridge, x_load: float, P: float, x_eval: np.ndarray) -> np.ndarray:
    """Deflection under a downward point load P at x_load (consistent nodal load)."""
    F = -P * br.interpolation_matrix(np.array([x_load]))[0]
    y = np.linalg.solve(br.K, F)
    return br.deflection(y, x_eval)


def closed_form_deflection(x, a, P, length=L, ei=EI):
    """Simply supported beam, point load P (down) at x = a: deflection (up positive)."""
    x = np.asarray(x, dtype=float)
    b = length - a
    left = P * b * x * (length**2 - b**2 - x**2) / (6 * length * ei)
    xr = length - x
    right = P * a * xr * (length**2 - a**2 - xr**2) / (6 * length * ei)
    return -np.where(x <= a, left, right)


def test_static_midspan_point_load():
    P = 1e5
    br = make_bridge(6)
    w = static_deflection(br, L / 2, P, np.array([L / 2]))[0]
    exact = -P * L**3 / (48 * EI)
    print(f"[bridge] static midspan deflection rel. error: {abs(w / exact - 1):.1e}")
    assert w == pytest.approx(exact, rel=1e-12)


def test_static_off_node_point_load():
    """A load between nodes: Hermite elements give the exact nodal deflections and rotations,
    hence the exact deflection everywhere outside the loaded element."""
    P, a = 1e5, 7.0  # h = 5 m: the load sits inside element 1 (5..10 m)
    br = make_bridge(6)
    x_nodes = np.linspace(0.0, L, 7)
    x_free = np.array([2.5, 12.0, 17.3, 26.0])  # off-node points in unloaded elements
    x = np.concatenate([x_nodes, x_free])
    w = static_deflection(br, a, P, x)
    exact = closed_form_deflection(x, a, P)
    scale = np.max(np.abs(exact))
    err = np.max(np.abs(w - exact)) / scale
    print(f"[bridge] static off-node load, max rel. error outside the loaded element: {err:.1e}")
    assert err < 1e-12
    # Inside the loaded element the cubic interpolant is only an approximation.
    w_a = static_deflection(br, a, P, np.array([a]))[0]
    assert w_a == pytest.approx(closed_form_deflection(a, a, P), rel=1e-2)


def test_stiffer_half_raises_every_frequency_and_moves_mode_1_to_the_soft_half():
    uniform = make_bridge(6)
    stiff = make_bridge(6, EI=[2 * EI] * 3 + [EI] * 3)
    double = make_bridge(6, EI=2 * EI)
    # K grows (in the Loewner order) from uniform -> half stiffer -> all stiffer.
    assert np.all(stiff.omega > uniform.omega)
    assert np.all(stiff.omega < double.omega)
    np.testing.assert_allclose(double.omega, np.sqrt(2) * uniform.omega, rtol=1e-12)
    x = np.linspace(0.0, L, 301)
    assert x[np.argmax(np.abs(stiff.mode_shape(x, 0)))] > L / 2
    heavier = make_bridge(6, rhoA=[1.5 * RHOA] * 3 + [RHOA] * 3)
    assert np.all(heavier.omega < uniform.omega)


def test_rayleigh_damping_ratio_exact_on_modes_1_and_2():
    zeta = 0.02
    for br in (make_bridge(6, zeta=zeta), make_bridge(6, EI=[EI, 2 * EI] * 3, zeta=zeta)):
        Phi, omega = br.mode_shapes, br.omega
        modal_c = Phi.T @ br.C @ Phi
        # Rayleigh damping is diagonal in the undamped modes: c_n = 2 zeta_n omega_n.
        off = modal_c - np.diag(np.diag(modal_c))
        assert np.max(np.abs(off)) < 1e-9 * np.max(np.abs(modal_c))
        ratios = np.diag(modal_c) / (2 * omega)
        np.testing.assert_allclose(ratios[:2], zeta, rtol=1e-10)
        assert np.all(ratios[2:] > zeta)
        a, b = br.rayleigh
        np.testing.assert_allclose(modal_damping_ratios(omega, a, b), ratios, rtol=1e-9)
    assert make_bridge(6, zeta=0.0).rayleigh == (0.0, 0.0)
