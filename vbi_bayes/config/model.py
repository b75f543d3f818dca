"""The data model of a model file: frozen dataclasses per section, and the constants
that name the valid choices (SI units throughout)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from vbi_bayes.config.damage import damage_factors

COUPLINGS: tuple[str, ...] = ("iterative", "monolithic")
NOISE_KINDS: tuple[str, ...] = ("uniform", "gaussian")
#: Where a noise density's white noise enters the sensor chain (docs/model.md section 10a):
#: after the anti-aliasing filter (white at the output rate) or before it (low-passed with
#: the signal, as in a MEMS sensor whose digital filter follows its noisy front end).
NOISE_STAGES: tuple[str, ...] = ("after_filter", "before_filter")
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
    # Direction of travel: 1 towards +x, -1 towards -x (x0 - speed t); the speed stays > 0.
    direction: int = 1
    # A record that starts mid-drive (docs/model.md section 8a): the vehicle drives from x0,
    # the record starts when the front axle passes record_start (m); None: from x0, at rest.
    record_start: float | None = None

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
    c_u1: float = 0.0  # N s/m, front tyre damping (0: a spring-only tyre)
    c_u2: float = 0.0  # N s/m, rear tyre damping


@dataclass(frozen=True)
class QuarterCarConfig:
    """Two-DOF quarter-car: body and unsprung mass on one axle."""

    type: ClassVar[str] = "quarter_car"
    m_s: float  # kg
    m_u: float  # kg
    c_s: float  # N s/m
    k_s: float  # N/m
    k_u: float  # N/m
    c_u: float = 0.0  # N s/m, tyre damping (0: a spring-only tyre)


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
    """Euler-Bernoulli beam on two supports, per-element EI and rhoA (docs/model.md section 4).

    The supports hold the deflection at x = 0 and x = L; ``k_rot1``, ``k_rot2`` are rotational
    springs there (N m/rad; 0, the default: simply supported, a pin).

    ``EI_intact`` holds the file's key ``EI`` (per element, before damage); ``damage`` the
    zones of ``[bridge] damage``. Every consumer reads :attr:`EI`, the per-element EI of the
    beam with the damage applied (`vbi_bayes.config.damage.damage_factors`).
    """

    length: float  # m
    n_elements: int
    EI_intact: tuple[float, ...]  # N m^2, one per element (TOML key `EI`)
    rhoA: tuple[float, ...]  # kg/m, one per element
    damping_ratio: float  # Rayleigh damping ratio on modes 1 and 2
    damage: tuple[DamageZone, ...] = ()
    k_rot1: float = 0.0  # N m/rad, rotational spring at the support x = 0
    k_rot2: float = 0.0  # N m/rad, rotational spring at the support x = L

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
    # The sensor's white-noise sd as its data sheet states it (m/s^2; 0: not stated): the
    # model checks compare the fitted noise sd with it (simulated data carry their own).
    noise_sd: float = 0.0
    # A sensor in physical units (docs/sensors.md, docs/model.md section 10a), each off by
    # default: white-noise density (m/s^2/sqrt(Hz); one value or one per channel; exclusive
    # with noise_percent > 0), the record's output rate (Hz; 0: the simulation's own step),
    # a constant offset (m/s^2, one or per channel), a random-walk drift density
    # (m/s^2/sqrt(s), one or per channel) and the quantisation step (m/s^2 per LSB).
    noise_density: tuple[float, ...] = ()
    output_rate: float = 0.0
    offset: tuple[float, ...] = ()
    drift: tuple[float, ...] = ()
    quantisation: float = 0.0
    # Where the density's white noise enters: "after_filter" (white at the output rate) or
    # "before_filter" (made at the simulation step, low-passed with the signal; NOISE_STAGES).
    noise_stage: str = "after_filter"
    # Sensor errors (docs/model.md section 10; `vbi_bayes.physics.sensor_errors`): the gain of
    # each accelerometer (recorded = gain x true acceleration, 1 = exact; one key per channel
    # name, `gain_<channel>`, those of other vehicle kinds must stay 1), the ratio of the true
    # speed to the recorded one, and the lag (s) of the body channels behind the unsprung ones.
    gain_z_s1: float = 1.0
    gain_z_s2: float = 1.0
    gain_z_u1: float = 1.0
    gain_z_u2: float = 1.0
    gain_z_s: float = 1.0
    gain_z_u: float = 1.0
    gain_z: float = 1.0
    speed_scale: float = 1.0
    delay_body: float = 0.0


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
