"""Forward simulation of a vehicle crossing a bridge, and the sensor that records it.

`simulate(model)` builds the vehicle, bridge and road of a model file, integrates the coupled
system and returns a `Simulation`; `Simulation.to_dataset()` gives the dataset written by
`vbi-bayes simulate` (schema in the README).
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.signal
import xarray as xr

from vbi_bayes.config import MeasurementConfig, Model, model_to_toml
from vbi_bayes.config.damage import unresolved_damage_edges
from vbi_bayes.errors import ConfigError
from vbi_bayes.physics.bridge import Bridge
from vbi_bayes.physics.coupling import AxleInputs, CoupledResponse, solve_coupled
from vbi_bayes.physics.kinematics import front_axle_motion, road_start
from vbi_bayes.physics.newmark import period_elongation
from vbi_bayes.physics.road import RoadProfile
from vbi_bayes.physics.sensor_errors import body_channels, channel_gains, record_accelerations
from vbi_bayes.physics.vehicle import VehicleModel, build_vehicle, engine_force

# the estimate before a run lives where a preflight reaches it without numerical libraries
from vbi_bayes.resources import LONG_RUN_S as LONG_RUN_S
from vbi_bayes.resources import MAX_RUN_S as MAX_RUN_S
from vbi_bayes.resources import MEMORY_SHARE as MEMORY_SHARE
from vbi_bayes.resources import SimulationCost as SimulationCost
from vbi_bayes.resources import available_memory as available_memory
from vbi_bayes.resources import check_cost
from vbi_bayes.resources import estimate_cost as estimate_cost
from vbi_bayes.sensors import (
    NOISE_STEPS,
    SAMPLING_STEPS,
    SensorChain,
    density_to_sd,
    has_sensor,
    run_steps,
    sensor_chain,
    sensor_rng,
)
from vbi_bayes.version import __version__

#: Largest period elongation of the Newmark scheme tolerated without a warning.
MAX_PERIOD_ELONGATION = 0.05
#: Bridge modes checked by the time-step warning (a fine mesh has high modes no dt resolves).
CHECKED_BRIDGE_MODES = 3


def singular_system_error(model: Model, reason: str) -> ConfigError:
    """The error of a model whose equations of motion are singular to working precision:
    it names the keys whose values lie far (a factor 1e6 or more) from their peers."""
    parts = []
    values = dataclasses.asdict(model.vehicle)
    for prefix in ("k_", "c_", "m_"):  # stiffnesses, dampers, masses: each against its peers
        peers = {k: float(v) for k, v in values.items() if k.startswith(prefix) and v > 0}
        if len(peers) < 2:
            continue
        median = float(np.median(list(peers.values())))
        parts += [
            f"[vehicle] {k} = {v:.3g}"
            for k, v in peers.items()
            if max(v / median, median / v) > 1e6
        ]
    bridge = Bridge(model.bridge)
    ratio = np.asarray(bridge.EI) / np.asarray(bridge.rhoA)
    if np.ptp(np.log10(ratio)) > 6 or not np.all(np.isfinite(ratio)):
        parts.append("[bridge] EI / rhoA (per element)")
    culprits = ", ".join(parts) or "[vehicle] and [bridge] stiffness and mass keys"
    return ConfigError(
        f"{model.source}: {culprits}: the equations of motion are singular to working "
        f"precision ({reason}); keep stiffnesses and masses within a few orders of magnitude"
    )


def build_road(model: Model) -> RoadProfile:
    r = model.road
    return RoadProfile.iso8608(
        r.road_class,
        r.seed,
        x_start=road_start(model.scenario),
        n_min=r.n_min,
        n_max=r.n_max,
        n_harmonics=r.n_harmonics,
        taper_length=r.taper_length,
    )


def time_step_warnings(vehicle: VehicleModel, bridge: Bridge, dt: float) -> list[str]:
    """Messages for modes that the time step resolves poorly (period error > 5 %).

    Average-acceleration Newmark is unconditionally stable, so this is advice, not an error.
    """
    out = []
    checks = [
        ("vehicle", vehicle.natural_frequencies_hz()),
        ("bridge", bridge.frequencies_hz[:CHECKED_BRIDGE_MODES]),
    ]
    for what, freqs in checks:
        for n, f in enumerate(freqs, start=1):
            err = float(period_elongation(2 * np.pi * f, dt))
            if err > MAX_PERIOD_ELONGATION:
                out.append(
                    f"[scenario] dt = {dt:g} s resolves {what} mode {n} ({f:.3g} Hz) with "
                    f"{1 / (f * dt):.1f} steps per period (period error {100 * err:.1f} %); "
                    f"dt <= {0.1 / f:.3g} s is advised"
                )
    return out


@dataclass(frozen=True)
class Simulation:
    """The outcome of one simulated crossing (SI units, displacements positive up)."""

    model: Model
    vehicle: VehicleModel
    bridge: Bridge
    time: np.ndarray  # (n_steps,)
    axle_position: np.ndarray  # (n_steps, n_axles)
    road_profile: np.ndarray  # r_i(t), (n_steps, n_axles)
    bridge_profile: np.ndarray  # y~_i(t), (n_steps, n_axles)
    engine_force: np.ndarray  # f(t), (n_steps,)
    response: CoupledResponse
    # Time (s, on the drive's clock from x0) of the record's first sample; time itself starts
    # at 0 there (`record_window`).
    record_start_time: float = 0.0

    @property
    def input_profile(self) -> np.ndarray:
        """u_i = r_i + y~_i."""
        return self.road_profile + self.bridge_profile

    @property
    def contact_force(self) -> np.ndarray:
        """Downward force of each axle on the road or bridge (N)."""
        return self.response.contact_force

    @property
    def acceleration_clean(self) -> np.ndarray:
        """The vehicle DOF accelerations (n_steps, n_dof), as a noise-free sensor records them."""
        return self.response.z_ddot

    @cached_property
    def acceleration_sensor(self) -> np.ndarray:
        """The noise-free record (n_steps, n_dof): the true accelerations through the sensor
        errors of ``[measurement]`` (gains, body delay; `physics.sensor_errors`), before the
        noise is added. The true accelerations where the sensors are exact."""
        return self.sensor_record(self.model.measurement)

    def sensor_record(self, m: MeasurementConfig) -> np.ndarray:
        """`acceleration_sensor` under the sensor errors of another measurement section."""
        gains = channel_gains(m, self.vehicle.dof_names)
        if m.delay_body == 0.0 and np.all(gains == 1.0):
            return self.acceleration_clean
        body = body_channels(self.vehicle.contact_dof, self.vehicle.n_dof)
        return record_accelerations(self.acceleration_clean, self.model.scenario.dt, gains,
                                    m.delay_body, body)  # fmt: skip

    @property
    def loss_of_contact(self) -> np.ndarray:
        """(n_steps, n_axles) True where the contact force is negative (the wheel lifts off)."""
        return self.contact_force < 0.0

    @cached_property
    def midspan_displacement(self) -> np.ndarray:
        return self.bridge.deflection(self.response.y, np.array([0.5 * self.bridge.length]))[:, 0]

    def sensor(self, measurement: MeasurementConfig | None = None) -> SensorChain:
        """The sensor chain of a `[measurement]` section for this vehicle and time step."""
        m = measurement or self.model.measurement
        return sensor_chain(m, self.vehicle.dof_names, self.model.scenario.dt)

    def record_clean(self, measurement: MeasurementConfig | None = None) -> np.ndarray:
        """The accelerations as a noise-free sensor records them: through the sensor errors
        (gains, body delay; `sensor_record`), then low-passed and decimated to the output rate
        when one is set (`sensors`)."""
        m = measurement or self.model.measurement
        return self._sampled(self.sensor_record(m), m)

    def _sampled(self, acc: np.ndarray, m: MeasurementConfig) -> np.ndarray:
        """acc low-passed and decimated to the record's rate (itself without output_rate)."""
        return run_steps(acc, self.sensor(m), SAMPLING_STEPS, sensor_rng(m.seed))

    def measure(self, measurement: MeasurementConfig | None = None) -> np.ndarray:
        """Accelerations with sensor noise per docs/model.md section 10 (seeded, reproducible),
        then the sensor chain's offset, drift, white noise and quantisation (section 10a). The
        noise (its amplitude from the true accelerations) is added after the sensor errors: it
        is the sensor's own, whatever its gain."""
        m = measurement or self.model.measurement
        return self._noisy(self.record_clean(m), self._sampled(self.acceleration_clean, m), m)

    def _noisy(self, clean: np.ndarray, true: np.ndarray, m: MeasurementConfig) -> np.ndarray:
        """`measure` from the noise-free record `clean` and the true accelerations at the
        record's rate `true` (the noise amplitude's reference)."""
        noisy = clean + measurement_noise(
            true, self.vehicle, m.noise_percent, m.noise_kind, m.seed,
            m.channel_scales, m.ar_phi,
        )  # fmt: skip
        if not has_sensor(m):
            return noisy
        return run_steps(noisy, self.sensor(m), NOISE_STEPS, sensor_rng(m.seed))

    def to_dataset(self, measurement: MeasurementConfig | None = None) -> xr.Dataset:
        """The dataset schema of `vbi-bayes simulate` (see the README)."""
        m = measurement or self.model.measurement
        sc = self.model.scenario
        channels = list(self.vehicle.dof_names)
        axles = list(self.vehicle.axle_names)
        tx = ("time", "axle")
        chain = self.sensor(m)
        # The record's clean and true accelerations once: the noisy record and the noise
        # amplitude are made from them (`measure`).
        clean, true = self.record_clean(m), self._sampled(self.acceleration_clean, m)
        at = slice(None, None, chain.factor)  # the record's samples (all: no output_rate)
        lost = self.loss_of_contact
        ds = xr.Dataset(
            {
                "acceleration": (("time", "channel"), self._noisy(clean, true, m)),
                "acceleration_clean": (("time", "channel"), clean),
                "displacement_clean": (("time", "channel"), self.response.z[at]),
                "axle_position": (tx, self.axle_position[at]),
                "contact_force": (tx, self.contact_force[at]),
                "road_profile": (tx, self.road_profile[at]),
                "bridge_profile": (tx, self.bridge_profile[at]),
                "bridge_midspan_displacement": ("time", self.midspan_displacement[at]),
                "engine_force": ("time", self.engine_force[at]),
                "coupling_iterations": ("time", self.response.iterations[at]),
            },
            coords={"time": self.time[at], "channel": channels, "axle": axles},
        )
        if not sc.constant_speed:  # the inverse map reads the travel from here
            x_front = self.axle_position[at, 0] + sc.direction * self.vehicle.axle_offsets[0]
            # The recorded travel is the true one / speed_scale (section 10).
            ds["x_front"] = ("time", sc.x0 + (x_front - sc.x0) / m.speed_scale)
            ds["x_front"].attrs["units"] = "m"
        units = {
            "time": "s",
            "acceleration": "m/s^2",
            "acceleration_clean": "m/s^2",
            "displacement_clean": "m",
            "axle_position": "m",
            "contact_force": "N",
            "road_profile": "m",
            "bridge_profile": "m",
            "bridge_midspan_displacement": "m",
            "engine_force": "N",
            "coupling_iterations": "1",
        }
        for name, unit in units.items():
            ds[name].attrs["units"] = unit
        ds["contact_force"].attrs["positive"] = "down"
        ds.attrs.update(
            {
                "title": "vbi_bayes simulated vehicle-bridge crossing",
                "vbi_bayes_version": __version__,
                "model_toml": model_to_toml(self.model),
                "vehicle_type": self.vehicle.kind,
                "speed": sc.speed / m.speed_scale,
                "x0": sc.x0,
                "direction": sc.direction,
                "dt": sc.dt,
                "axle_offsets": json.dumps(self.vehicle.axle_offsets.tolist()),
                "coupling": sc.coupling,
                "road_seed": self.model.road.seed,
                "noise_seed": m.seed,
                "noise_percent": m.noise_percent,
                "noise_kind": m.noise_kind,
                "noise_amplitude": noise_amplitude(true, self.vehicle, m.noise_percent),
                "loss_of_contact_steps": int(lost.any(axis=1).sum()),
                "max_coupling_iterations": int(self.response.iterations.max()),
                "simulated": 1,
            }
        )
        if sc.record_start is not None:  # a record that starts mid-drive (section 8a)
            ds.attrs["x0"] = float(self.axle_position[0, 0] + self.vehicle.axle_offsets[0])
            ds.attrs["record_start"] = float(sc.record_start)
            ds.attrs["record_start_time"] = float(self.record_start_time)
            ds.attrs["initial_state"] = "unknown"
        if has_sensor(m):
            ds.attrs.update(sensor_attributes(chain))
        return ds


