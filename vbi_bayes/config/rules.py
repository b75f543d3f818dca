"""Validation: the rule of every key, the checks of values and sections, and `parse_model`
(a mapping -> a validated `Model`, or one ConfigError line naming the culprit)."""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import numbers
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from vbi_bayes.config.model import (
    COUPLINGS,
    NOISE_KINDS,
    NOISE_STAGES,
    ROAD_CLASSES,
    BridgeConfig,
    DamageZone,
    EngineConfig,
    HalfCarConfig,
    MeasurementConfig,
    Model,
    MovingForceConfig,
    QuarterCarConfig,
    RoadConfig,
    ScenarioConfig,
    SprungMassConfig,
    VehicleConfig,
)
from vbi_bayes.errors import ConfigError

# --------------------------------------------------------------------------- key rules


@dataclass(frozen=True)
class _Rule:
    """How to validate one key: its kind, and bounds (open or closed) or choices."""

    kind: Literal["float", "int", "str", "floats", "zones", "pairs", "list", "numbers"]
    lo: float | None = None
    lo_open: bool = True
    hi: float | None = None
    hi_open: bool = True
    choices: tuple[str, ...] = ()


_FINITE = _Rule("float")
_POS = _Rule("float", lo=0.0)
_NONNEG = _Rule("float", lo=0.0, lo_open=False)
_POS_LIST = _Rule("floats", lo=0.0)
_COUNT = _Rule("int", lo=1, lo_open=False)
_SEED = _Rule("int", lo=0, lo_open=False)

_RULES: dict[type, dict[str, _Rule]] = {
    ScenarioConfig: {
        "speed": _POS,
        "x0": _FINITE,
        "duration": _POS,
        "dt": _POS,
        "coupling": _Rule("str", choices=COUPLINGS),
        "tolerance": _POS,
        "max_iterations": _COUNT,
        "acceleration": _FINITE,
        "profile": _Rule("pairs"),
        "direction": _Rule("int"),
        "record_start": _FINITE,
    },
    HalfCarConfig: {
        "m_s": _POS,
        "I_s": _POS,
        "m_u1": _POS,
        "m_u2": _POS,
        "c_s1": _NONNEG,
        "c_s2": _NONNEG,
        "k_s1": _POS,
        "k_s2": _POS,
        "k_u1": _POS,
        "k_u2": _POS,
        "d1": _POS,
        "d2": _POS,
        "d3": _FINITE,
        "c_u1": _NONNEG,
        "c_u2": _NONNEG,
    },
    QuarterCarConfig: {
        "m_s": _POS,
        "m_u": _POS,
        "c_s": _NONNEG,
        "k_s": _POS,
        "k_u": _POS,
        "c_u": _NONNEG,
    },
    SprungMassConfig: {"m": _POS, "k": _POS, "c": _NONNEG},
    MovingForceConfig: {"P": _POS},
    BridgeConfig: {
        "length": _POS,
        "n_elements": _COUNT,
        "EI_intact": _POS_LIST,
        "rhoA": _POS_LIST,
        "damping_ratio": _Rule("float", lo=0.0, lo_open=False, hi=1.0),
        "damage": _Rule("zones"),
        "k_rot1": _NONNEG,
        "k_rot2": _NONNEG,
    },
    RoadConfig: {
        "road_class": _Rule("str", choices=ROAD_CLASSES),
        "seed": _SEED,
        "n_min": _POS,
        "n_max": _POS,
        "n_harmonics": _COUNT,
        "taper_length": _NONNEG,
    },
    EngineConfig: {"amplitude": _NONNEG, "frequency": _POS, "phase": _FINITE},
    MeasurementConfig: {
        "noise_percent": _NONNEG,
        "noise_kind": _Rule("str", choices=NOISE_KINDS),
        "seed": _SEED,
        "channel_scales": _Rule("list", lo=0.0),
        "ar_phi": _Rule("float", lo=0.0, lo_open=False, hi=1.0),
        "noise_sd": _NONNEG,
        "noise_density": _Rule("numbers", lo=0.0, lo_open=False),
        "output_rate": _NONNEG,
        "offset": _Rule("numbers"),
        "drift": _Rule("numbers", lo=0.0, lo_open=False),
        "quantisation": _NONNEG,
        "noise_stage": _Rule("str", choices=NOISE_STAGES),
        **{f"gain_{c}": _POS for c in ("z_s1", "z_s2", "z_u1", "z_u2", "z_s", "z_u", "z")},
        "speed_scale": _POS,
        "delay_body": _NONNEG,  # a lead: the record lacks the body's first motion
    },
}

