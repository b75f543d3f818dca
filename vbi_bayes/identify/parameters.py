"""Free parameters of the inverse problem.

A parameter set is a vector of *multipliers* of the model file's nominal values, one per free
parameter, so that 1.0 is the nominal (and, for simulated data, usually the true) value.
Names: `EI` (one multiplier on every element), `EI_1`..`EI_n` (per element, 1-based),
`rhoA`, `rhoA_1`..`rhoA_n`, `damping_ratio`, and the vehicle's own keys (`k_s1`, `c_s2`,
`m_u1`, `c_u1`, ...), the support springs `k_rot1`, `k_rot2`, and the sensor's parameters
(`[measurement]`, docs/model.md section 10): a gain per channel `gain_<channel>` (`gain_z_s1`
.. `gain_z_u2`; a quarter car's `gain_z_s`, `gain_z_u`), `speed_scale`, `delay_body`. The axle
geometry (d1, d2) is fixed: it defines the spatial grid of the data.

With `[inference] EI_zones` (`ei_zones`) the identification mesh is not the parameter grid:
`EI_1`..`EI_k` are then zone multipliers, each scaling the EI of every element of its zone.

A parameter whose nominal value is 0 (the tyre damping `c_u1` of a spring-only tyre, a zero
damping ratio), where a multiplier means nothing, is free *in its own unit*: its value is the
physical one (N s/m, ...), 0 at the nominal model, with a default range per unit
(`OWN_UNIT_RANGES`: its default prior is uniform over it): the springs of a simply supported
model (N m/rad), a zero delay_body (s). Gains and speed_scale are multipliers with default
ranges of their own (`MULTIPLIER_RANGES`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vbi_bayes.config import VEHICLE_CHANNELS, VEHICLE_KEYS, Model
from vbi_bayes.errors import ConfigError, VBIError

#: Support springs (N m/rad, docs/model.md section 4), free like the bridge parameters.
SUPPORT_NAMES = ("k_rot1", "k_rot2")
#: The sensor's own parameters (`[measurement]`, docs/model.md section 10) besides the gains
#: `gain_<channel>`: they change the record the map reads, not the vehicle or the bridge.
SENSOR_NAMES = ("speed_scale", "delay_body")

#: Vehicle keys that cannot be free: they fix where each axle is at each sample.
FIXED_VEHICLE_KEYS = ("d1", "d2")


#: Unit of a parameter's physical value, by name or by the prefix of a vehicle key.
_UNITS = {"EI": "N m^2", "rhoA": "kg/m", "damping_ratio": "1", "I_s": "kg m^2", "d3": "m",
          "P": "N", "m": "kg", "k": "N/m", "c": "N s/m", "k_rot1": "N m/rad",
          "k_rot2": "N m/rad", "delay_body": "s", "speed_scale": "1", "gain": "1"}  # fmt: skip


#: Default range of a parameter free in its own unit (nominal 0), by its unit: the default
#: prior is uniform over it (docs/model.md section 9). Dampers: 0..5000 N s/m, 46 % of the
#: critical damping 2 sqrt(k_u m_u) = 11 kN s/m of the paper's wheel hop (real tyres damp a
#: few to ~20 % of it, c_u ~ 0.3..2 kN s/m for a heavy vehicle's tyre); a damping ratio:
#: 0..0.1 (bridges: 0.5..5 %).
#: A support spring: 0..1e10 N m/rad, 0..1.9 EI/L of the paper's beam (EI/L = 5.2e9 N m): on it
#: both springs at 1e10 raise the first frequency by 29 % (1e9: +3.8 %, 1e8: +0.4 %; clamped
#: ends: +127 %), as far as the EI prior's 0.5..1.5 moves it (-29 %..+22 %); uniform, so that
#: 0 (a pin) is in it. A body-channel lag: 0..0.02 s (20 samples at 1 ms; a logger's channel
#: skew is of the order of a sample or an anti-alias filter's group delay, a few ms). Not
#: negative: body channels that lead the unsprung ones lack the body's first |delay| s of
#: motion, which the map's integrals from rest need (a -5 ms lead left J(truth) at 27 % of the
#: nominal model's on the paper record, every sample after the start off).
OWN_UNIT_RANGES: dict[str, tuple[float, float]] = {
    "N s/m": (0.0, 5000.0), "1": (0.0, 0.1), "N m/rad": (0.0, 1.0e10), "s": (0.0, 0.02),
}  # fmt: skip
#: Default range of a multiplier other than `DEFAULT_PRIOR`'s 0.5..1.5, by name prefix: an
#: accelerometer's gain 0.8..1.2 (calibration errors of a few %), the speed 0.9..1.1 (a
#: speedometer's or GPS speed's error). The map of speed_scale free holds its grid for any
#: value in that range (`SPEED_SCALE_RANGE`).
MULTIPLIER_RANGES: dict[str, tuple[float, float]] = {"gain_": (0.8, 1.2),
                                                     "speed_scale": (0.9, 1.1)}  # fmt: skip
SPEED_SCALE_RANGE = MULTIPLIER_RANGES["speed_scale"]


def multiplier_range(name: str) -> tuple[float, float] | None:
    """The default range of a multiplier with one of its own (`MULTIPLIER_RANGES`), else None."""
    for prefix, rng in MULTIPLIER_RANGES.items():
        if name.startswith(prefix):
            return rng
    return None


def parameter_unit(name: str) -> str:
    """The SI unit of the physical value behind a multiplier name (``EI_3`` -> ``N m^2``)."""
    base = name.split("_")[0] if name.startswith(("EI_", "rhoA_", "gain_")) else name
    return _UNITS.get(base) or _UNITS.get(name.split("_")[0], "")


def ei_zones(model: Model) -> np.ndarray | None:
    """Zone (0-based) of each element under ``[inference] EI_zones``; None without the key.

    The key is a number k of equal zones (n_elements must split into k equal parts), or the
    zone edges in m, [0, x_1, ..., L], strictly increasing and each on a node of the mesh.
    Bad values get a ConfigError naming the key and the value.
    """
    spec = (model.inference or {}).get("EI_zones")
    if spec is None:
        return None
    b = model.bridge
    n, where = b.n_elements, f"{model.source}: [inference] EI_zones = {spec!r}"
    if isinstance(spec, int) and not isinstance(spec, bool):
        if not 1 <= spec <= n or n % spec:
            raise ConfigError(f"{where}: {n} elements do not split into {spec} equal zones "
                              f"(give a divisor of {n}, or the zone edges in m)")  # fmt: skip
        return np.repeat(np.arange(spec), n // spec)
    numbers = isinstance(spec, list | tuple) and all(
        isinstance(x, int | float) and not isinstance(x, bool) for x in spec
    )
    if not numbers or len(spec) < 2:
        raise ConfigError(f"{where}: a number of equal zones or a list of zone edges in m")
    nodes = np.asarray(spec, dtype=float) / b.element_length
    node = np.round(nodes).astype(int)
    if np.any(np.abs(nodes - node) > 1e-6) or node[0] != 0 or node[-1] != n:
        raise ConfigError(f"{where}: the edges must start at 0, end at L = {b.length:g} m and "
                          f"fall on nodes (every {b.element_length:g} m)")  # fmt: skip
    if np.any(np.diff(node) <= 0):
        raise ConfigError(f"{where}: the edges must increase strictly")
    return np.repeat(np.arange(node.size - 1), np.diff(node))


def ei_zone_edges(model: Model) -> np.ndarray | None:
    """The edges (k + 1,) in m of the EI zones (`ei_zones`), None without them."""
    zones = ei_zones(model)
    if zones is None:
        return None
    first = np.flatnonzero(np.diff(zones, prepend=-1))
    return np.append(first, zones.size) * model.bridge.element_length


def nominal_value(model: Model, name: str, zones: np.ndarray | None = None) -> float | None:
    """The model's value that a multiplier ``name`` scales (None where it is not one number,
    e.g. ``EI`` of elements with different rigidities, or not a multiplier, e.g. sigma).
    ``zones``: the EI zones to read EI_j by (default: the model's own, `ei_zones`), e.g. an
    identification model's zones applied to the model a dataset was simulated with."""
    b = model.bridge
    if name in ("EI", "rhoA"):
        values = set(getattr(b, name))
        return float(values.pop()) if len(values) == 1 else None
    if name.startswith(("EI_", "rhoA_")):
        group, _, index = name.partition("_")
        if group == "EI" and zones is None:
            zones = ei_zones(model)
        if group == "EI" and zones is not None:
            if len(zones) != b.n_elements or not index.isdigit():
                return None  # zones of another mesh: no value
            values = set(np.asarray(b.EI)[zones == int(index) - 1])
            return float(values.pop()) if len(values) == 1 else None
        if index.isdigit() and 1 <= int(index) <= b.n_elements:
            return float(getattr(b, group)[int(index) - 1])
        return None
    if name == "damping_ratio":
        return float(b.damping_ratio)
    if name in SUPPORT_NAMES:
        return float(getattr(b, name))
    if name in SENSOR_NAMES or name.startswith("gain_"):
        value = getattr(model.measurement, name, None)
        return float(value) if value is not None else None
    value = getattr(model.vehicle, name, None)
    return float(value) if isinstance(value, int | float) else None


def true_multiplier(data_model: Model, model: Model, name: str) -> float:
    """The true value of parameter ``name`` of the identification model ``model`` where the
    data were made with ``data_model``: the multiplier of ``model``'s value (1.0 for the same
    value; e.g. 0.8 for EI_j of a damaged bridge against the intact one, read by ``model``'s
    EI zones), the value itself where ``name`` is free in its own unit (nominal 0), 1.0 where
    either value is not one number."""
    try:
        true = nominal_value(data_model, name, ei_zones(model))
        nominal = nominal_value(model, name)
    except VBIError:
        return 1.0
    if nominal == 0.0 and true is not None:  # free in its own unit: the true value itself
        return float(true)
    return 1.0 if true is None or not nominal else float(true / nominal)


def in_own_unit(model: Model, name: str) -> bool:
    """True when ``name`` is free in its own unit: its nominal value is 0 (see the module)."""
    return nominal_value(model, name) == 0.0


def own_unit_range(name: str) -> tuple[float, float]:
    """The default range of a parameter free in its own unit (`OWN_UNIT_RANGES`)."""
    unit = parameter_unit(name)
    if unit not in OWN_UNIT_RANGES:
        raise ConfigError(f"{name}: its nominal value is 0 and it has no default range in its "
                          f"unit ({unit or 'none'}): give it a prior")  # fmt: skip
    return OWN_UNIT_RANGES[unit]


def valid_parameter_names(model: Model) -> tuple[str, ...]:
    """Every name a free parameter of this model may have."""
    n = model.bridge.n_elements
    zones = ei_zones(model)
    n_ei = n if zones is None else int(zones.max()) + 1
    vehicle = tuple(k for k in VEHICLE_KEYS[model.vehicle.type] if k not in FIXED_VEHICLE_KEYS)
    return (
        ("EI", *(f"EI_{i}" for i in range(1, n_ei + 1)))
        + ("rhoA", *(f"rhoA_{i}" for i in range(1, n + 1)))
        + ("damping_ratio",)
        + vehicle
        + SUPPORT_NAMES
        + sensor_names(model)
    )


def sensor_names(model: Model) -> tuple[str, ...]:
    """The sensor parameters of a model's vehicle: a gain per channel, speed_scale, delay_body."""
    return (*(f"gain_{c}" for c in VEHICLE_CHANNELS[model.vehicle.type]), *SENSOR_NAMES)


@dataclass(frozen=True)
class PhysicalBatch:
    """Physical values of a batch of parameter sets (SI).

    EI, rhoA: (n_sets, n_elements); damping_ratio: (n_sets,); vehicle: per vehicle key that is
    free, (n_sets,) values; valid: (n_sets,) False where a value is non-physical or non-finite.
    """

    EI: np.ndarray
    rhoA: np.ndarray
    damping_ratio: np.ndarray
    vehicle: dict[str, np.ndarray]
    valid: np.ndarray
    #: (n_sets, 2) support springs (N m/rad) where one is free, else None (the model's).
    k_rot: np.ndarray | None = None
    #: Per free sensor parameter (`sensor_names`), (n_sets,) physical values.
    sensor: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)