def sensor_attributes(chain: SensorChain) -> dict[str, object]:
    """The dataset attributes of a sensor chain (per-channel values as JSON lists): its step
    ``dt`` (the record's), ``output_rate`` (Hz), ``noise_density`` (m/s^2/sqrt(Hz)),
    ``noise_white_sd`` (m/s^2 per sample, with the quantisation's LSB/sqrt(12) folded in),
    ``offset`` (m/s^2), ``drift`` (m/s^2/sqrt(s)), ``quantisation`` (m/s^2) and, when not
    "after_filter", ``noise_stage``."""
    white = np.sqrt(chain.white_sd**2 + chain.quantisation_sd**2)
    # ``noise_stage`` (docs/model.md section 10a) only where it is not the default
    stage = {"noise_stage": chain.noise_stage} if chain.noise_stage != "after_filter" else {}
    return stage | {
        "dt": chain.dt,
        "simulation_dt": chain.dt / chain.factor,
        "output_rate": chain.rate,
        "noise_density": json.dumps(chain.density.tolist()),
        "noise_white_sd": json.dumps(white.tolist()),
        "offset": json.dumps(chain.offset.tolist()),
        "drift": json.dumps(chain.drift.tolist()),
        "quantisation": chain.quantisation,
    }


def noise_amplitude(acc_clean: np.ndarray, vehicle: VehicleModel, noise_percent: float) -> float:
    """A = p/100 x the largest absolute acceleration of the contact (unsprung) channels."""
    ref = [j for j in vehicle.contact_dof if j >= 0]
    if not ref or noise_percent == 0:
        return 0.0
    return float(noise_percent / 100.0 * np.max(np.abs(acc_clean[:, ref])))


