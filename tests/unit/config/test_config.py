"""Tests of vbi_bayes.config: the preset, overrides, round trip and one-line errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from vbi_bayes import config
from vbi_bayes.config import (
    BRIDGE_KEYS,
    VALID_SECTIONS,
    VEHICLE_KEYS,
    VEHICLE_TYPES,
    BridgeConfig,
    EngineConfig,
    HalfCarConfig,
    MeasurementConfig,
    Model,
    MovingForceConfig,
    QuarterCarConfig,
    RoadConfig,
    ScenarioConfig,
    SprungMassConfig,
    apply_overrides,
    load_model,
    model_to_dict,
    model_to_toml,
    parse_model,
)
from vbi_bayes.errors import ConfigError

COMMON = """
[scenario]
speed = 10
x0 = -20.0
duration = 1.0
dt = 0.01
coupling = "iterative"
tolerance = 1e-8
max_iterations = 20

[bridge]
length = 30.0
n_elements = 3
EI = [1e11, 2e11, 3e11]
rhoA = 3000
damping_ratio = 0.0

[road]
class = "smooth"
seed = 1

[engine]
amplitude = 0.0
frequency = 25.0

[measurement]
noise_percent = 0.01
noise_kind = "gaussian"
seed = 3
"""

VEHICLES = {
    "half_car": """type = "half_car"
