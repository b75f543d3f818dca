"""ISO 8608 road profiles against the closed-form variance of their PSD.

Reference: G_d(n) = G_d(n0) (n/n0)^-2, n0 = 0.1 cycle/m, G_d(n0) = 16e-6 m^3 x 4^(class index),
so the variance of the profile over the band [n_a, n_b] is
    integral G_d dn = G_d(n0) n0^2 (1/n_a - 1/n_b).
The harmonics sit at n_min + (j + 1/2) dn; with n_min = 0.01 and dn = 0.002 cycle/m they are
odd multiples of 0.001 cycle/m, so over a 1000 m window they are exactly orthogonal and the
sample variance equals the sum of the harmonic powers, which is a midpoint rule of the integral.
"""

from __future__ import annotations

import numpy as np
import pytest

from vbi_bayes.physics.road import N0, RoadProfile, iso8608_gd0

G0_A = 16e-6
X_START, TAPER = -20.0, 5.0
BAND = dict(n_min=0.01, n_max=2.01, n_harmonics=1000)  # dn = 0.002 cycle/m
WINDOW, DX = 1000.0, 0.05  # one common period of all harmonics, 20 samples per shortest wave


def psd_integral(gd0, n_a, n_b):
    return gd0 * N0**2 * (1.0 / n_a - 1.0 / n_b)


def sample(road_class="A", seed=11, **kw):
    road = RoadProfile.iso8608(road_class, seed, x_start=X_START, taper_length=TAPER, **(BAND | kw))
    n = int(round(WINDOW / DX))
    value, _ = road.evaluate_grid(X_START + TAPER, DX, n)
    return road, value


def test_class_gd0():
    assert iso8608_gd0("A") == pytest.approx(16e-6)
    assert iso8608_gd0("C") == pytest.approx(256e-6)
    assert iso8608_gd0("H") == pytest.approx(16e-6 * 4**7)


def test_sample_variance_matches_psd_integral():
    _, r = sample("A")
    exact = psd_integral(G0_A, BAND["n_min"], BAND["n_max"])
    err = np.mean(r**2) / exact - 1.0
    print(
        f"\n[road] class A variance {np.mean(r**2):.4e} m^2 vs PSD integral {exact:.4e}: {err:.1e}"
    )
    assert abs(np.mean(r)) < 1e-12
    # The midpoint rule underestimates the integral of the convex n^-2, mostly in the first bins.
    assert -5e-3 < err < 0


def test_band_powers_follow_the_n_minus_2_law():
    _, r = sample("B", seed=3)
    n = r.size
    power = 2.0 * np.abs(np.fft.rfft(r) / n) ** 2  # one-sided power per frequency bin
    f = np.fft.rfftfreq(n, DX)
    edges = [0.01, 0.02, 0.04, 0.08, 0.16, 0.32, 0.64, 1.28, 2.01]
    errors = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        band = (f >= a) & (f < b)
        errors.append(power[band].sum() / psd_integral(iso8608_gd0("B"), a, b) - 1.0)
    errors = np.array(errors)
    print(f"[road] octave-band power errors: {np.array2string(errors, precision=1)}")
    assert np.all(np.abs(errors) < 1e-2)
    assert np.all(np.abs(errors[1:]) < np.abs(errors[:-1]))  # the midpoint error shrinks as n^-2


def test_each_class_is_four_times_the_previous_in_power():
    profiles = [sample(c, seed=5)[1] for c in "ABCDEFGH"]
    for lo, hi in zip(profiles[:-1], profiles[1:], strict=True):
        np.testing.assert_allclose(hi, 2.0 * lo, rtol=1e-12, atol=1e-15)
        assert np.mean(hi**2) / np.mean(lo**2) == pytest.approx(4.0, rel=1e-12)


def test_taper_zero_before_start_and_smooth():
    road = RoadProfile.iso8608("C", 2, x_start=X_START, taper_length=TAPER, **BAND)
    untapered = RoadProfile.iso8608("C", 2, x_start=X_START, taper_length=0.0, **BAND)
    before = np.linspace(X_START - 30.0, X_START, 301)
    value, slope = road.evaluate(before)
    assert np.all(value == 0.0) and np.all(slope == 0.0)
    # Past the ramp the profile is the plain harmonic sum.
    after = np.linspace(X_START + TAPER, X_START + 100.0, 500)
    np.testing.assert_allclose(road(after), untapered(after), rtol=0, atol=1e-15)
    # Smooth: the analytic slope matches a finite difference of the value everywhere,
    # across the start and the end of the ramp included.
    h = 1e-5
    x = np.linspace(X_START - 1.0, X_START + TAPER + 1.0, 2001)
    fd = (road(x + h) - road(x - h)) / (2 * h)
    _, slope = road.evaluate(x)
    scale = np.max(np.abs(slope))
    assert np.max(np.abs(fd - slope)) < 1e-5 * scale
    # No jump in the slope at the start: the ramp starts with zero slope.
    assert abs(road.evaluate(np.array([X_START + 1e-4]))[1][0]) < 1e-3 * scale


def test_evaluate_grid_equals_evaluate():
    road = RoadProfile.iso8608("D", 9, x_start=X_START, taper_length=TAPER)  # default band
    x_first, dx, n = X_START - 3.0, 0.01, 10_000
    v_grid, s_grid = road.evaluate_grid(x_first, dx, n)
    v, s = road.evaluate(x_first + dx * np.arange(n))
    assert np.max(np.abs(v_grid - v)) < 1e-12 * np.max(np.abs(v))
    assert np.max(np.abs(s_grid - s)) < 1e-12 * np.max(np.abs(s))


def test_seeded_determinism_and_smooth_road():
    a, b, c = (RoadProfile.iso8608("A", s, x_start=0.0) for s in (4, 4, 5))
    x = np.linspace(0.0, 200.0, 1001)
    np.testing.assert_array_equal(a(x), b(x))
    assert np.max(np.abs(a(x) - c(x))) > 1e-3
    smooth = RoadProfile.iso8608("smooth", 4, x_start=0.0)
    assert np.all(smooth(x) == 0.0) and np.all(smooth.evaluate_grid(0.0, 0.1, 50)[0] == 0.0)