#: ADXL355's noise density (22.5 ug/sqrt(Hz), its data sheet's figure), in m/s^2/sqrt(Hz).
ADXL355_NOISE_DENSITY = 22.5e-6 * 9.80665


def noise_percent_for_density(
    density: float, dt: float, peak: float, kind: str = "uniform"
) -> float:
    """The noise level p (%) whose noise has the sd of a sensor of noise density `density`
    (m/s^2/sqrt(Hz)) sampled every dt s: sd = density sqrt(1 / (2 dt)) (white noise over
    the Nyquist band 0..1/(2 dt)), A = sd sqrt(3) for "uniform" noise on [-A, A], A = sd for
    "gaussian", p = 100 A / peak, with peak the largest absolute unsprung acceleration of
    the clean record (`noise_amplitude(acc_clean, vehicle, 100.0)`). The sd is
    `sensors.density_to_sd`'s, what `[measurement] noise_density` gives a record."""
    if not (np.isfinite(density) and density >= 0 and dt > 0 and peak > 0):
        raise ConfigError(f"noise density {density!r}, dt {dt!r}, peak {peak!r}: need "
                          "density >= 0, dt > 0 and peak > 0")  # fmt: skip
    factors = {"uniform": np.sqrt(3.0), "gaussian": 1.0}
    if kind not in factors:
        raise ConfigError(f"noise kind {kind!r}: 'uniform' or 'gaussian'")
    return float(100.0 * factors[kind] * density_to_sd(density, 1.0 / dt) / peak)