m_s = 9e3
I_s = 2e4
m_u1 = 500
m_u2 = 500
c_s1 = 2e3
c_s2 = 2e3
k_s1 = 4.5e3
k_s2 = 4.5e3
k_u1 = 6e4
k_u2 = 6e4
d1 = 1.5
d2 = 1.5
d3 = -0.5""",
    "quarter_car": 'type = "quarter_car"\nm_s = 4500\nm_u = 500\nc_s = 0\nk_s = 4.5e3\nk_u = 6e4',
    "sprung_mass": 'type = "sprung_mass"\nm = 1000.0\nk = 1e5\nc = 100',
    "moving_force": 'type = "moving_force"\nP = 9.81e4',
}


def toml_with(vehicle: str) -> str:
    """A complete model file with the given [vehicle] body."""
    return COMMON + "\n[vehicle]\n" + vehicle + "\n"


@pytest.fixture(scope="module")
def paper() -> Model:
    return load_model("paper2021")


def test_preset_has_the_paper_values(paper: Model) -> None:
    s = paper.scenario
    assert (s.speed, s.x0, s.duration, s.dt) == (10.0, -20.0, 8.0, 0.001)
    assert (s.coupling, s.tolerance, s.max_iterations) == ("monolithic", 1e-10, 50)
    assert s.n_steps == 8000
    assert s.time.shape == (8000,)
    assert s.time[0] == 0.0 and s.time[-1] == pytest.approx(7.999)

    v = paper.vehicle
    assert isinstance(v, HalfCarConfig) and v.type == "half_car"
    assert (v.m_s, v.m_u1, v.m_u2) == (9.0e3, 5.0e2, 5.0e2)
    assert (v.c_s1, v.c_s2, v.k_s1, v.k_s2) == (2.0e3, 2.0e3, 4.5e3, 4.5e3)
    assert (v.k_u1, v.k_u2) == (6.0e4, 6.0e4)
    assert v.d1 + v.d2 == 3.0  # wheelbase l of Table I
    assert v.I_s == v.m_s * v.d1 * v.d2  # the stated assumption
    assert v.d3 == 1.0

    b = paper.bridge
    assert (b.length, b.n_elements, b.damping_ratio) == (30.0, 6, 0.02)
    assert b.EI == (1.56e11,) * 6 and b.rhoA == (3000.0,) * 6
    assert b.element_length == 5.0

    assert paper.road == RoadConfig("A", 2021, 0.01, 2.0, 1000, 5.0)
    assert paper.engine == EngineConfig(1000.0, 30.0, 0.0)
    assert paper.measurement == MeasurementConfig(0.0, "uniform", 7)
    assert paper.inference == {}
    assert paper.source == str(config.PRESET_DIR / "paper2021.toml")


def test_preset_marks_every_assumption() -> None:
    text = (config.PRESET_DIR / "paper2021.toml").read_text()
    for key in ("dt =", "I_s =", "d1 =", "d2 =", "d3 =", "damping_ratio =", "class =", "seed ="):
        lines = [line for line in text.splitlines() if line.startswith(key)]
        assert lines and all("ASSUMPTION" in line for line in lines), key


def test_load_by_path_equals_preset(paper: Model) -> None:
    path = config.PRESET_DIR / "paper2021.toml"
    assert load_model(path) == paper
    assert load_model(str(path)) == paper


def test_types_are_python_numbers(paper: Model) -> None:
    model = parse_model(toml_with(VEHICLES["quarter_car"]))
    assert type(model.scenario.speed) is float  # int 10 in the file
    assert type(model.bridge.rhoA[0]) is float
    assert type(model.bridge.n_elements) is int
    assert type(paper.road.seed) is int


def test_per_element_expansion_and_lists() -> None:
    model = parse_model(toml_with(VEHICLES["quarter_car"]))
    assert model.bridge.EI == (1e11, 2e11, 3e11)
    assert model.bridge.rhoA == (3000.0, 3000.0, 3000.0)
    assert model.bridge.element_length == 10.0


def test_defaults_of_optional_keys() -> None:
    model = parse_model(toml_with(VEHICLES["moving_force"]))
    assert model.road == RoadConfig("smooth", 1)
    assert (model.road.n_min, model.road.n_max, model.road.n_harmonics) == (0.01, 2.0, 1000)
    assert model.road.taper_length == 5.0
    assert model.engine.phase == 0.0


@pytest.mark.parametrize("kind", sorted(VEHICLES))
def test_each_vehicle_type_parses(kind: str) -> None:
    model = parse_model(toml_with(VEHICLES[kind]))
    assert model.vehicle.type == kind
    assert isinstance(model.vehicle, config.VEHICLE_CLASSES[kind])
    assert model.source == "<string>"


def test_vehicle_values() -> None:
    assert parse_model(toml_with(VEHICLES["quarter_car"])).vehicle == QuarterCarConfig(
        4500.0, 500.0, 0.0, 4500.0, 6e4
    )
    assert parse_model(toml_with(VEHICLES["sprung_mass"])).vehicle == SprungMassConfig(
        1000.0, 1e5, 100.0
    )
    assert parse_model(toml_with(VEHICLES["moving_force"])).vehicle == MovingForceConfig(9.81e4)
    assert parse_model(toml_with(VEHICLES["half_car"])).vehicle.d3 == -0.5


def test_overrides(paper: Model) -> None:
    model = load_model(
        "paper2021",
        ["road.class=B", "bridge.EI=[1e11,2e11,3e11,4e11,5e11,6e11]", "scenario.speed=12.5"],
    )
    assert model.road.road_class == "B"
    assert model.bridge.EI == (1e11, 2e11, 3e11, 4e11, 5e11, 6e11)
    assert model.scenario.speed == 12.5
    assert model.bridge.rhoA == paper.bridge.rhoA
    restored = dataclasses.replace(
        model, road=paper.road, bridge=paper.bridge, scenario=paper.scenario
    )
    assert restored == paper


def test_support_springs_default_to_pins_and_round_trip(paper: Model) -> None:
    assert (paper.bridge.k_rot1, paper.bridge.k_rot2) == (0.0, 0.0)
    assert "k_rot1" not in model_to_toml(paper)  # a simply supported model writes what it did
    model = load_model("paper2021", ["bridge.k_rot1=1e9", "bridge.k_rot2=2e9"])
    assert (model.bridge.k_rot1, model.bridge.k_rot2) == (1e9, 2e9)
    assert parse_model(model_to_toml(model)).bridge == model.bridge
    assert dataclasses.replace(model.bridge, k_rot1=0.0, k_rot2=0.0) == paper.bridge


def test_override_values_are_toml_or_bare_strings() -> None:
    raw = {"road": {"class": "A"}, "scenario": {"speed": 1.0}}
    out = apply_overrides(
        raw,
        [
            "road.class = smooth",
            "scenario.speed=7",
            "scenario.coupling='iterative'",
            "inference.prior.EI=[1, 2]",
        ],
    )
    assert out["road"]["class"] == "smooth"
    assert out["scenario"]["speed"] == 7 and type(out["scenario"]["speed"]) is int
    assert out["scenario"]["coupling"] == "iterative"
    assert out["inference"] == {"prior": {"EI": [1, 2]}}
    assert raw == {"road": {"class": "A"}, "scenario": {"speed": 1.0}}  # input untouched


def test_overrides_change_vehicle_type() -> None:
    with pytest.raises(ConfigError, match=r"\[vehicle\] unknown key 'm_s'.*moving_force"):
        load_model("paper2021", ["vehicle.type=moving_force", "vehicle.P=1e5"])
    raw = model_to_dict(parse_model(toml_with(VEHICLES["half_car"])))
    raw["vehicle"] = {"type": "moving_force"}
    model = parse_model(apply_overrides(raw, ["vehicle.P=1e5"]))
    assert model.vehicle == MovingForceConfig(1e5)


def test_round_trip_through_toml(paper: Model) -> None:
    variants = [
        paper,
        load_model("paper2021", ["bridge.EI=[1.1e11,1.2e11,1.3e11,1.4e11,1.5e11,0.1]"]),
        load_model("paper2021", ['inference.sampler.name="emcee"', "inference.n_walkers=32"]),
        *(parse_model(toml_with(v)) for v in VEHICLES.values()),
    ]
    for model in variants:
        text = model_to_toml(model)
        back = parse_model(text, source="copy.toml")
        assert back.source == "copy.toml"
        assert dataclasses.replace(back, source=model.source) == model
        assert model_to_dict(back) == model_to_dict(model)


def test_round_trip_is_exact_for_awkward_floats() -> None:
    value = 0.1 + 0.2  # 0.30000000000000004
    model = load_model("paper2021", [f"scenario.x0={value!r}", "engine.phase=-1e-300"])
    back = parse_model(model_to_toml(model))
    assert back.scenario.x0 == value and back.engine.phase == -1e-300


def test_model_to_dict_shape(paper: Model) -> None:
    data = model_to_dict(paper)
    assert tuple(data) == VALID_SECTIONS[:-1]  # no [inference] when it is empty
    assert data["road"]["class"] == "A" and "road_class" not in data["road"]
    assert data["vehicle"]["type"] == "half_car"
    assert tuple(data["vehicle"])[1:] == VEHICLE_KEYS["half_car"]
    # "damage" and the support springs k_rot1, k_rot2 are written when there are some
    assert tuple(data["bridge"]) == BRIDGE_KEYS[:-3]
    assert data["bridge"]["EI"] == [1.56e11] * 6
    assert parse_model(data) == dataclasses.replace(paper, source="<string>")


def test_public_key_tuples() -> None:
    assert VEHICLE_TYPES == ("half_car", "quarter_car", "sprung_mass", "moving_force")
    assert config.ROAD_KEYS[0] == "class"
    assert VALID_SECTIONS[-1] == "inference"
    for cls, rules in config._RULES.items():  # the rule table matches the dataclasses
        assert tuple(rules) == tuple(f.name for f in dataclasses.fields(cls)), cls


def test_scenario_time_grid() -> None:
    s = ScenarioConfig(10.0, 0.0, 0.05, 0.01, "iterative", 1e-6, 5)
    assert s.n_steps == 5
    np.testing.assert_allclose(s.time, [0.0, 0.01, 0.02, 0.03, 0.04])
    assert BridgeConfig(30.0, 6, (1.0,) * 6, (1.0,) * 6, 0.0).element_length == 5.0


# Each bad input: overrides on the preset, and fragments that the message must contain.
BAD_OVERRIDES = {
    "misspelled key": (["vehicle.m_ss=9000"], ["[vehicle]", "'m_ss'", "did you mean 'm_s'?"]),
    "missing section via bad name": (["roads.class=B"], ["[roads]", "did you mean 'road'?"]),
    "wrong type": (['scenario.speed="fast"'], ["[scenario] speed:", "must be a number"]),
    "bool is no number": (["bridge.length=true"], ["[bridge] length:", "boolean"]),
    "float for int": (["bridge.n_elements=6.5"], ["[bridge] n_elements:", "integer"]),
    "negative mass": (["vehicle.m_s=-1"], ["[vehicle] m_s:", "> 0"]),
    "zero stiffness": (["vehicle.k_u2=0"], ["[vehicle] k_u2:", "> 0"]),
    "negative damping": (["vehicle.c_s1=-1.0"], ["[vehicle] c_s1:", ">= 0"]),
    "zero dt": (["scenario.dt=0"], ["[scenario] dt:", "> 0"]),
    "zero speed": (["scenario.speed=0.0"], ["[scenario] speed:", "> 0"]),
    "NaN": (["bridge.rhoA=nan"], ["[bridge] rhoA:", "finite"]),
    "inf": (["vehicle.d3=inf"], ["[vehicle] d3:", "finite"]),
    "wrong EI length": (["bridge.EI=[1e11,2e11]"], ["[bridge] EI:", "6", "got a list of 2"]),
    "bad EI entry": (["bridge.EI=[1e11,1e11,1e11,0,1e11,1e11]"], ["[bridge] EI[3]:", "> 0"]),
    "EI entry string": (['bridge.EI=[1,2,3,4,5,"x"]'], ["[bridge] EI[5]:", "number"]),
    "bad vehicle type": (
        ["vehicle.type=truck"],
        ["[vehicle] type:", "'truck'", "half_car, quarter_car, sprung_mass, moving_force"],
    ),
    "bad coupling": (["scenario.coupling=implicit"], ["[scenario] coupling:", "'monolithic'"]),
    "bad road class": (["road.class=Z"], ["[road] class:", "'smooth'"]),
    "bad noise kind": (["measurement.noise_kind=normal"], ["[measurement] noise_kind:"]),
    "duration below dt": (["scenario.duration=0.0005"], ["[scenario] duration:", "dt"]),
    "damping ratio 1": (["bridge.damping_ratio=1.0"], ["[bridge] damping_ratio:", "< 1"]),
    "negative spring": (["bridge.k_rot2=-1e9"], ["[bridge] k_rot2:", ">= 0"]),
    "no iterations": (["scenario.max_iterations=0"], ["[scenario] max_iterations:", ">= 1"]),
    "zero frequency": (["engine.frequency=0"], ["[engine] frequency:", "> 0"]),
    "band reversed": (["road.n_max=0.005"], ["[road] n_max:", "n_min"]),
    "negative seed": (["road.seed=-1"], ["[road] seed:", ">= 0"]),
    "section not a table": (["vehicle.m_s.x=1"], ["vehicle.m_s", "not a table"]),
}


@pytest.mark.parametrize("name", sorted(BAD_OVERRIDES))
def test_bad_values_raise_one_line(name: str) -> None:
    overrides, fragments = BAD_OVERRIDES[name]
    with pytest.raises(ConfigError) as info:
        load_model("paper2021", overrides)
    message = str(info.value)
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message, (fragment, message)
    if "override" not in message:  # the flag is blamed, then the file it was applied to
        preset = config.PRESET_DIR / "paper2021.toml"
        assert message.startswith(f"--set {overrides[-1]} (applied to {preset}): ["), message


def test_override_errors_blame_the_culprit_not_the_file(tmp_path) -> None:
    """Only the override that set the bad key is named; a bad file alone is blamed itself."""
    bad = tmp_path / "bad.toml"
    bad.write_text(model_to_toml(load_model("paper2021")).replace("m_s = 9000.0", "m_s = -1.0"))
    with pytest.raises(ConfigError, match=r"^.*bad\.toml: \[vehicle\] m_s: must be > 0"):
        load_model(bad, ["road.class=B"])
    with pytest.raises(ConfigError, match=r"^--set scenario\.dt=8 \(applied to .*\[scenario\] "
                       r"duration: must be >= 2 dt"):  # fmt: skip
        load_model("paper2021", ["road.class=B", "scenario.dt=8"])


def _drop(section: str, key: str | None = None) -> dict:
    """A valid half-car model as a dict, minus one section or one key."""
    raw = model_to_dict(parse_model(toml_with(VEHICLES["half_car"])))
    if key is None:
        del raw[section]
    else:
        del raw[section][key]
    return raw


BAD_TEXT = {
    "missing key": (_drop("vehicle", "k_s1"), ["<string>: [vehicle] k_s1: missing required key"]),
    "missing dt": (_drop("scenario", "dt"), ["[scenario] dt: missing required key"]),
    "missing section": (_drop("engine"), ["<string>: [engine] missing section"]),
    "missing vehicle type": (_drop("vehicle", "type"), ["[vehicle] type: missing", "half_car"]),
    "unknown section": (toml_with(VEHICLES["sprung_mass"]) + "[extra]\n", ["[extra] unknown"]),
    "unknown road key": (
        toml_with(VEHICLES["moving_force"]).replace("seed = 1", "seed = 1\nroad_class = 'A'"),
        ["[road] unknown key 'road_class'", "valid keys for [road]: class, seed"],
    ),
    "section not a table": (
        {**_drop("scenario"), "scenario": 1},
        ["<string>: [scenario] must be a table, got integer 1"],
    ),
    "syntax error": ("[scenario\nspeed = 1", ["<string>: TOML syntax error"]),
    "inference not a table": (
        "inference = 3\n" + toml_with(VEHICLES["moving_force"]),
        ["[inference] must be a table"],
    ),
}


@pytest.mark.parametrize("name", sorted(BAD_TEXT))
def test_bad_files_raise_one_line(name: str) -> None:
    text, fragments = BAD_TEXT[name]
    with pytest.raises(ConfigError) as info:
        parse_model(text)
    message = str(info.value)
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message, (fragment, message)


@pytest.mark.parametrize("bad", ["road", "road.class", ".class=B", "road.=B", "=B", "roadclass=B"])
def test_malformed_override(bad: str) -> None:
    with pytest.raises(ConfigError, match="malformed") as info:
        apply_overrides({}, [bad])
    assert repr(bad) in str(info.value)


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    missing = tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match=r"nope\.toml: model file not found"):
        load_model(missing)
    with pytest.raises(ConfigError, match="cannot read model file"):
        load_model(tmp_path)  # a directory
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario]\nspeed = = 1\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: TOML syntax error"):
        load_model(bad)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match=r"binary\.toml: model file is not UTF-8"):
        load_model(binary)
    with pytest.raises(ConfigError, match="unknown preset.*paper2021"):
        load_model("paper2020")


def test_file_errors_name_the_file(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(toml_with(VEHICLES["sprung_mass"]).replace("k = 1e5", "k = -1e5"))
    with pytest.raises(ConfigError) as info:
        load_model(path)
    assert str(info.value) == f"{path}: [vehicle] k: must be > 0, got -100000.0"


def test_configs_are_frozen(paper: Model) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        paper.scenario.dt = 0.1  # type: ignore[misc]