def parameter_batch(theta: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    """theta as a float (n_sets, len(names)) array; a single set is accepted. ConfigError
    naming the parameters when the shape does not fit."""
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    if theta.ndim != 2 or theta.shape[1] != len(names):
        raise ConfigError(
            f"parameter sets must have shape (n_sets, {len(names)}) for "
            f"{', '.join(names)}; got {np.shape(theta)}"
        )
    return theta


class ParameterSpace:
    """Maps named multipliers (or values in their own unit, `own_unit`) to physical bridge and
    vehicle parameters."""

    def __init__(self, model: Model, names: Sequence[str]):
        names = tuple(names)
        valid = valid_parameter_names(model)
        for name in names:
            if name not in valid:
                hint = " (the axle geometry is fixed)" if name in FIXED_VEHICLE_KEYS else ""
                raise ConfigError(
                    f"unknown free parameter '{name}'{hint}; valid names: {', '.join(valid)}"
                )
        if len(set(names)) != len(names):
            raise ConfigError(f"free parameters listed twice: {', '.join(names)}")
        for group in ("EI", "rhoA"):
            if group in names and any(n.startswith(group + "_") for n in names):
                raise ConfigError(
                    f"'{group}' (all elements) and per-element '{group}_i' cannot both be free"
                )
        self.model = model
        self.names = names
        #: Zone of each element when EI_j are zone multipliers (`ei_zones`), else None.
        self.EI_zones = ei_zones(model)
        #: Per name: True where it is free in its own unit (its nominal value is 0).
        self.own_unit = tuple(in_own_unit(model, n) for n in names)

    @property
    def ndim(self) -> int:
        return len(self.names)

    @property
    def vehicle_names(self) -> tuple[str, ...]:
        return tuple(n for n in self.names if n in VEHICLE_KEYS[self.model.vehicle.type])

    @property
    def bridge_names(self) -> tuple[str, ...]:
        sensor = set(self.sensor_names)
        return tuple(n for n in self.names if n not in self.vehicle_names and n not in sensor)

    @property
    def sensor_names(self) -> tuple[str, ...]:
        """The free sensor parameters (gains, speed_scale, delay_body): they change the
        record the map reads (`InverseProblem.sensor_problem`)."""
        return tuple(n for n in self.names if n in SENSOR_NAMES or n.startswith("gain_"))

    def as_batch(self, theta: np.ndarray) -> np.ndarray:
        """theta as a float (n_sets, n_free) array; a single set (n_free,) is accepted."""
        return parameter_batch(theta, self.names)

    def physical(self, theta: np.ndarray) -> PhysicalBatch:
        """Physical values of a batch of multipliers (n_sets, n_free)."""
        theta = self.as_batch(theta)
        n_sets = theta.shape[0]
        b = self.model.bridge
        EI = np.tile(np.asarray(b.EI, dtype=float), (n_sets, 1))
        rhoA = np.tile(np.asarray(b.rhoA, dtype=float), (n_sets, 1))
        zeta = np.full(n_sets, float(b.damping_ratio))
        vehicle = {}
        sensor = {}
        k_rot = None
        if any(n in SUPPORT_NAMES for n in self.names):
            k_rot = np.tile([float(b.k_rot1), float(b.k_rot2)], (n_sets, 1))
        for col, name, own in zip(theta.T, self.names, self.own_unit, strict=True):
            if name in SUPPORT_NAMES:
                j = SUPPORT_NAMES.index(name)
                k_rot[:, j] = col if own else k_rot[:, j] * col
            elif name in SENSOR_NAMES or name.startswith("gain_"):
                sensor[name] = np.array(col, dtype=float) if own else nominal_value(
                    self.model, name) * col  # fmt: skip
            elif own:  # the value itself (the nominal is 0)
                if name == "damping_ratio":
                    zeta = np.array(col, dtype=float)
                else:
                    vehicle[name] = np.array(col, dtype=float)
            elif name in ("EI", "rhoA"):
                (EI if name == "EI" else rhoA)[:] *= col[:, None]
            elif name.startswith("EI_") and self.EI_zones is not None:
                EI[:, self.EI_zones == int(name[3:]) - 1] *= col[:, None]
            elif name.startswith(("EI_", "rhoA_")):
                group, index = name.split("_")
                (EI if group == "EI" else rhoA)[:, int(index) - 1] *= col
            elif name == "damping_ratio":
                zeta = zeta * col
            else:
                vehicle[name] = getattr(self.model.vehicle, name) * col
        ok = np.all(np.isfinite(theta), axis=1)
        ok &= np.all(EI > 0, axis=1) & np.all(rhoA > 0, axis=1) & (zeta >= 0) & (zeta < 1)
        for name, values in vehicle.items():
            # Dampings may be zero; every other vehicle quantity must stay positive.
            ok &= values >= 0 if name.startswith("c_") else values > 0
        if k_rot is not None:
            ok &= np.all(k_rot >= 0, axis=1)
        for name, values in sensor.items():
            # A gain or the speed must stay positive; the speed within the map's grid range.
            if name == "speed_scale":
                lo, hi = SPEED_SCALE_RANGE
                ok &= (values >= lo * self.model.measurement.speed_scale) & (
                    values <= hi * self.model.measurement.speed_scale)  # fmt: skip
            elif name.startswith("gain_"):
                ok &= values > 0
            elif name == "delay_body":  # a lead of the body channels: see OWN_UNIT_RANGES
                ok &= values >= 0
        return PhysicalBatch(EI, rhoA, zeta, vehicle, ok, k_rot, sensor)

    def vehicle_config(self, values: dict[str, float]):
        """The model's vehicle section with some keys replaced by physical values."""
        return dataclasses.replace(self.model.vehicle, **values)

    def nominal(self) -> np.ndarray:
        """The parameter set of the model file's values: 1 for a multiplier, 0 for a value in
        its own unit."""
        return np.where(self.own_unit, 0.0, 1.0)


def model_at(model: Model, names: Sequence[str], theta: Sequence[float]) -> Model:
    """The model whose nominal values are the physical values of one parameter set `theta`
    of `names` (the mapping of `ParameterSpace.physical`, as the inverse map applies it):
    e.g. the true model of a simulation-based calibration replicate. ConfigError naming the
    set where it is non-physical (a negative stiffness, a damping ratio >= 1, ...)."""
    from vbi_bayes.config import model_to_dict, parse_model

    space = ParameterSpace(model, names)
    phys = space.physical(np.asarray(theta, dtype=float)[None, :])
    if not phys.valid[0]:
        values = ", ".join(f"{n}={v:g}" for n, v in zip(space.names, theta, strict=True))
        raise ConfigError(f"parameter set {values}: not a physical model")
    d = model_to_dict(model)
    d["bridge"].update(EI=phys.EI[0].tolist(), rhoA=phys.rhoA[0].tolist(),
                       damping_ratio=float(phys.damping_ratio[0]))  # fmt: skip
    d["vehicle"].update({k: float(v[0]) for k, v in phys.vehicle.items()})
    return parse_model(d, model.source)