def measurement_noise(
    acc_clean: np.ndarray,
    vehicle: VehicleModel,
    noise_percent: float,
    kind: str,
    seed: int,
    channel_scales: Sequence[float] = (),
    ar_phi: float = 0.0,
) -> np.ndarray:
    """Sensor noise per sample and channel, amplitude A (times channel_scales[c] on channel c).

    kind "uniform": U[-A, A] (the paper); "gaussian": N(0, A^2). With ar_phi > 0 these are the
    stationary values' distribution at k = 0 and the innovations' after it, w_k = phi w_{k-1} +
    sqrt(1 - phi^2) eps_k: AR(1) noise whose sd stays that of eps.
    """
    A = noise_amplitude(acc_clean, vehicle, noise_percent)
    if channel_scales and len(channel_scales) != acc_clean.shape[1]:
        raise ConfigError(
            f"[measurement] channel_scales: {len(channel_scales)} values, the {vehicle.kind} has "
            f"{acc_clean.shape[1]} channels ({', '.join(vehicle.dof_names)})"
        )
    rng = np.random.default_rng(seed)
    if kind == "uniform":
        eps = rng.uniform(-A, A, size=acc_clean.shape)
    elif kind == "gaussian":
        eps = rng.normal(0.0, A, size=acc_clean.shape) if A > 0 else np.zeros(acc_clean.shape)
    else:
        raise ValueError(f"unknown noise kind {kind!r}")
    if ar_phi > 0.0:
        q = np.sqrt(1.0 - ar_phi * ar_phi)
        eps[1:] = scipy.signal.lfilter([q], [1.0, -ar_phi], eps[1:], axis=0,
                                       zi=ar_phi * eps[:1])[0]  # fmt: skip
    if channel_scales:
        eps = eps * np.asarray(channel_scales, dtype=float)
    return eps


