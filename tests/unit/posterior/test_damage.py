"""Damage in the bridge model (`[bridge] damage`) against closed forms.

References, both independent of the finite elements:

- static deflection of a simply supported beam with piecewise-constant EI under a point load,
  by the unit-load method w(s) = -integral M_P(x) m_s(x) / EI(x) dx: on every piece between the
  load, the point s and the EI steps the integrand is a quadratic, so Simpson's rule per piece
  is the exact integral (a closed form, no quadrature error);
- natural frequencies of the same beam from its exact characteristic equation: on each uniform
  piece w = A cosh(bx) + B sinh(bx) + C cos(bx) + D sin(bx), b^4 = omega^2 rhoA / EI; transfer
  matrices of the state (w, w', EI w'', EI w''') across the pieces and w = EI w'' = 0 at both
  supports leave a 2 x 2 determinant whose roots are the frequencies.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

from vbi_bayes.config import (
    BridgeConfig,
    DamageZone,
    load_model,
    model_to_toml,
    parse_model,
)
from vbi_bayes.config.damage import damage_factors, unresolved_damage_edges
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.parameters import ParameterSpace
from vbi_bayes.physics.bridge import Bridge
from vbi_bayes.simulation import damage_mesh_warnings

L, EI0, RHOA = 30.0, 1.56e11, 3000.0  # the paper's bridge
#: VBI-2D's multiple-damage example on the paper span: 20 % over 2 m at L/4, 10 % over 1 m at L/2.
VBI2D_ZONES = (DamageZone(6.5, 8.5, 0.2), DamageZone(14.5, 15.5, 0.1))


def beam(n_elements: int, zones=VBI2D_ZONES) -> Bridge:
    return Bridge(BridgeConfig(L, n_elements, (EI0,) * n_elements, (RHOA,) * n_elements, 0.0,
                               tuple(zones)))  # fmt: skip


def stiffness_pieces(zones) -> tuple[np.ndarray, np.ndarray]:
    """Breakpoints (m) and the EI of each piece between them, from the zones alone."""
    cuts = np.unique([0.0, L, *(x for z in zones for x in (z.x_start, z.x_end))])
    mid = 0.5 * (cuts[:-1] + cuts[1:])
    ei = np.full(mid.size, EI0)
    for z in zones:
        ei[(mid > z.x_start) & (mid < z.x_end)] *= 1.0 - z.reduction
    return cuts, ei


def exact_deflection(s: float, a: float, P: float, zones) -> float:
    """Unit-load method: deflection (up) at s under a downward load P at a."""

    def moment(x, at, load):  # sagging moment of a simply supported beam under a point load
        return load * np.where(x <= at, x * (L - at) / L, at * (L - x) / L)

    cuts, ei = stiffness_pieces(zones)
    points = np.unique(np.concatenate([cuts, [a, s]]))
    total = 0.0
    for x0, x1 in zip(points[:-1], points[1:], strict=True):
        xm = 0.5 * (x0 + x1)
        e = ei[np.searchsorted(cuts, xm) - 1]
        f = [moment(x, a, P) * moment(x, s, 1.0) / e for x in (x0, xm, x1)]
        total += (x1 - x0) / 6.0 * (f[0] + 4.0 * f[1] + f[2])
    return -total


def fe_deflection(bridge: Bridge, s: np.ndarray, a: float, P: float) -> np.ndarray:
    load = -P * bridge.interpolation_matrix(np.array([a]))[0]
    return bridge.interpolation_matrix(np.asarray(s)) @ np.linalg.solve(bridge.K, load)


def exact_frequencies(zones, n_modes: int, guesses: np.ndarray) -> np.ndarray:
    """Roots of the exact characteristic equation (rad/s) near the guesses."""
    cuts, ei = stiffness_pieces(zones)

    def basis(x, b, e):  # rows: w, w', EI w'', EI w''' of cosh, sinh, cos, sin
        ch, sh, c, sn = np.cosh(b * x), np.sinh(b * x), np.cos(b * x), np.sin(b * x)
        return np.array([
            [ch, sh, c, sn],
            [b * sh, b * ch, -b * sn, b * c],
            [e * b**2 * ch, e * b**2 * sh, -e * b**2 * c, -e * b**2 * sn],
            [e * b**3 * sh, e * b**3 * ch, e * b**3 * sn, -e * b**3 * c],
        ])  # fmt: skip

    def det(omega):
        T = np.eye(4)
        for x0, x1, e in zip(cuts[:-1], cuts[1:], ei, strict=True):
            b = (omega**2 * RHOA / e) ** 0.25
            T = basis(x1 - x0, b, e) @ np.linalg.inv(basis(0.0, b, e)) @ T
        return np.linalg.det(T[np.ix_([0, 2], [1, 3])])  # w(0) = M(0) = 0 -> w(L) = M(L) = 0

    roots = []
    for g in guesses[:n_modes]:
        lo, hi = 0.98 * g, 1.02 * g
        roots.append(scipy.optimize.brentq(det, lo, hi, xtol=1e-14 * g, rtol=1e-15))
    return np.array(roots)


# ------------------------------------------------------------------ the model file


def test_damage_example_loads_with_effective_element_EI():
    model = load_model("damage_example")
    b = model.bridge
    assert b.damage == VBI2D_ZONES and b.n_elements == 60
    EI = np.asarray(b.EI)
    x_mid = (np.arange(60) + 0.5) * 0.5
    expected = np.where((x_mid > 6.5) & (x_mid < 8.5), 0.8, 1.0)
    expected *= np.where((x_mid > 14.5) & (x_mid < 15.5), 0.9, 1.0)
    np.testing.assert_allclose(EI / EI0, expected, rtol=1e-15, atol=0)
    assert b.EI_intact == (EI0,) * 60
    assert unresolved_damage_edges(b.length, b.n_elements, b.damage) == []
    assert damage_mesh_warnings(model) == []
    # The round trip writes the intact EI and the zones, not the damaged EI (no double damage).
    again = parse_model(model_to_toml(model), model.source)
    assert again == model and "damage = [{x_start = 6.5" in model_to_toml(model)
    # The inverse map's nominal model and the beam read the damaged EI.
    phys = ParameterSpace(model, ["EI"]).physical(np.ones((1, 1)))
    np.testing.assert_array_equal(phys.EI[0], EI)
    np.testing.assert_array_equal(Bridge(b).EI, EI)


def test_undamaged_model_writes_the_toml_it_always_did():
    text = model_to_toml(load_model("paper2021"))
    assert "damage" not in text and "EI = [156000000000.0" in text


def test_coarse_mesh_warns_and_uses_the_flexibility_weighted_mean():
    model = load_model("damage_example", ["bridge.n_elements=6"])
    (msg,) = damage_mesh_warnings(model)
    assert "6.5, 8.5, 14.5, 15.5" in msg and "h = 5 m" in msg
    # element 2 (5..10 m): 2 m at 0.8 -> 5 / (3 + 2 / 0.8); element 3 (10..15 m): 0.5 m at 0.9
    expected = [1, 5 / (3 + 2 / 0.8), 5 / (4.5 + 0.5 / 0.9), 5 / (4.5 + 0.5 / 0.9), 1, 1]
    np.testing.assert_allclose(np.asarray(model.bridge.EI) / EI0, expected, rtol=1e-14)


def test_overlapping_zones_compound():
    zones = (DamageZone(0.0, 10.0, 0.5), DamageZone(5.0, 15.0, 0.2))
    np.testing.assert_allclose(damage_factors(L, 6, zones), [0.5, 0.4, 0.8, 1, 1, 1], rtol=1e-15)


def zones(text: str) -> str:
    return f"bridge.damage={text}"


@pytest.mark.parametrize(
    "override, expected",
    [
        (zones("[{x_start=1,x_end=2,reduction=1.0}]"), "[bridge] damage[0].reduction: must be < 1"),
        (zones("[{x_start=1,x_end=2,reduction=-0.1}]"), "damage[0].reduction: must be >= 0"),
        (zones("[{x_start=1,x_end=2,reduction=0.1},{x_start=3,x_end=2,reduction=0.1}]"),
         "[bridge] damage[1].x_end: must be > x_start (3.0), got 2"),
        (zones("[{x_start=-1,x_end=2,reduction=0.1}]"),
         "[bridge] damage[0].x_start: must lie on the span 0..length (30.0 m)"),
        (zones("[{x_start=1,x_end=31,reduction=0.1}]"), "damage[0].x_end: must lie on the span"),
        (zones("[{x_start=1,x_end=2}]"), "[bridge] damage[0].reduction: missing required key"),
        (zones("[{x_start=1,x_end=2,reduction=0.1,where=3}]"), "damage[0].where: unknown key"),
        (zones("[{x_start=1,x_end=2,reduktion=0.1}]"), "(did you mean 'reduction'?)"),
        (zones("[{x_start=1,x_end='a',reduction=0.1}]"), "damage[0].x_end: must be a number"),
        (zones("{x_start=1,x_end=2,reduction=0.1}"), "damage: must be an array of tables"),
        (zones("[1]"), "[bridge] damage[0]: must be a table"),
    ],
)  # fmt: skip
def test_bad_damage_is_one_line_naming_the_key(override, expected):
    with pytest.raises(ConfigError) as info:
        load_model("paper2021", [override])
    message = str(info.value)
    assert expected in message and "\n" not in message
    assert message.startswith(f"--set {override} (applied to ")  # the flag at fault is named


# ------------------------------------------------------------------ closed forms


def test_static_deflection_with_nodes_at_the_damage_edges_is_exact():
    """A node at every edge: nodal deflections equal the unit-load integral to round-off (which
    grows with cond(K), about n^4: 12 elements give 1e-14, 60 elements 4e-11, as the intact
    60-element beam's 6e-12)."""
    aligned = (DamageZone(5.0, 7.5, 0.2), DamageZone(15.0, 17.5, 0.1))  # nodes of 12 elements
    for n, zones, bound in ((12, aligned, 1e-13), (60, VBI2D_ZONES, 1e-9)):
        bridge = beam(n, zones)
        nodes = np.arange(1, n) * (L / n)
        worst = 0.0
        for a in (7.5, 15.0, 21.0):
            fe = fe_deflection(bridge, nodes, a, 1e5)
            exact = np.array([exact_deflection(s, a, 1e5, zones) for s in nodes])
            worst = max(worst, np.max(np.abs(fe - exact)) / np.max(np.abs(exact)))
        print(f"\n[damage] static deflection, edges on nodes ({n} el.): max rel. error {worst:.1e}")
        assert worst < bound
    # The reference itself: the textbook P L^3 / (48 EI) when intact; the damage adds 2.3 %.
    intact = exact_deflection(15.0, 15.0, 1e5, ())
    assert intact == pytest.approx(-1e5 * L**3 / (48 * EI0), rel=1e-14)
    damaged = exact_deflection(15.0, 15.0, 1e5, VBI2D_ZONES)
    assert damaged / intact - 1 == pytest.approx(0.0233, abs=1e-4)


def test_static_deflection_with_the_per_element_equivalent():
    """6 and 16 elements (edges inside elements): the harmonic equivalent's error, relative to
    the deflection and to the damage's own effect on it."""
    for n, bound_w, bound_effect in ((6, 3e-3, 0.12), (16, 1e-3, 0.05)):
        bridge = beam(n)
        nodes = np.arange(1, n) * (L / n)
        fe = fe_deflection(bridge, nodes, 15.0, 1e5)
        exact = np.array([exact_deflection(s, 15.0, 1e5, VBI2D_ZONES) for s in nodes])
        intact = np.array([exact_deflection(s, 15.0, 1e5, ()) for s in nodes])
        err_w = np.max(np.abs(fe - exact)) / np.max(np.abs(exact))
        err_effect = np.max(np.abs(fe - exact)) / np.max(np.abs(exact - intact))
        print(f"\n[damage] per-element equivalent, {n} el.: deflection error {err_w:.2e} "
              f"relative, {err_effect:.2e} of the damage effect")  # fmt: skip
        assert err_w < bound_w and err_effect < bound_effect


def test_frequency_shifts_against_the_exact_characteristic_equation():
    """VBI-2D's example: the first three frequencies drop; the FE shifts against the exact ones."""
    intact_exact = (np.arange(1, 4) * np.pi / L) ** 2 * np.sqrt(EI0 / RHOA)
    fine = beam(60).omega[:3]
    damaged_exact = exact_frequencies(VBI2D_ZONES, 3, fine)
    np.testing.assert_allclose(exact_frequencies((), 3, intact_exact), intact_exact, rtol=1e-12)
    shift_exact = damaged_exact / intact_exact - 1
    results = {}
    for n in (60, 16):
        shift_fe = beam(n).omega[:3] / beam(n, ()).omega[:3] - 1
        results[n] = np.abs(shift_fe / shift_exact - 1)
        print(f"\n[damage] frequency shifts, exact {np.array2string(shift_exact, precision=5)}, "
              f"{n} el. relative error {np.array2string(results[n], precision=5)}")  # fmt: skip
    assert np.all(shift_exact < 0) and shift_exact[0] == pytest.approx(-0.01184, abs=1e-5)
    assert np.all(results[60] < 1e-4)
    assert np.all(results[16] < 0.1)


def test_replacing_intact_EI_keeps_the_damage():
    b = beam(6).config
    doubled = dataclasses.replace(b, EI_intact=(2 * EI0,) * 6)
    np.testing.assert_allclose(np.asarray(doubled.EI), 2 * np.asarray(b.EI), rtol=1e-15)


@settings(max_examples=100, deadline=None)
@given(
    zones=st.lists(
        st.tuples(st.floats(0, 30), st.floats(0, 30), st.floats(0, 0.99)).filter(
            lambda z: z[0] != z[1]
        ),
        max_size=4,
    ),
    n_elements=st.integers(1, 40),
)
def test_any_valid_damage_round_trips_and_keeps_EI_positive(zones, n_elements):
    table = [{"x_start": min(a, b), "x_end": max(a, b), "reduction": r} for a, b, r in zones]
    text = model_to_toml(load_model("paper2021", [f"bridge.n_elements={n_elements}"]))
    model = parse_model(text.replace("damping_ratio = 0.02", "damping_ratio = 0.02\ndamage = []"))
    model = dataclasses.replace(
        model, bridge=dataclasses.replace(model.bridge, damage=tuple(
            DamageZone(**z) for z in table)))  # fmt: skip
    assert parse_model(model_to_toml(model), model.source) == model
    EI = np.asarray(model.bridge.EI)
    factor = np.prod([1 - z["reduction"] for z in table]) if table else 1.0
    # Bounded by the most compounded zone product and by intact; exact where no zone touches.
    assert np.all(EI > 0) and np.all(EI <= EI0 * (1 + 1e-15))
    assert np.all(EI >= EI0 * factor * (1 - 1e-12))
    h = L / n_elements
    touched = [any(z["x_start"] < (j + 1) * h and z["x_end"] > j * h for z in table)
               for j in range(n_elements)]  # fmt: skip
    assert np.all(EI[~np.array(touched, dtype=bool)] == EI0)
