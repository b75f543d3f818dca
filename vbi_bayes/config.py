"""Model files: the frozen configuration of one vehicle-bridge scenario.

A model file is TOML with the sections ``scenario``, ``vehicle``, ``bridge``, ``road``,
``engine``, ``measurement`` (required) and ``inference`` (optional, kept raw and validated by
the inference layer). SI units throughout (see ``docs/model.md``). Every problem in a file is
reported as one :class:`~vbi_bayes.errors.ConfigError` line of the form
``<source>: [section] key: problem``; validation stops at the first problem.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import json
import math
import numbers
import re
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np

from vbi_bayes.errors import ConfigError

__all__ = [
    "BRIDGE_KEYS",
    "COUPLINGS",
    "ENGINE_KEYS",
    "MEASUREMENT_KEYS",
    "NOISE_KINDS",
    "PRESET_DIR",
    "REQUIRED_SECTIONS",
    "ROAD_CLASSES",
    "ROAD_KEYS",
    "SCENARIO_KEYS",
    "SECTION_KEYS",
    "VALID_SECTIONS",
    "VEHICLE_CLASSES",
    "VEHICLE_KEYS",
    "VEHICLE_TYPES",
    "BridgeConfig",
    "DamageZone",
    "EngineConfig",
    "HalfCarConfig",
    "MeasurementConfig",
    "Model",
    "MovingForceConfig",
    "QuarterCarConfig",
    "RoadConfig",
    "ScenarioConfig",
    "SprungMassConfig",
    "VehicleConfig",
    "apply_overrides",
    "available_presets",
    "load_model",
    "model_to_dict",
    "model_to_toml",
    "parse_model",
    "parse_with_overrides",
]

#: Directory of the preset model files (``load_model("paper2021")``).
PRESET_DIR = Path(__file__).resolve().parents[1] / "models"

COUPLINGS: tuple[str, ...] = ("iterative", "monolithic")
NOISE_KINDS: tuple[str, ...] = ("uniform", "gaussian")
#: ISO 8608 road classes, plus "smooth" (no roughness).
ROAD_CLASSES: tuple[str, ...] = ("A", "B", "C", "D", "E", "F", "G", "H", "smooth")


# --------------------------------------------------------------------------- data model


@dataclass(frozen=True)
class ScenarioConfig:
    """Travel of the vehicle and the time integration settings."""

    speed: float  # m/s
    x0: float  # m, front axle position at t = 0
    duration: float  # s
    dt: float  # s
    coupling: str  # "iterative" | "monolithic"
    tolerance: float  # relative change of contact forces / static vehicle weight
    max_iterations: int
    # Speed profile (vbi_bayes.physics.kinematics): a constant acceleration (m/s^2) from
    # `speed` at t = 0, or a table of (time s, front axle position m) rows that replaces it.
    acceleration: float = 0.0
    profile: tuple[tuple[float, float], ...] = ()

    @property
    def constant_speed(self) -> bool:
        """True when the front axle is at x0 + speed t (no acceleration, no profile)."""
        return self.acceleration == 0.0 and not self.profile

    @property
    def n_steps(self) -> int:
        """Number of time steps: t_k = k dt, k = 0..n_steps-1."""
        return int(round(self.duration / self.dt))

    @property
    def time(self) -> np.ndarray:
        """The time grid t_k = k dt (s), length ``n_steps``."""
        return np.arange(self.n_steps) * self.dt


@dataclass(frozen=True)
class HalfCarConfig:
    """Four-DOF half-car (docs/model.md section 2)."""

    type: ClassVar[str] = "half_car"
    m_s: float  # kg, body mass
    I_s: float  # kg m^2, body pitch inertia
    m_u1: float  # kg, front unsprung mass
    m_u2: float  # kg, rear unsprung mass
    c_s1: float  # N s/m
    c_s2: float  # N s/m
    k_s1: float  # N/m
    k_s2: float  # N/m
    k_u1: float  # N/m, front tyre
    k_u2: float  # N/m, rear tyre
    d1: float  # m, centre of gravity to front axle
    d2: float  # m, centre of gravity to rear axle
    d3: float  # m, engine force ahead of the centre of gravity


@dataclass(frozen=True)
class QuarterCarConfig:
    """Two-DOF quarter-car: body and unsprung mass on one axle."""

    type: ClassVar[str] = "quarter_car"
    m_s: float  # kg
    m_u: float  # kg
    c_s: float  # N s/m
    k_s: float  # N/m
    k_u: float  # N/m


@dataclass(frozen=True)
class SprungMassConfig:
    """One-DOF sprung mass on a spring-damper in contact with the road."""

    type: ClassVar[str] = "sprung_mass"
    m: float  # kg
    k: float  # N/m
    c: float  # N s/m


@dataclass(frozen=True)
class MovingForceConfig:
    """A constant downward force moving over the bridge (no vehicle dynamics)."""

    type: ClassVar[str] = "moving_force"
    P: float  # N, downward


VehicleConfig = HalfCarConfig | QuarterCarConfig | SprungMassConfig | MovingForceConfig


@dataclass(frozen=True)
class DamageZone:
    """A loss of flexural rigidity: EI(x) is multiplied by (1 - reduction) on x_start..x_end."""

    x_start: float  # m
    x_end: float  # m
    reduction: float  # fraction of EI lost, 0 <= reduction < 1


@dataclass(frozen=True)
class BridgeConfig:
    """Simply supported Euler-Bernoulli beam, per-element EI and rhoA (docs/model.md section 4).

    ``EI_intact`` holds the file's key ``EI`` (per element, before damage); ``damage`` the
    zones of ``[bridge] damage``. Every consumer reads :attr:`EI`, the per-element EI of the
    beam with the damage applied (`vbi_bayes.physics.bridge.damage_factors`).
    """

    length: float  # m
    n_elements: int
    EI_intact: tuple[float, ...]  # N m^2, one per element (TOML key `EI`)
    rhoA: tuple[float, ...]  # kg/m, one per element
    damping_ratio: float  # Rayleigh damping ratio on modes 1 and 2
    damage: tuple[DamageZone, ...] = ()

    @property
    def element_length(self) -> float:
        """Element length h = L / n_elements (m)."""
        return self.length / self.n_elements

    @property
    def EI(self) -> tuple[float, ...]:
        """Per-element EI (N m^2) with the damage applied: the one function every part of the
        package (the beam, the simulator, the inverse map's nominal model) gets EI from."""
        if not self.damage:
            return self.EI_intact
        from .physics.bridge import damage_factors

        factors = damage_factors(self.length, self.n_elements, self.damage)
        return tuple(float(v) for v in np.asarray(self.EI_intact) * factors)


@dataclass(frozen=True)
class RoadConfig:
    """ISO 8608 road profile as a sum of harmonics (docs/model.md section 7)."""

    road_class: str  # "A".."H" or "smooth"; TOML key `class`
    seed: int
    n_min: float = 0.01  # cycles/m
    n_max: float = 2.0  # cycles/m
    n_harmonics: int = 1000
    taper_length: float = 5.0  # m, ramp after the start of the road


@dataclass(frozen=True)
class EngineConfig:
    """Harmonic engine force f(t) = amplitude sin(2 pi frequency t + phase) on the body."""

    amplitude: float  # N, 0 switches it off
    frequency: float  # Hz
    phase: float = 0.0  # rad


@dataclass(frozen=True)
class MeasurementConfig:
    """Noise added to the measured accelerations (docs/model.md section 10)."""

    noise_percent: float  # % of the max. absolute unsprung-mass acceleration
    noise_kind: str  # "uniform" | "gaussian"
    seed: int
    # Noise that a measured record has and the paper's does not: a factor on the amplitude per
    # channel (one per vehicle DOF, default all 1), and AR(1) memory w_k = phi w_{k-1} + ...
    channel_scales: tuple[float, ...] = ()
    ar_phi: float = 0.0


@dataclass(frozen=True)
class Model:
    """A complete, validated model file."""

    scenario: ScenarioConfig
    vehicle: VehicleConfig
    bridge: BridgeConfig
    road: RoadConfig
    engine: EngineConfig
    measurement: MeasurementConfig
    inference: dict[str, Any] = field(default_factory=dict)
    source: str = "<string>"


# --------------------------------------------------------------------------- key rules


@dataclass(frozen=True)
class _Rule:
    """How to validate one key: its kind, and bounds (open or closed) or choices."""

    kind: Literal["float", "int", "str", "floats", "zones", "pairs", "list"]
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
    },
    QuarterCarConfig: {"m_s": _POS, "m_u": _POS, "c_s": _NONNEG, "k_s": _POS, "k_u": _POS},
    SprungMassConfig: {"m": _POS, "k": _POS, "c": _NONNEG},
    MovingForceConfig: {"P": _POS},
    BridgeConfig: {
        "length": _POS,
        "n_elements": _COUNT,
        "EI_intact": _POS_LIST,
        "rhoA": _POS_LIST,
        "damping_ratio": _Rule("float", lo=0.0, lo_open=False, hi=1.0),
        "damage": _Rule("zones"),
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
        if np.any(np.diff(x) <= 0):  # then the monotone cubic keeps the speed > 0
            k = int(np.argmax(np.diff(x) <= 0)) + 1
            raise where.error(
                f"profile: positions must increase (the vehicle moves forwards); row {k} "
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


_CROSS_CHECKS: dict[type, tuple[Callable[[dict[str, Any], _Where], None], ...]] = {
    ScenarioConfig: (_check_duration, _check_profile),
    RoadConfig: (_check_band,),
    BridgeConfig: (_check_damage_span,),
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
    inference = _check_table(data.get("inference", {}), _Where(source, "inference"))
    return Model(**parts, inference=copy.deepcopy(dict(inference)), source=source)


# --------------------------------------------------------------------------- loading


def available_presets() -> tuple[str, ...]:
    """Names of the preset model files in ``models/``."""
    return tuple(sorted(p.stem for p in PRESET_DIR.glob("*.toml")))


def _resolve(path_or_preset: str | PathLike[str]) -> Path:
    """A bare name (no separator, no .toml suffix) is a preset; anything else a path."""
    text = str(path_or_preset)
    is_preset = isinstance(path_or_preset, str) and not (
        "/" in text or "\\" in text or text.endswith(".toml") or text in ("", ".", "..")
    )
    if not is_preset:
        return Path(path_or_preset)
    path = PRESET_DIR / f"{text}.toml"
    if not path.is_file():
        presets = ", ".join(available_presets()) or "none"
        raise ConfigError(
            f"{text}: unknown preset (available: {presets}); give a path to a .toml file instead"
        )
    return path


def load_model(path_or_preset: str | PathLike[str], overrides: Sequence[str] = ()) -> Model:
    """Load a model file (a path, or a preset name such as ``"paper2021"``), then apply
    ``SECTION.KEY=VALUE`` overrides and validate."""
    path = _resolve(path_or_preset)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: model file not found") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read model file: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: model file is not UTF-8 text: {exc}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: TOML syntax error: {exc}") from None
    return parse_with_overrides(raw, overrides, source=str(path))


def parse_with_overrides(
    raw: Mapping[str, Any], overrides: Sequence[str], source: str = "<string>"
) -> Model:
    """`parse_model` of ``raw`` with ``SECTION.KEY=VALUE`` overrides applied.

    An error caused by an override names the ``--set`` flag (and the file it was applied to),
    not the file alone.
    """
    if isinstance(overrides, str):
        overrides = (overrides,)
    try:
        return parse_model(apply_overrides(raw, overrides), source=source)
    except ConfigError as exc:
        culprit = _override_culprit(exc, overrides)
        if culprit is None and overrides and _parses(raw, source):
            # A rule between keys (EI per element after n_elements changed): the file alone is
            # valid, so the overrides of that section, or all of them, are at fault.
            section = getattr(exc, "section", None)
            mine = [o for o in overrides if str(o).split(".")[0].strip() == section]
            culprit = " --set ".join(map(str, mine or overrides))
        if culprit is None:
            raise
        message = str(exc)
        if message.startswith(f"{source}: "):
            message = message[len(source) + 2 :]
        raise ConfigError(f"--set {culprit} (applied to {source}): {message}") from None


def _parses(raw: Mapping[str, Any], source: str) -> bool:
    try:
        parse_model(raw, source)
    except ConfigError:
        return False
    return True


def _override_culprit(exc: ConfigError, overrides: Sequence[str]) -> str | None:
    """The last override that set a section and key that a ConfigError names, else None."""
    section, keys = getattr(exc, "section", None), getattr(exc, "keys", ())
    for item in reversed(list(overrides)):
        path = [p.strip() for p in str(item).partition("=")[0].split(".")]
        if path[0] == section and (not keys or len(path) > 1 and path[1] in keys):
            return str(item)
    return None


def _parse_override_value(text: str) -> Any:
    """A TOML value (number, bool, list, quoted string, ...), else the text as a bare string."""
    try:
        return tomllib.loads("v = " + text)["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def apply_overrides(raw: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """A deep copy of ``raw`` with each ``SECTION.KEY=VALUE`` override applied in order.

    ``KEY`` may itself be dotted (``inference.prior.EI=...``) to reach nested tables.
    """
    result = copy.deepcopy(dict(raw))
    if isinstance(overrides, str):  # a lone string is a common slip: treat it as one override
        overrides = (overrides,)
    for item in overrides:
        name, eq, value = str(item).partition("=")
        path = [p.strip() for p in name.split(".")]
        if not eq or len(path) < 2 or not all(path):
            raise ConfigError(
                f"override {item!r}: malformed, expected SECTION.KEY=VALUE (e.g. road.class=B)"
            )
        table = result
        for depth, part in enumerate(path[:-1]):
            child = table.setdefault(part, {})
            if not isinstance(child, dict):
                where = ".".join(path[: depth + 1])
                raise ConfigError(
                    f"override {item!r}: {where} is a {_type_name(child)}, not a table"
                )
            table = child
        table[path[-1]] = _parse_override_value(value)
    return result


# --------------------------------------------------------------------------- writing


def _section_dict(obj: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.name == "damage":
            if not value:  # an undamaged model writes the TOML it always did
                continue
            value = [dataclasses.asdict(zone) for zone in value]
        out[_TOML_NAME.get(f.name, f.name)] = list(value) if isinstance(value, tuple) else value
    return out


def model_to_dict(model: Model) -> dict[str, Any]:
    """The model as a TOML-shaped dict (``parse_model`` accepts it back)."""
    out: dict[str, Any] = {
        "scenario": _section_dict(model.scenario),
        "vehicle": {"type": model.vehicle.type, **_section_dict(model.vehicle)},
        "bridge": _section_dict(model.bridge),
        "road": _section_dict(model.road),
        "engine": _section_dict(model.engine),
        "measurement": _section_dict(model.measurement),
    }
    if model.inference:
        out["inference"] = copy.deepcopy(model.inference)
    return out


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else json.dumps(key, ensure_ascii=False)


def _toml_value(value: Any, where: str) -> str:
    """One TOML value; floats by repr so that they round-trip exactly."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # JSON escapes are valid TOML escapes
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v, where) for v in value) + "]"
    if isinstance(value, Mapping):  # an inline table (a damage zone)
        items = (f"{_toml_key(k)} = {_toml_value(v, f'{where}.{k}')}" for k, v in value.items())
        return "{" + ", ".join(items) + "}"
    raise ConfigError(f"cannot write {where} to TOML: unsupported {_type_name(value)} {value!r}")


def _emit_table(lines: list[str], name: str, table: Mapping[str, Any]) -> None:
    lines.append(f"[{name}]")
    subtables = []
    for key, value in table.items():
        if isinstance(value, Mapping):
            subtables.append((key, value))
        else:
            lines.append(f"{_toml_key(key)} = {_toml_value(value, f'{name}.{key}')}")
    for key, value in subtables:
        lines.append("")
        _emit_table(lines, f"{name}.{_toml_key(key)}", value)


def model_to_toml(model: Model) -> str:
    """The model as TOML text; ``parse_model(model_to_toml(m))`` equals ``m`` but for source."""
    origin = model.source.replace("\n", " ")
    lines = [f"# vbi_bayes model, written from {origin}"]
    for name, table in model_to_dict(model).items():
        lines.append("")
        _emit_table(lines, _toml_key(name), table)
    return "\n".join(lines) + "\n"