#: Dataclass field name -> TOML key, where they differ.
_TOML_NAME = {"road_class": "class", "EI_intact": "EI"}
_FIELD_NAME = {v: k for k, v in _TOML_NAME.items()}

_SECTION_CLASSES: dict[str, type] = {
    "scenario": ScenarioConfig,
    "bridge": BridgeConfig,
    "road": RoadConfig,
    "engine": EngineConfig,
    "measurement": MeasurementConfig,
}

#: Vehicle type name -> its config class.
VEHICLE_CLASSES: dict[str, type[VehicleConfig]] = {
    c.type: c for c in (HalfCarConfig, QuarterCarConfig, SprungMassConfig, MovingForceConfig)
}
VEHICLE_TYPES: tuple[str, ...] = tuple(VEHICLE_CLASSES)

REQUIRED_SECTIONS: tuple[str, ...] = (
    "scenario",
    "vehicle",
    "bridge",
    "road",
    "engine",
    "measurement",
)
VALID_SECTIONS: tuple[str, ...] = (*REQUIRED_SECTIONS, "inference")


def _toml_keys(cls: type) -> tuple[str, ...]:
    return tuple(_TOML_NAME.get(f.name, f.name) for f in dataclasses.fields(cls))


SCENARIO_KEYS = _toml_keys(ScenarioConfig)
BRIDGE_KEYS = _toml_keys(BridgeConfig)
ROAD_KEYS = _toml_keys(RoadConfig)
ENGINE_KEYS = _toml_keys(EngineConfig)
MEASUREMENT_KEYS = _toml_keys(MeasurementConfig)
#: Vehicle type -> its parameter keys (the section also holds the key ``type``).
VEHICLE_KEYS: dict[str, tuple[str, ...]] = {t: _toml_keys(c) for t, c in VEHICLE_CLASSES.items()}
#: Fixed-shape section -> its valid keys (vehicle: see VEHICLE_KEYS; inference: free-form).
SECTION_KEYS: dict[str, tuple[str, ...]] = {s: _toml_keys(c) for s, c in _SECTION_CLASSES.items()}

# --------------------------------------------------------------------------- validation


def _type_name(value: object) -> str:
    """The TOML name of a value's type, for error messages."""
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, numbers.Integral):
        return "integer"
    if isinstance(value, numbers.Real):
        return "float"
    if isinstance(value, str):
        return "string"
    if isinstance(value, Mapping):
        return "table"
    if isinstance(value, list | tuple):
        return "array"
    return type(value).__name__