def simulate(model: Model, *, warn: bool = True) -> Simulation:
    """Simulate the crossing described by a model file.

    Before allocating anything it estimates memory and time (`check_cost`): a run that
    cannot fit or end is a ConfigError, a long one a warning. A singular system (a stiffness
    many orders above its peers) is a ConfigError that names the keys.
    """
    check_cost(model)
    if warn:
        for msg in damage_mesh_warnings(model):
            warnings.warn(msg, stacklevel=2)
    try:
        sim = _simulate(model, warn)
    except np.linalg.LinAlgError as exc:
        raise singular_system_error(model, str(exc)) from None
    if not np.all(np.isfinite(sim.acceleration_clean)):
        raise singular_system_error(model, "the response is not finite")
    if warn:
        for msg in scenario_warnings(sim):
            warnings.warn(msg, stacklevel=2)
    return sim


#: A bridge crossing sampled fewer times than this measures next to nothing of the bridge.
MIN_CROSSING_SAMPLES = 10


def road_extent(model: Model) -> float:
    """The stretch of road (m) that the profile's harmonics describe: 1 / (their spacing) =
    n_harmonics / (n_max - n_min); beyond it the sum of harmonics repeats its pattern (it holds
    no longer wavelength), so a longer travel is no longer one ISO 8608 road (inf for a smooth
    road)."""
    r = model.road
    if r.road_class == "smooth" or r.n_max <= r.n_min:
        return float("inf")
    return r.n_harmonics / (r.n_max - r.n_min)


def scenario_warnings(sim: Simulation) -> list[str]:
    """Warnings for a record that measures (next to) nothing of the bridge: no axle on it at
    any sample, a crossing of fewer than MIN_CROSSING_SAMPLES samples, or a travel beyond the
    road profile (`road_extent`)."""
    sc = sim.model.scenario
    x = sim.axle_position
    length = sim.bridge.length
    on = ((x >= 0.0) & (x <= length)).any(axis=1)
    n_on = int(on.sum())
    keys = "[scenario] speed, x0, duration and dt"
    out = []
    if n_on == 0:
        out.append(
            f"{keys}: no axle is on the bridge (0 .. {length:g} m) at any sample of the record "
            f"(the axles are between {float(x.min()):.4g} and {float(x.max()):.4g} m, speed "
            f"{sc.speed:g} m/s): the record measures no bridge"
        )
    elif n_on < MIN_CROSSING_SAMPLES:
        out.append(
            f"{keys}: the bridge crossing lasts only {n_on} sample(s) (fewer than "
            f"{MIN_CROSSING_SAMPLES}) at speed {sc.speed:g} m/s and dt = {sc.dt:g} s: the "
            f"record measures next to nothing of the bridge; dt <= "
            f"{length / (MIN_CROSSING_SAMPLES * max(abs(sc.speed), 1e-300)):.3g} s is needed"
        )
    extent = road_extent(sim.model)
    start = road_start(sc)
    travel = float(np.max(np.abs(x - start)))
    if travel > extent:
        r = sim.model.road
        out.append(
            f"[road] n_harmonics, n_min, n_max: the vehicle leaves the road profile: it travels "
            f"{travel:.4g} m from the profile's start, the profile spans {extent:.4g} m "
            f"(n_harmonics / (n_max - n_min) = {r.n_harmonics} / ({r.n_max:g} - {r.n_min:g})), "
            "beyond which its harmonics repeat themselves; shorten the travel or add harmonics"
        )
    return out


