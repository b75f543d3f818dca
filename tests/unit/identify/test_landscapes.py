"""The paper's findings (docs/model.md section 11) on our own simulated data, and the scan tools.

Data: the paper2021 scenario, noise-free and with 0.01 % uniform noise (seed 7). The
measured numbers are quoted next to each assertion.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.identify.scan import (
    find_local_minima,
    read_scan,
    scan_1d,
    scan_2d,
    scan_minima,
    true_multipliers,
    write_scan,
)
from vbi_bayes.reporting.scan_plots import plot_scan

#: Local minima of J(rhoA) over 0.5..3 (grid step 0.01) on the noise-free paper data.
RHOA_MINIMA = [0.56, 0.62, 0.76, 1.0, 1.16, 1.34, 1.65, 2.01, 2.35]


@pytest.fixture(scope="module")
def data(sim, model):
    return {
        "clean": sim.to_dataset(),
        "noisy": sim.to_dataset(dataclasses.replace(model.measurement, noise_percent=0.01, seed=7)),
    }


def problem(ds, model, names, **kw):
    return InverseProblem(Measurement.from_dataset(ds, list(ds["channel"].values)), model, names,
                          **kw)  # fmt: skip


EI_GRID = np.round(np.linspace(0.5, 1.5, 101), 12)


# --------------------------------------------------------------------------- J(EI_1)


@pytest.mark.parametrize("which", ["clean", "noisy"])
def test_J_of_EI1_is_convex(data, model, which):
    s = scan_1d(problem(data[which], model, ["EI_1"]), "EI_1", EI_GRID, data=data[which])
    J = s["J"].values
    second = J[2:] - 2 * J[1:-1] + J[:-2]
    # measured: min second difference / max J = 6e-7 (clean), 3e-6 (noisy): no negative one
    assert np.all(second >= 0)
    assert s.attrs["truth_EI_1"] == 1.0


def test_J_of_EI1_has_its_minimum_at_the_truth_without_noise(data, model):
    s = scan_1d(problem(data["clean"], model, ["EI_1"]), "EI_1", EI_GRID, data=data["clean"])
    assert s.attrs["minimum_EI_1"] == pytest.approx(1.0)
    assert s.attrs["minimum_J"] < 1e-25  # measured 6.7e-30
    minima, best = scan_minima(s)
    assert [m["EI_1"] for m in minima] == pytest.approx([1.0])  # one minimum: convex


def test_noise_moves_the_EI1_minimum_up_by_half(data, model):
    """0.01 % noise (seed 7): the minimum of J(EI_1) runs from 1.0 to the edge of 0.5..1.5;
    over a wider range it lies at 1.50. The drift of the twice-integrated noise dominates J
    (J(1) / J(1.5) - 1 = 1 %). Other seeds give 0.88, 1.11, 1.11, 1.16 (seeds 1-4)."""
    p = problem(data["noisy"], model, ["EI_1"])
    s = scan_1d(p, "EI_1", EI_GRID, data=data["noisy"])
    assert s.attrs["minimum_EI_1"] == pytest.approx(1.5)
    wide = scan_1d(p, "EI_1", np.linspace(0.5, 3.0, 251))
    minima, best = scan_minima(wide)
    assert best["EI_1"] == pytest.approx(1.5, abs=0.02)
    assert [m["EI_1"] for m in minima] == pytest.approx([best["EI_1"]])
    J = s["J"].values
    assert 0.005 < J[50] / J[-1] - 1 < 0.02  # measured 0.0098: a shallow landscape


def test_J_of_EI_all_elements_moves_less_with_noise(data, model):
    """One multiplier on every element is better determined than EI_1 alone (measured
    minimum 1.02 with noise, seed 7)."""
    s = scan_1d(problem(data["noisy"], model, ["EI"]), "EI", EI_GRID)
    assert abs(s.attrs["minimum_EI"] - 1.0) <= 0.03
    assert s.attrs["minimum_EI"] > 1.0


# --------------------------------------------------------------------------- J(rhoA)


@pytest.mark.parametrize("which", ["clean", "noisy"])
def test_J_of_rhoA_near_the_truth_is_a_parabola_with_minimum_at_1(data, model, which):
    grid = np.round(np.linspace(0.98, 1.02, 41), 12)
    s = scan_1d(problem(data[which], model, ["rhoA"]), "rhoA", grid)
    J = s["J"].values
    # measured minimum: 1.000 (clean), 0.99975 by a fit (noisy), on this 0.001 grid 1.000
    assert s.attrs["minimum_rhoA"] == pytest.approx(1.0, abs=1e-3)
    c = np.polyfit(grid - 1.0, J, 2)
    resid = np.abs(np.polyval(c, grid - 1.0) - J).max() / np.ptp(J)
    assert c[0] > 0
    assert resid < 0.05  # measured: 0.025 (clean), 0.03 (noisy)
    assert 1.0 - c[1] / (2 * c[0]) == pytest.approx(1.0, abs=2e-3)


def test_J_of_rhoA_is_multimodal_over_a_wider_range(data, model):
    grid = np.round(np.linspace(0.5, 3.0, 251), 12)
    for which in ("clean", "noisy"):
        s = scan_1d(problem(data[which], model, ["rhoA"]), "rhoA", grid, data=data[which])
        minima, best = scan_minima(s)
        assert best["rhoA"] == pytest.approx(1.0)
        found = [m["rhoA"] for m in minima]
        # measured (clean): RHOA_MINIMA; with noise the same within one grid step
        assert len(found) == len(RHOA_MINIMA)
        np.testing.assert_allclose(found, RHOA_MINIMA, atol=0.011)
        # Within the paper's 1..2 range already: 1.16, 1.34, 1.65 besides the truth.
        assert sum(1.05 < f < 2.0 for f in found) == 3


# --------------------------------------------------------------------------- the finder


def test_local_minima_1d_synthetic():
    x = np.linspace(0, 4 * np.pi, 401)
    y = np.cos(x) + 0.01 * x  # minima near pi and 3 pi
    got = find_local_minima(y)
    assert [x[i] for (i,) in got] == pytest.approx([np.pi, 3 * np.pi], abs=0.05)
    assert find_local_minima(np.array([3.0, 2.0, 1.0])) == []  # a minimum on the edge
    assert find_local_minima(np.array([1.0, 1.0, 1.0])) == []  # a plateau is not strict
    assert find_local_minima(np.array([1.0, 0.0])) == []  # too short
    assert find_local_minima(np.array([np.inf, 1.0, np.nan, 2.0, 3.0])) == [(1,), (3,)]
    assert find_local_minima(np.array([2.0, np.inf, 2.0])) == []


def test_local_minima_2d_synthetic():
    x, y = np.meshgrid(np.linspace(-2, 2, 81), np.linspace(-2, 2, 61), indexing="ij")
    f = (x**2 - 1) ** 2 + (y - 0.52) ** 2 + 0.1 * x  # minima near (-1, 0.52) and (1, 0.52)
    got = find_local_minima(f)
    assert len(got) == 2
    pts = sorted((x[i, j], y[i, j]) for i, j in got)
    np.testing.assert_allclose(pts, [(-1.0, 0.52), (1.0, 0.52)], atol=0.06)
    # The diagonal neighbours count: a saddle-like valley along the diagonal is no minimum.
    g = np.array([[3.0, 3, 3], [3, 1, 3], [3, 3, 0.5]])
    assert find_local_minima(g) == []
    g[2, 2] = 1.5
    assert find_local_minima(g) == [(1, 1)]


# --------------------------------------------------------------------------- scan tools


def test_scan_2d_attributes_file_and_plot(data, model, tmp_path):
    p = problem(data["clean"], model, ["EI_1", "rhoA", "EI_2"])
    g1 = np.round(np.linspace(0.8, 1.2, 21), 12)
    g2 = np.round(np.linspace(0.9, 1.1, 11), 12)
    s = scan_2d(p, "EI_1", g1, 1, g2, base={"EI_2": 1.0}, data=data["clean"], batch_size=37)
    assert s["J"].dims == ("EI_1", "rhoA") and s["J"].shape == (21, 11)
    assert s.attrs["minimum_EI_1"] == pytest.approx(1.0)
    assert s.attrs["minimum_rhoA"] == pytest.approx(1.0)
    assert s.attrs["truth_EI_1"] == s.attrs["truth_rhoA"] == 1.0
    assert s.attrs["simulated"] == 1 and s.attrs["noise_percent"] == 0.0
    assert json.loads(s.attrs["free_parameters"]) == ["EI_1", "rhoA", "EI_2"]
    assert s.attrs["n_evaluations"] == 21 * 11
    # Batching does not change J: the same as one call.
    a, b = np.meshgrid(g1, g2, indexing="ij")
    theta = np.stack([a.ravel(), b.ravel(), np.ones(a.size)], axis=1)
    np.testing.assert_array_equal(s["J"].values.ravel(), p(theta))
    path = write_scan(s, tmp_path / "scan.nc")
    back = read_scan(path)
    np.testing.assert_array_equal(back["J"].values, s["J"].values)
    assert scan_minima(back) == scan_minima(s)
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary file left
    png = plot_scan(back, tmp_path / "scan.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    one = scan_1d(p, "rhoA", g2, base=[1.05, 1.0, 1.0])
    assert json.loads(one.attrs["base"])["EI_1"] == 1.05
    assert plot_scan(one, tmp_path / "one.png", log=True).stat().st_size > 10_000


def test_scan_errors(data, model, tmp_path):
    p = problem(data["clean"], model, ["EI_1", "rhoA"])
    with pytest.raises(ConfigError, match="free parameters: EI_1, rhoA"):
        scan_1d(p, "EI_2", [1.0, 1.1])
    with pytest.raises(ConfigError, match="index 5"):
        scan_1d(p, 5, [1.0])
    with pytest.raises(ConfigError, match="two different"):
        scan_2d(p, "rhoA", [1.0, 1.1], 1, [1.0, 1.1])
    with pytest.raises(ConfigError, match="monotonic"):
        scan_1d(p, "rhoA", [1.0, 1.2, 1.1])
    with pytest.raises(DataError, match="not found"):
        read_scan(tmp_path / "missing.nc")


def test_truth_is_the_ratio_of_true_to_nominal_values(data, model):
    """With a model file whose nominal EI differs from the simulated one, the truth moves."""
    EI = (1.2e11,) * 3 + (1.56e11,) * 3
    wrong = dataclasses.replace(model, bridge=dataclasses.replace(model.bridge, EI_intact=EI))
    truth = true_multipliers(data["clean"], wrong, ["EI", "EI_3", "EI_4", "rhoA", "k_s1"])
    assert "EI" not in truth  # the elements' ratios differ: no single truth
    assert truth["EI_3"] == pytest.approx(1.56 / 1.2)
    assert truth["EI_4"] == truth["rhoA"] == truth["k_s1"] == 1.0
    s = scan_1d(problem(data["clean"], wrong, ["EI_3"]), "EI_3", [1.0, 1.3], data=data["clean"])
    assert s.attrs["truth_EI_3"] == pytest.approx(1.3)
    measured = data["clean"].copy()
    measured.attrs = {k: v for k, v in measured.attrs.items() if k != "simulated"}
    assert true_multipliers(measured, model, ["EI"]) == {}
