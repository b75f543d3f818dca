"""The Hermite-element bridge against closed-form Euler-Bernoulli beam results.

References: natural frequencies of a uniform simply supported beam
omega_n = (n pi / L)^2 sqrt(EI / rhoA); static deflection under a point load P at x = a
(b = L - a): w(x) = -P b x (L^2 - b^2 - x^2) / (6 L EI) for x <= a (mirror image for x > a),
so w(L/2) = -P L^3 / (48 EI) under a midspan load. Displacements positive up, P downward.
The supports' rotational springs: the clamped-clamped closed form and the exact frequency
equation of a beam with equal springs at both ends (`spring_frequency_roots`).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import brentq

from vbi_bayes.config import BridgeConfig
from vbi_bayes.physics.bridge import Bridge, modal_damping_ratios

L, EI, RHOA = 30.0, 1.56e11, 3000.0  # the paper's bridge (Table II)


def make_bridge(n_elements=6, EI=EI, rhoA=RHOA, zeta=0.02, length=L, k_rot=(0.0, 0.0)) -> Bridge:
    EI = tuple(np.broadcast_to(np.asarray(EI, dtype=float), (n_elements,)))
    rhoA = tuple(np.broadcast_to(np.asarray(rhoA, dtype=float), (n_elements,)))
    return Bridge(BridgeConfig(length, n_elements, EI, rhoA, zeta, (), *k_rot))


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


# ------------------------------------------------------------------ rotational support springs

#: beta_n L of the clamped-clamped beam (roots of cos(bL) cosh(bL) = 1).
CLAMPED_BETA_L = np.array([4.730040744862704, 7.853204624095838, 10.995607838001671])


def spring_frequency_roots(kappa: float) -> np.ndarray:
    """beta_n L, n = 1..3, of a uniform beam with w = 0 and equal rotational springs k at both
    ends (kappa = k L / EI): EI w'' = k w' at x = 0, -EI w'' = k w' at x = L.

    Derivation: the modes are symmetric or antisymmetric about midspan. With s = x - L/2,
    l = L/2 and lam = beta L: symmetric w = a cos(beta s) + b cosh(beta s); w(l) = 0 gives
    b = -a cos(beta l) / cosh(beta l), and -EI w''(l) = k w'(l) then reads

        2 lam cos(lam/2) + kappa (sin(lam/2) + cos(lam/2) tanh(lam/2)) = 0;

    antisymmetric w = a sin(beta s) + b sinh(beta s), b = -a sin(beta l) / sinh(beta l):

        2 lam sin(lam/2) - kappa (cos(lam/2) - sin(lam/2) coth(lam/2)) = 0.

    kappa = 0 gives sin / cos(lam/2) = 0 (lam = n pi, simply supported); kappa -> inf gives
    tan(lam/2) = -tanh(lam/2) and tan(lam/2) = tanh(lam/2) (clamped-clamped). Mode n lies
    between the two limits (symmetric for n = 1, 3, antisymmetric for n = 2); brentq there.
    """

    def sym(lam: float) -> float:
        h = lam / 2
        return 2 * lam * np.cos(h) + kappa * (np.sin(h) + np.cos(h) * np.tanh(h))

    def anti(lam: float) -> float:
        h = lam / 2
        return 2 * lam * np.sin(h) - kappa * (np.cos(h) - np.sin(h) / np.tanh(h))

    eq = (sym, anti, sym)
    return np.array(
        [brentq(eq[n], (n + 1) * np.pi, CLAMPED_BETA_L[n], xtol=1e-15, rtol=1e-15)
         for n in range(3)]
    )  # fmt: skip


def beta_omega(beta_l: np.ndarray) -> np.ndarray:
    return (np.asarray(beta_l) / L) ** 2 * np.sqrt(EI / RHOA)


def test_zero_springs_are_the_simply_supported_beam_bit_for_bit():
    plain, zero = make_bridge(6), make_bridge(6, k_rot=(0.0, 0.0))
    ref = Bridge(BridgeConfig(L, 6, (EI,) * 6, (RHOA,) * 6, 0.02))
    for br in (plain, zero):
        np.testing.assert_array_equal(br.K, ref.K)
        np.testing.assert_array_equal(br.M, ref.M)
        np.testing.assert_array_equal(br.omega, ref.omega)
        assert br.rayleigh == ref.rayleigh


def test_springs_to_zero_give_the_simply_supported_closed_form():
    """k_rot -> 0 (k L / EI = 1e-12) on 40 elements: the simply supported closed form to the
    mesh's error (the 6-element errors scaled by h^4: 2.6e-8, 4.1e-7, 2.0e-6)."""
    br = make_bridge(40, k_rot=(1e-12 * EI / L,) * 2)
    err = br.omega[:3] / exact_omega(np.arange(1, 4)) - 1.0
    print(f"[bridge] k_rot L/EI = 1e-12, 40 elements, errors modes 1-3: {err}")
    assert np.all(err > 0)
    assert np.all(err < [3e-8, 5e-7, 2.5e-6])