def damage_mesh_warnings(model: Model) -> list[str]:
    """A warning when a damage edge falls inside an element (not on a node)."""
    b = model.bridge
    edges = unresolved_damage_edges(b.length, b.n_elements, b.damage)
    if not edges:
        return []
    listed = ", ".join(f"{x:g}" for x in edges)
    return [
        f"[bridge] damage: edge(s) at x = {listed} m fall inside elements (h = "
        f"{b.element_length:g} m); those elements carry the flexibility-weighted equivalent "
        f"EI, not the exact step (choose n_elements so that every edge is a node)"
    ]


def record_window(model: Model, x_front: np.ndarray) -> int:
    """The first sample of a record that starts mid-drive: where the front axle has passed
    `[scenario] record_start` (0 without the key). docs/model.md section 8a: the vehicle must
    be on the full road by then (past x0 and the road's taper), and the bridge still at rest
    (the front axle, which reaches it first, before it); one-line ConfigError otherwise."""
    sc = model.scenario
    if sc.record_start is None:
        return 0
    where = f"{model.source}: [scenario] record_start = {sc.record_start!r}"
    if sc.direction != 1:
        raise ConfigError(f"{where}: needs direction = 1 (the road's taper is at x0)")
    ramp_end = sc.x0 + model.road.taper_length
    if sc.record_start < ramp_end:
        raise ConfigError(f"{where}: must be at or past x0 + [road] taper_length = "
                          f"{ramp_end:g} m (the vehicle on the full road by then)")  # fmt: skip
    if sc.record_start >= 0.0:
        raise ConfigError(f"{where}: must be before the bridge (< 0 m): the bridge must be at "
                          "rest when the record starts")  # fmt: skip
    k0 = int(np.searchsorted(x_front, sc.record_start - 1e-9))
    if k0 > x_front.size - 2:
        raise ConfigError(f"{where}: the front axle reaches it only at {x_front[-1]:.6g} m, at "
                          "the end of [scenario] duration (two samples needed)")  # fmt: skip
    return k0


def _crop(sim: Simulation, k0: int) -> Simulation:
    """The simulation from sample k0 on, its time restarted at 0 (`record_window`)."""
    if k0 == 0 and sim.model.scenario.record_start is None:
        return sim
    r = sim.response
    response = dataclasses.replace(r, **{f.name: getattr(r, f.name)[k0:]
                                         for f in dataclasses.fields(r)})  # fmt: skip
    return dataclasses.replace(
        sim, time=np.arange(sim.time.size - k0) * sim.model.scenario.dt,
        axle_position=sim.axle_position[k0:],
        road_profile=sim.road_profile[k0:], bridge_profile=sim.bridge_profile[k0:],
        engine_force=sim.engine_force[k0:], response=response,
        record_start_time=float(sim.time[k0]),
    )  # fmt: skip


def _simulate(model: Model, warn: bool) -> Simulation:
    sc = model.scenario
    vehicle = build_vehicle(model.vehicle)
    bridge = Bridge(model.bridge)
    time = sc.time
    x_front, speed = front_axle_motion(sc)
    k0 = record_window(model, x_front)
    positions = x_front[:, None] - sc.direction * vehicle.axle_offsets[None, :]
    road = build_road(model)
    if sc.constant_speed:
        dx = sc.direction * sc.speed * sc.dt
        r, slope = np.stack([road.evaluate_grid(x, dx, time.size) for x in positions[0]], axis=-1)
    else:
        r, slope = road.evaluate(positions)
    shapes = bridge.shapes(positions)
    nb = bridge.n_dof
    N = shapes.dense(nb).reshape(time.size, vehicle.n_axles, nb)
    Nx = shapes.dense(nb, derivative=True).reshape(time.size, vehicle.n_axles, nb)
    e = model.engine
    f = engine_force(time, e.amplitude, e.frequency, e.phase)
    axles = AxleInputs(
        N=N,
        Nx=Nx,
        road=r,
        road_rate=speed[:, None] * slope,
        engine=f[:, None] * vehicle.engine_vector,
    )
    response = solve_coupled(
        vehicle, bridge, axles, speed, sc.dt, sc.coupling, sc.tolerance, sc.max_iterations
    )
    bridge_profile = np.einsum("tab,tb->ta", N, response.y)
    if warn and np.all(np.isfinite(response.z_ddot)):  # after the solve: a singular system is
        for msg in time_step_warnings(vehicle, bridge, sc.dt):  # an error, not a warning
            warnings.warn(msg, stacklevel=3)
    sim = Simulation(model, vehicle, bridge, time, positions, r, bridge_profile, f, response)
    return _crop(sim, k0)