def _suggest(word: str, options: Sequence[str]) -> str:
    """' (did you mean 'x'?)' for a close match, else ''."""
    close = [o for o in options if o.casefold() == word.casefold()]
    close = close or difflib.get_close_matches(word, options, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


@dataclass(frozen=True)
class _Where:
    """The source and section that error messages name."""

    source: str
    section: str

    def error(
        self, problem: str, key: str | None = None, culprits: Sequence[str] = ()
    ) -> ConfigError:
        """A ConfigError ``<source>: [section] key: problem``.

        The error carries ``section`` and ``keys`` (the key, or the ``culprits`` that a
        message about an unknown key or a rule between keys names), so that a caller can tell
        which override caused it.
        """
        where = f"[{self.section}] {key}: " if key is not None else f"[{self.section}] "
        exc = ConfigError(f"{self.source}: {where}{problem}")
        names = (key,) if key is not None else tuple(culprits)
        exc.section = self.section  # type: ignore[attr-defined]
        exc.keys = tuple(re.sub(r"\[\d+\].*$", "", k) for k in names)  # type: ignore[attr-defined]
        return exc


def _check_number(value: object, rule: _Rule, where: _Where, key: str) -> float | int:
    """Validate one number against a rule: type, finiteness, integrality, bounds."""
    integer = rule.kind == "int"
    want = "an integer" if integer else "a number"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise where.error(f"must be {want}, got {_type_name(value)} {value!r}", key)
    number: float | int
    if isinstance(value, numbers.Integral):
        number = int(value)
    elif not math.isfinite(value):
        raise where.error(f"must be finite, got {value!r}", key)
    elif integer and not float(value).is_integer():
        raise where.error(f"must be an integer, got {value!r}", key)
    else:
        number = int(value) if integer else float(value)
    if not integer:
        try:
            number = float(number)
        except OverflowError:
            raise where.error(f"must be finite, got {value!r}", key) from None
    if rule.lo is not None and (number <= rule.lo if rule.lo_open else number < rule.lo):
        raise where.error(
            f"must be {'>' if rule.lo_open else '>='} {rule.lo:g}, got {value!r}", key
        )
    if rule.hi is not None and (number >= rule.hi if rule.hi_open else number > rule.hi):
        raise where.error(
            f"must be {'<' if rule.hi_open else '<='} {rule.hi:g}, got {value!r}", key
        )
    return number


def _check_pairs(value: object, where: _Where, key: str) -> tuple[tuple[float, float], ...]:
    """A table of [a, b] number rows (e.g. time, position), as a tuple of pairs."""
    if not isinstance(value, list | tuple) or not all(
        isinstance(row, list | tuple) and len(row) == 2 for row in value
    ):
        raise where.error(f"must be a list of [time, position] pairs, got {value!r}", key)
    return tuple(
        tuple(float(_check_number(v, _FINITE, where, f"{key}[{i}]")) for v in row)
        for i, row in enumerate(value)
    )


def _check_value(value: object, rule: _Rule, where: _Where, key: str, n: int) -> Any:
    """Validate one key's value; ``n`` is the length a per-element list must have."""
    if rule.kind == "str":
        if not isinstance(value, str):
            raise where.error(f"must be a string, got {_type_name(value)} {value!r}", key)
        if value not in rule.choices:
            choices = ", ".join(repr(c) for c in rule.choices)
            raise where.error(
                f"must be one of {choices}, got {value!r}{_suggest(value, rule.choices)}", key
            )
        return value
    if rule.kind == "pairs":
        return _check_pairs(value, where, key)
    if rule.kind == "list":
        if not isinstance(value, list | tuple):
            raise where.error(f"must be a list of numbers, got {_type_name(value)} {value!r}", key)
        bound = dataclasses.replace(rule, kind="float")
        return tuple(
            float(_check_number(v, bound, where, f"{key}[{i}]")) for i, v in enumerate(value)
        )
    if rule.kind == "numbers":  # one number or one per channel (the simulator checks the count)
        bound = dataclasses.replace(rule, kind="float")
        if not isinstance(value, list | tuple):
            return (float(_check_number(value, bound, where, key)),)
        if not value:
            raise where.error("must be a number or a non-empty list of numbers, got []", key)
        return tuple(
            float(_check_number(v, bound, where, f"{key}[{i}]")) for i, v in enumerate(value)
        )
    if rule.kind == "zones":
        return _check_zones(value, where, key)
    if rule.kind == "floats":
        if not isinstance(value, list | tuple):
            return (float(_check_number(value, rule, where, key)),) * n
        if len(value) != n:
            raise where.error(
                f"expected a number or a list of {n} numbers (one per element, "
                f"n_elements = {n}), got a list of {len(value)}",
                key,
            )
        return tuple(
            float(_check_number(v, rule, where, f"{key}[{i}]")) for i, v in enumerate(value)
        )
    return _check_number(value, rule, where, key)


_ZONE_RULES = {
    "x_start": _FINITE,
    "x_end": _FINITE,
    "reduction": _Rule("float", lo=0.0, lo_open=False, hi=1.0),
}


def _check_zones(value: object, where: _Where, key: str) -> tuple[DamageZone, ...]:
    """``damage = [{x_start, x_end, reduction}, ...]``: each zone's keys, numbers and order
    (x_start < x_end); the span is checked with the other keys (`_check_damage_span`)."""
    if not isinstance(value, list | tuple):
        raise where.error(
            f"must be an array of tables {{x_start, x_end, reduction}}, "
            f"got {_type_name(value)} {value!r}",
            key,
        )
    zones = []
    for i, item in enumerate(value):
        name = f"{key}[{i}]"
        if not isinstance(item, Mapping):
            raise where.error(
                f"must be a table {{x_start, x_end, reduction}}, got {_type_name(item)} {item!r}",
                name,
            )
        for k in item:
            if k not in _ZONE_RULES:
                raise where.error(
                    f"unknown key{_suggest(str(k), tuple(_ZONE_RULES))}; "
                    f"valid keys: {', '.join(_ZONE_RULES)}",
                    f"{name}.{k}",
                )
        zone_values = {}
        for k, rule in _ZONE_RULES.items():
            if k not in item:
                raise where.error("missing required key", f"{name}.{k}")
            zone_values[k] = float(_check_number(item[k], rule, where, f"{name}.{k}"))
        if not zone_values["x_end"] > zone_values["x_start"]:
            raise where.error(
                f"must be > x_start ({zone_values['x_start']!r}), got {zone_values['x_end']!r}",
                f"{name}.x_end",
            )
        zones.append(DamageZone(**zone_values))
    return tuple(zones)


def _check_table(raw: object, where: _Where) -> Mapping[str, Any]:
    if not isinstance(raw, Mapping):
        raise where.error(f"must be a table, got {_type_name(raw)} {raw!r}")
    return raw


def _build(cls: type, table: Mapping[str, Any], where: _Where, vehicle_type: str = "") -> Any:
    """Validate a section's table against ``cls``'s rules and build the dataclass."""
    keys = _toml_keys(cls)
    extra = ("type",) if vehicle_type else ()
    for key in table:
        if key not in keys and key not in extra:
            label = vehicle_type or f"[{where.section}]"
            raise where.error(
                f"unknown key {key!r}{_suggest(str(key), keys)}; "
                f"valid keys for {label}: {', '.join((*extra, *keys))}",
                culprits=(str(key),),
            )
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        key = _TOML_NAME.get(f.name, f.name)
        if key not in table:
            if f.default is dataclasses.MISSING:
                raise where.error("missing required key", key)
            values[f.name] = f.default
            continue
        rule = _RULES[cls][f.name]
        values[f.name] = _check_value(table[key], rule, where, key, values.get("n_elements", 0))
    for check in _CROSS_CHECKS.get(cls, ()):
        check(values, where)
    return cls(**values)


def _check_duration(values: dict[str, Any], where: _Where) -> None:
    # Every measurement needs two samples (a time step); one is a dataset nothing can use.
    if round(values["duration"] / values["dt"]) < 2:
        raise where.error(
            f"duration: must be >= 2 dt ({2 * values['dt']!r}, two time steps), "
            f"got {values['duration']!r}",
            culprits=("duration", "dt"),
        )


def _check_band(values: dict[str, Any], where: _Where) -> None:
    if values["n_max"] <= values["n_min"]:
        raise where.error(
            f"n_max: must be > n_min ({values['n_min']!r}), got {values['n_max']!r}",
            culprits=("n_min", "n_max"),
        )


def _check_profile(values: dict[str, Any], where: _Where) -> None:
    # The front axle must move forwards over the whole record; the table must span it. Checked
    # on the table and the closed form, not on the time grid (which may be huge).
    rows = values["profile"]
    t_end = (round(values["duration"] / values["dt"]) - 1) * values["dt"]
    sign = values["direction"]
    if sign not in (1, -1):
        raise where.error(f"direction: 1 (towards +x) or -1 (towards -x), got {sign!r}",
                          "direction")  # fmt: skip
    if rows:
        if values["acceleration"] != 0.0:
            raise where.error(
                "give either acceleration or a profile table, not both",
                culprits=("acceleration", "profile"),
            )
        t = np.array([r[0] for r in rows])
        x = np.array([r[1] for r in rows])
        if t.size < 2 or np.any(np.diff(t) <= 0):
            raise where.error("profile: times must increase, at least two rows", "profile")
        if rows[0] != (0.0, values["x0"]):
            raise where.error(
                f"profile: the first row must be [0.0, x0] = [0.0, {values['x0']!r}], "
                f"got {list(rows[0])!r}",
                culprits=("profile", "x0"),
            )
        if t[-1] < t_end:
            raise where.error(
                f"profile: ends at t = {t[-1]!r} s, before the end of the record", "profile"
            )
        if np.any(sign * np.diff(x) <= 0):  # then the monotone cubic keeps the speed > 0
            k = int(np.argmax(sign * np.diff(x) <= 0)) + 1
            way = "increase" if sign > 0 else "decrease (direction = -1)"
            raise where.error(
                f"profile: positions must {way}: the vehicle moves forwards; row {k} "
                f"{list(rows[k])!r} after {list(rows[k - 1])!r}",
                "profile",
            )
        return
    v_end = values["speed"] + values["acceleration"] * t_end
    if v_end <= 0.0:
        t_stop = -values["speed"] / values["acceleration"]
        raise where.error(
            f"the vehicle stops at t = {t_stop:.6g} s, before the end of the record at "
            f"{t_end:.6g} s; the speed must stay > 0 (speed + acceleration t)",
            culprits=("acceleration",),
        )


def _check_damage_span(values: dict[str, Any], where: _Where) -> None:
    # A zone outside the beam would silently change nothing: say so instead.
    length = values["length"]
    for i, zone in enumerate(values["damage"]):
        for key, x in (("x_start", zone.x_start), ("x_end", zone.x_end)):
            if not 0.0 <= x <= length:
                raise where.error(
                    f"must lie on the span 0..length ({length!r} m), got {x!r}",
                    f"damage[{i}].{key}",
                )


def _check_sensor(values: dict[str, Any], where: _Where) -> None:
    # Two ways of stating the white noise: the paper's percent or the sensor's density.
    if values["noise_density"] and values["noise_percent"] > 0:
        raise where.error(
            f"give either noise_percent ({values['noise_percent']!r}) or noise_density "
            f"({list(values['noise_density'])!r}), not both (noise_percent = 0 with a density)",
            culprits=("noise_percent", "noise_density"),
        )


_CROSS_CHECKS: dict[type, tuple[Callable[[dict[str, Any], _Where], None], ...]] = {
    ScenarioConfig: (_check_duration, _check_profile),
    RoadConfig: (_check_band,),
    BridgeConfig: (_check_damage_span,),
    MeasurementConfig: (_check_sensor,),
}


def _build_vehicle(table: Mapping[str, Any], where: _Where) -> VehicleConfig:
    valid = ", ".join(VEHICLE_TYPES)
    if "type" not in table:
        raise where.error(f"missing required key; valid types: {valid}", "type")
    kind = table["type"]
    if not isinstance(kind, str):
        raise where.error(f"must be a string, got {_type_name(kind)} {kind!r}", "type")
    if kind not in VEHICLE_CLASSES:
        raise where.error(
            f"unknown vehicle type {kind!r}{_suggest(kind, VEHICLE_TYPES)}; valid types: {valid}",
            "type",
        )
    return _build(VEHICLE_CLASSES[kind], table, where, vehicle_type=kind)


#: Vehicle type -> its acceleration channels (`physics.vehicle` dof_names): the gains
#: ``[measurement] gain_<channel>`` it has.
VEHICLE_CHANNELS: dict[str, tuple[str, ...]] = {
    "half_car": ("z_s1", "z_s2", "z_u1", "z_u2"),
    "quarter_car": ("z_s", "z_u"),
    "sprung_mass": ("z",),
    "moving_force": (),
}
#: Every ``[measurement]`` gain key.
GAIN_KEYS: tuple[str, ...] = tuple(k for k in MEASUREMENT_KEYS if k.startswith("gain_"))


def _check_gains(measurement: MeasurementConfig, vehicle: VehicleConfig, where: _Where) -> None:
    # A gain of a channel this vehicle does not have would silently do nothing.
    own = {f"gain_{c}" for c in VEHICLE_CHANNELS[vehicle.type]}
    for key in GAIN_KEYS:
        if key not in own and getattr(measurement, key) != 1.0:
            raise where.error(
                f"the {vehicle.type} has no channel {key[5:]} (gains: "
                f"{', '.join(sorted(own)) or 'none'})",
                key,
            )


def parse_model(data: Mapping[str, Any] | str, source: str = "<string>") -> Model:
    """Validate a model given as a TOML-shaped mapping or as TOML text."""
    if isinstance(data, str):
        try:
            data = tomllib.loads(data)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{source}: TOML syntax error: {exc}") from None
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: a model must be a table, got {_type_name(data)}")
    for name in data:
        if name not in VALID_SECTIONS:
            raise _Where(source, str(name)).error(
                f"unknown section{_suggest(str(name), VALID_SECTIONS)}; "
                f"valid sections: {', '.join(VALID_SECTIONS)}"
            )
    for name in REQUIRED_SECTIONS:
        if name not in data:
            raise _Where(source, name).error(
                f"missing section (required: {', '.join(REQUIRED_SECTIONS)})"
            )
    parts: dict[str, Any] = {}
    for name in REQUIRED_SECTIONS:
        where = _Where(source, name)
        table = _check_table(data[name], where)
        if name == "vehicle":
            parts[name] = _build_vehicle(table, where)
        else:
            parts[name] = _build(_SECTION_CLASSES[name], table, where)
    _check_gains(parts["measurement"], parts["vehicle"], _Where(source, "measurement"))
    inference = _check_table(data.get("inference", {}), _Where(source, "inference"))
    return Model(**parts, inference=copy.deepcopy(dict(inference)), source=source)