def test_stiff_springs_give_the_clamped_clamped_closed_form():
    """k_rot L / EI = 1e14 on 40 elements: the clamped-clamped closed form to the mesh's error,
    and (to 1e-9) the same mesh with the support rotations removed as well: the penalty limit
    is exact (its own error is about 4 EI / (k L) = 4e-14)."""
    br = make_bridge(40, k_rot=(1e14 * EI / L,) * 2)
    err = br.omega[:3] / beta_omega(CLAMPED_BETA_L) - 1.0
    print(f"[bridge] k_rot L/EI = 1e14, 40 elements, clamped errors modes 1-3: {err}")
    # measured: 1.36e-7, 1.03e-6, 3.96e-6 (consistent mass: from above)
    assert np.all(err > 0)
    assert np.all(err < [2e-7, 1.5e-6, 5e-6])
    clamped = make_bridge(40)
    keep = np.arange(1, clamped.n_dof - 1)  # drop theta(0) and theta(L) too
    lam = scipy.linalg.eigh(
        clamped.K[np.ix_(keep, keep)], clamped.M[np.ix_(keep, keep)], eigvals_only=True
    )
    np.testing.assert_allclose(br.omega[:3], np.sqrt(lam[:3]), rtol=1e-9)
    # Mass-normalised modes all the same.
    Phi = br.mode_shapes[:, :10]
    np.testing.assert_allclose(Phi.T @ br.M @ Phi, np.eye(10), atol=1e-9)


@pytest.mark.parametrize("kappa", [1e9 * L / EI, 10.0])
def test_springs_match_the_exact_frequency_equation(kappa):
    """Equal springs k = kappa EI / L (kappa = 0.19: issue 19's 1e9 N m/rad on the paper
    bridge) on 40 elements against the roots of `spring_frequency_roots`."""
    br = make_bridge(40, k_rot=(kappa * EI / L,) * 2)
    exact = beta_omega(spring_frequency_roots(kappa))
    err = br.omega[:3] / exact - 1.0
    print(f"[bridge] kappa = {kappa:.3g}, 40 elements, errors modes 1-3: {err}")
    # measured: 2.8e-8, 4.3e-7, 2.2e-6 (kappa 0.19); 8.1e-8, 6.8e-7, 2.8e-6 (kappa 10)
    assert np.all(err > 0)
    assert np.all(err < [1.5e-7, 1e-6, 4e-6])
    # Between the two limits, and well away from both.
    assert np.all(spring_frequency_roots(kappa) > np.pi * np.arange(1, 4) + 1e-3)
    assert np.all(spring_frequency_roots(kappa) < CLAMPED_BETA_L - 1e-3)


def test_one_spring_mirrors_the_other_and_rayleigh_refits_to_the_new_modes():
    k = 1e9
    left, right = make_bridge(6, k_rot=(k, 0.0)), make_bridge(6, k_rot=(0.0, k))
    np.testing.assert_allclose(left.omega, right.omega, rtol=1e-12)
    assert np.all(left.omega[:3] > make_bridge(6).omega[:3])
    # The spring acts on theta(0) (left) and theta(L) (right) only.
    dK = left.K - make_bridge(6).K
    assert dK[0, 0] == k and np.count_nonzero(dK) == 1
    dK = right.K - make_bridge(6).K
    assert dK[-1, -1] == k and np.count_nonzero(dK) == 1
    # The damping ratio is the parameter: Rayleigh is refitted to the springs' modes 1, 2.
    both = make_bridge(6, k_rot=(k, k), zeta=0.02)
    Phi, omega = both.mode_shapes, both.omega
    ratios = np.diag(Phi.T @ both.C @ Phi) / (2 * omega)
    np.testing.assert_allclose(ratios[:2], 0.02, rtol=1e-10)
