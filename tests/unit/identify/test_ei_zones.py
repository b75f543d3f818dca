"""`[inference] EI_zones`: EI_1..EI_k as zone multipliers (identify.parameters.ei_zones),
checked against the per-element parameters they stand for, and the damage map by zone."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vbi_bayes.config import load_model
from vbi_bayes.config.model import DamageZone
from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.identify.parameters import (
    ParameterSpace,
    ei_zone_edges,
    ei_zones,
    nominal_value,
    valid_parameter_names,
)
from vbi_bayes.posterior.damage_map import summarize_damage
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.reporting import damage_report


def zoned(spec: str, *more: str):
    return load_model("paper2021", [f"inference.EI_zones={spec}", *more])


@pytest.mark.parametrize(
    ("spec", "zones", "edges"),
    [
        ("3", [0, 0, 1, 1, 2, 2], [0, 10, 20, 30]),
        ("1", [0] * 6, [0, 30]),
        ("[0, 10, 15, 30]", [0, 0, 1, 2, 2, 2], [0, 10, 15, 30]),
        ("[0.0, 5.0000000001, 30]", [0, 1, 1, 1, 1, 1], [0, 5, 30]),
    ],
)
def test_zones_from_a_count_or_edges(spec: str, zones: list[int], edges: list[float]) -> None:
    m = zoned(spec)
    np.testing.assert_array_equal(ei_zones(m), zones)
    np.testing.assert_allclose(ei_zone_edges(m), edges)
    assert ei_zones(load_model("paper2021")) is None


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("4", "do not split into 4 equal zones"),
        ("0", "do not split into 0"),
        ("[0, 7, 30]", "fall on nodes"),
        ("[5, 30]", "start at 0"),
        ("[0, 20]", "end at L"),
        ("[0, 15, 15, 30]", "increase strictly"),
        ("[0, 20, 10, 30]", "increase strictly"),
        ("true", "a number of equal zones or a list"),
        ('"3"', "a number of equal zones or a list"),
        ("[0]", "a number of equal zones or a list"),
    ],
)
def test_bad_zones_are_refused_naming_the_key(spec: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as err:
        ParameterSpace(zoned(spec), ["EI_1"])
    assert "[inference] EI_zones" in str(err.value) and "\n" not in str(err.value)


def test_zone_names_and_the_physical_EI() -> None:
    m = zoned("[0, 10, 15, 30]", "bridge.EI=[1e11, 2e11, 3e11, 3e11, 3e11, 4e11]")
    names = valid_parameter_names(m)
    assert "EI_3" in names and "EI_4" not in names and "rhoA_6" in names
    with pytest.raises(ConfigError, match="unknown free parameter 'EI_4'"):
        ParameterSpace(m, ["EI_4"])
    space = ParameterSpace(m, ["EI_1", "EI_3", "rhoA_2"])
    theta = np.array([[0.9, 0.8, 1.1], [1.0, 1.0, 1.0]])
    phys = space.physical(theta)
    np.testing.assert_allclose(phys.EI[0], [0.9e11, 1.8e11, 3e11, 2.4e11, 2.4e11, 3.2e11])
    np.testing.assert_allclose(phys.EI[1], m.bridge.EI)
    np.testing.assert_allclose(phys.rhoA[0], np.array(m.bridge.rhoA) * [1, 1.1, 1, 1, 1, 1])
    # A zone's nominal value is one number only where its elements share it.
    assert nominal_value(m, "EI_2") == 3e11
    assert nominal_value(m, "EI_1") is None and nominal_value(m, "EI_3") is None
    # Another model read by these zones (a dataset's own model, same mesh).
    plain = load_model("paper2021")
    assert nominal_value(plain, "EI_3", ei_zones(m)) == plain.bridge.EI[0]
    assert nominal_value(plain, "EI_3", np.zeros(5, int)) is None  # another mesh
    InferenceSettings.from_model(m)  # the key is a valid [inference] key


def test_zone_objective_equals_the_per_element_one(sim) -> None:
    """J of zone multipliers = J of the per-element multipliers they expand to (fast solver)."""
    ds = sim.to_dataset()
    meas = Measurement.from_dataset(ds, list(ds["channel"].values))
    per_element = InverseProblem(meas, load_model("paper2021"), [f"EI_{j}" for j in range(1, 7)])
    zones = InverseProblem(meas, zoned("[0, 10, 15, 30]"), ["EI_1", "EI_2", "EI_3"])
    theta = np.array([[1.0, 1.0, 1.0], [0.9, 1.05, 0.97], [1.2, 0.8, 1.01]])
    expanded = theta[:, [0, 0, 1, 2, 2, 2]]
    J_zones, J_el = zones.objective(theta), per_element.objective(expanded)
    np.testing.assert_allclose(J_zones, J_el, rtol=1e-12)
    assert J_zones[0] < 1e-6 * J_zones[1]  # the truth is the minimum, the others are not


def test_damage_map_by_zone() -> None:
    m = zoned("[0, 10, 15, 30]")
    zones = ei_zones(m)
    rng = np.random.default_rng(0)
    centre = {"EI_1": 1.0, "EI_2": 0.8, "EI_3": 1.0}
    draws = {n: c + 0.01 * rng.standard_normal(400) for n, c in centre.items()}
    dm = damage_report.damage_map(draws, m.bridge, 0.05, centre, zones)
    np.testing.assert_allclose(dm.x_start, [0, 10, 15])
    np.testing.assert_allclose(dm.x_end, [10, 15, 30])
    np.testing.assert_allclose(dm.truth, [0, 0.2, 0], atol=1e-15)
    h = np.column_stack([draws[n] for n in ("EI_1", "EI_2", "EI_3")])
    np.testing.assert_allclose(dm.summary.probability, summarize_damage(h).probability)
    assert dm.summary.probability[1] == 1.0 and dm.summary.probability[0] == 0.0
    table = damage_report.damage_table(dm)
    assert table.index.name == "zone" and list(table["x_end_m"]) == [10, 15, 30]
    # A zone whose elements carry different nominal damage has no single reference.
    damaged = dataclasses.replace(m.bridge, damage=(DamageZone(10.0, 12.5, 0.3),))
    with pytest.raises(DataError, match="zone 2 holds elements of different"):
        damage_report.damage_map(draws, damaged, 0.05, None, np.repeat([0, 1, 2], [2, 2, 2]))
