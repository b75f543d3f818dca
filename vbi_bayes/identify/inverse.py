"""The inverse map of VBI system identification and its objective (docs/model.md section 9).

From measured vehicle accelerations and a parameter set theta:

1. integrate the accelerations to z', z (Newmark update, from rest; once per data set);
2. input profile under each axle from g_i = row_ci(M z'' + C z' + K z) (the contact DOF's
   equation of motion: its tyre term k_i u_i + c_i u_i' is the only road input): u_i = g_i / k_i
   for a spring-only tyre, else the exponential-rule filter of k_i u_i + c_i u_i' = g_i from the
   static start (`physics.newmark.tyre_filter`);
3. contact force P_i = W_i + k_i (u_i - z_ci) + c_i (u_i' - z_ci') = W_i + g_i - k_i z_ci -
   c_i z_ci' (independent of the tyre and of the bridge);
4. bridge response to F = -sum_i N(x_i) P_i, bridge profile y~_i = N(x_i)^T y;
5. road under each axle r_i = u_i - y~_i, R_i(x_i(t)) = r_i(t);
6. both on one spatial grid: the front axle's sample positions over the window both axles
   covered; when the wheelbase is not a whole number of samples, the rear axle's road is
   interpolated in time with a fixed quintic Lagrange stencil (`INTERPOLATION_TAPS` samples,
   the same weights at every grid point, so that the whitened likelihood models the noise
   through it exactly). At a varying speed (axle positions x_i(t) from `Measurement.x_front`)
   the grid is still the front axle's samples, now unevenly spaced, and the rear axle's
   fraction changes from point to point: a nine-degree stencil
   (`VARYING_INTERPOLATION_TAPS`) with its own weights at every grid point;
7. J(theta) = sum_x (R_1(x) - R_2(x))^2, optionally after a spatial high-pass filter.

Everything that does not depend on the bridge parameters is done once in `InverseProblem`;
only the samples at which an axle is on the bridge enter the bridge-dependent part of J.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.signal
import xarray as xr

from vbi_bayes.config import Model
from vbi_bayes.errors import DataError
from vbi_bayes.identify.fast_bridge import (
    LoadTerms,
    MovingLoadCase,
    ResidualGrid,
    bridge_profiles,
    bridge_profiles_reference,
    mismatch_objective,
    mismatch_residual,
)
from vbi_bayes.identify.parameters import SPEED_SCALE_RANGE, ParameterSpace
from vbi_bayes.identify.vehicle_batch import VehicleRows, road_difference
from vbi_bayes.io import dataset_direction
from vbi_bayes.physics.newmark import integrate_acceleration, tyre_filter
from vbi_bayes.physics.sensor_errors import body_channels, channel_gains
from vbi_bayes.physics.vehicle import VehicleModel, build_vehicle
from vbi_bayes.threads import map_batch

#: Order of the zero-phase Butterworth high-pass (applied forwards and backwards).
HIGHPASS_ORDER = 2
#: Samples of the Lagrange interpolation of an axle that is between samples at the grid points
#: (the rear axle when the wheelbase is not a whole number of samples). Quintic: its error on
#: the road's highest harmonic (2 cycles/m) at 30 m/s is about 5e-5 of its amplitude, against
#: 2e-2 for linear interpolation, which left the clean residual at 27 % of the 0.01 % noise.
INTERPOLATION_TAPS = 6
#: Taps of the same interpolation at a varying speed, where the fraction changes from one grid
#: point to the next. Nine-degree: with the speed varying by +-20 % about 10 m/s, J(truth) over
#: the road past its start ramp is 1e-29 against 5e-21 with the quintic (J(10 % off) ~ 1e-10).
VARYING_INTERPOLATION_TAPS = 10
#: What a record says of the vehicle's state at its first sample (`Measurement.initial_state`).
INITIAL_STATES = ("rest", "unknown")


def lagrange_weights(frac: float, n_taps: int) -> np.ndarray:
    """Weights of samples k - (n_taps/2 - 1) .. k + n_taps/2 for the value at k + frac.

    frac = 0 gives the one tap [1] followed by zeros (the sample itself).
    """
    w = np.zeros(n_taps)
    if frac == 0.0:
        w[0] = 1.0
        return w
    nodes = np.arange(n_taps) - (n_taps // 2 - 1)
    for i, xi in enumerate(nodes):
        others = np.delete(nodes, i)
        w[i] = np.prod((frac - others) / (xi - others))
    return w


def lagrange_weights_batch(frac: np.ndarray, n_taps: int) -> np.ndarray:
    """(n, n_taps) weights of samples k - (n_taps/2 - 1) .. k + n_taps/2 for the values at
    k + frac (0 <= frac < 1); at frac = 0 the sample itself carries weight 1."""
    nodes = np.arange(n_taps) - (n_taps // 2 - 1)
    w = np.ones((np.size(frac), n_taps))
    for i, xi in enumerate(nodes):
        for xj in np.delete(nodes, i):
            w[:, i] *= (np.asarray(frac) - xj) / (xi - xj)
    return w


#: Taps of the Lagrange shift that undoes a fractional body-channel delay (quintic, as above).
DELAY_TAPS = INTERPOLATION_TAPS


def delay_taps(shift: float) -> tuple[int, np.ndarray]:
    """The first sample (relative) and the weights that read a record `shift` samples later:
    the sample itself for whole samples, else the quintic Lagrange taps (`DELAY_TAPS`)."""
    if abs(shift - round(shift)) <= 1e-9:  # whole samples: the sample itself, exact
        return int(round(shift)), np.ones(1)
    base = int(np.floor(shift))
    return base - (DELAY_TAPS // 2 - 1), lagrange_weights(shift - base, DELAY_TAPS)


def sensor_corrected(measurement: Measurement, sensor, vehicle: VehicleModel):
    """The record as the true accelerations and travel under the sensor errors of ``sensor``
    (a `MeasurementConfig`; docs/model.md section 10), and each channel's noise sd relative
    to the recorded one (n_dof,): every channel divided by its gain, the body channels read
    delay_body later (Lagrange taps, `DELAY_TAPS`; zeros before the record, where the vehicle
    is at rest, the last sample after it), the travel at speed_scale x the recorded speed.

    The shift's noise is the taps' sum: its variance is sum w^2 of the white noise's (the
    scale returned); its correlation from sample to sample (fractional delays only) is not
    modelled."""
    gains = channel_gains(sensor, vehicle.dof_names)
    scale = 1.0 / gains
    delay, speed_scale = float(sensor.delay_body), float(sensor.speed_scale)
    if np.all(gains == 1.0) and delay == 0.0 and speed_scale == 1.0:
        return measurement, scale
    acc = measurement.acceleration / gains[None, :]
    body = body_channels(vehicle.contact_dof, vehicle.n_dof)
    if delay != 0.0 and body.size:
        first, w = delay_taps(delay / measurement.dt)
        n = acc.shape[0]
        rec = acc[:, body]
        out = np.zeros_like(rec)
        k = np.arange(n)
        for t, wt in enumerate(w):
            j = k + first + t
            out += wt * np.where((j >= 0)[:, None], rec[np.clip(j, 0, n - 1)], 0.0)
        acc[:, body] = out
        scale[body] *= np.sqrt(np.sum(w * w))
    x_front = measurement.x_front
    if x_front is not None:
        x_front = measurement.x0 + speed_scale * (np.asarray(x_front) - measurement.x0)
    return (
        Measurement(acc, measurement.dt, measurement.speed * speed_scale, measurement.x0,
                    measurement.source, x_front, measurement.direction),
        scale,
    )  # fmt: skip


def _fractional_taps(
    position: np.ndarray, target: np.ndarray, half: int, iterations: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """First taps (n,) and Lagrange weights (n, 2 half + 2) of the fractional samples s at which
    the Lagrange interpolant of the increasing samples `position` equals `target` (Newton
    steps from the linear interpolation). Targets outside the record give taps outside it."""
    n_taps = 2 * half + 2
    samples = np.arange(position.size, dtype=float)
    s = np.interp(target, position, samples, left=-1.0 - half, right=position.size + half)
    lo = np.full(s.shape, -half - 1)
    for _ in range(iterations):
        base = np.floor(s).astype(int)
        lo = base - half
        idx = np.clip(lo[:, None] + np.arange(n_taps), 0, position.size - 1)
        frac = s - base
        x = np.sum(lagrange_weights_batch(frac, n_taps) * position[idx], axis=-1)
        h = 1e-6
        dxds = (np.sum(lagrange_weights_batch(frac + h, n_taps) * position[idx], axis=-1) - x) / h
        inside = (lo >= 0) & (lo + n_taps <= position.size)
        s = np.where(inside, s - (x - target) / dxds, s)
    base = np.floor(s).astype(int)
    return base - half, lagrange_weights_batch(s - base, n_taps)


def interpolate_taps(signal: np.ndarray, index: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """sum_t weight[i, j, t] signal[..., i, index[i, j] + t]: (..., n_axles, n_grid).

    Taps past the end of signal must have zero weight (they read the last sample).
    """
    axes = np.arange(index.shape[0])[:, None]
    n = signal.shape[-1]
    out = weight[..., 0] * signal[..., axes, index]
    for t in range(1, weight.shape[-1]):
        if np.any(weight[..., t]):
            out = out + weight[..., t] * signal[..., axes, np.minimum(index + t, n - 1)]
    return out


def tyre_filter_varies(space: ParameterSpace) -> bool:
    """True when a free vehicle parameter changes a tyre filter's time constant (c_u free, or
    k_u free with c_u > 0): then the vehicle's part of the map is no longer linear in them."""
    names = space.vehicle_names
    if not names:
        return False
    tau0 = build_vehicle(space.model.vehicle).tyre_time_constants
    for name in names:
        value = getattr(space.model.vehicle, name)
        tau = build_vehicle(space.vehicle_config({name: 1.5 * value + 1.0})).tyre_time_constants
        if not np.array_equal(tau, tau0):
            return True
    return False


@dataclass(frozen=True)
class Measurement:
    """Vehicle accelerations and where the vehicle was: what the inverse map needs.

    acceleration: (n_steps, n_channels) in the vehicle's DOF order; dt (s). The front axle is at
    x0 + direction speed t (x0: m at t = 0, speed: m/s > 0, direction: 1 towards +x, -1
    towards -x), unless x_front (n_steps,) gives its position at every sample (a varying
    speed; then speed and x0 are its mean speed and start, direction the sign of its travel).
    """

    acceleration: np.ndarray
    dt: float
    speed: float
    x0: float
    source: str = "<array>"
    x_front: np.ndarray | None = None
    direction: int = 1
    # "rest": the vehicle at rest at the first sample (the integrals start from 0); "unknown":
    # a record that starts mid-drive (docs/model.md section 9a), its initial velocities and
    # displacements marginalised by the likelihood. initial_motion: (v0, z0) per channel
    # (n_dof each) added to the integrals (z' + v0, z + z0 + v0 t: exact for Newmark).
    initial_state: str = "rest"
    initial_motion: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def from_positions(
        cls, acceleration: np.ndarray, dt: float, x_front: np.ndarray, source: str = "<array>"
    ) -> Measurement:
        """A measurement at a varying speed: the front axle's position at every sample."""
        x = np.asarray(x_front, dtype=float)
        if x.shape != (acceleration.shape[0],):
            raise DataError(f"{source}: x_front has {x.size} values, {acceleration.shape[0]} "
                            "acceleration samples")  # fmt: skip
        direction = 1 if x.size > 1 and x[-1] > x[0] else -1
        if not (np.all(np.isfinite(x)) and np.all(direction * np.diff(x) > 0)):
            raise DataError(f"{source}: x_front must be finite and increase or decrease "
                            "throughout (the vehicle moves forwards)")  # fmt: skip
        speed = float(abs(x[-1] - x[0]) / (dt * (x.size - 1)))
        return cls(acceleration, float(dt), speed, float(x[0]), source, x, direction)

    @classmethod
    def from_dataset(cls, ds: xr.Dataset, channels: Sequence[str], source: str = "<dataset>"):
        """Take the accelerations (in `channels` order), dt and the travel from a dataset: the
        ``x_front`` variable where there is one, else the ``speed`` and ``x0`` attributes."""
        missing = [c for c in channels if c not in ds["channel"].values]
        if missing:
            raise DataError(f"{source}: channel(s) {', '.join(missing)} missing from acceleration")
        time = np.asarray(ds["time"].values, dtype=float)
        acc = np.asarray(ds["acceleration"].sel(channel=list(channels)).values, dtype=float)
        dt = float(time[1] - time[0])
        state = str(ds.attrs.get("initial_state", "rest"))
        if state not in INITIAL_STATES:
            raise DataError(f"{source}: attribute initial_state = {state!r} (valid: "
                            f"{', '.join(INITIAL_STATES)})")  # fmt: skip
        if "x_front" in ds.data_vars:
            out = cls.from_positions(acc, dt, np.asarray(ds["x_front"].values), source)
            return dataclasses.replace(out, initial_state=state)
        for key in ("speed", "x0"):
            if key not in ds.attrs:
                raise DataError(f"{source}: attribute '{key}' missing (speed and start position)")
        return cls(acc, dt, float(ds.attrs["speed"]), float(ds.attrs["x0"]), source, None,
                   dataset_direction(ds, source), state)  # fmt: skip

    def front_position(self) -> np.ndarray:
        """The front axle's position at every sample (m), (n_steps,)."""
        if self.x_front is not None:
            return np.asarray(self.x_front, dtype=float)
        return self.x0 + self.direction * self.speed * (np.arange(self.n_steps) * self.dt)

    @property
    def n_steps(self) -> int:
        return self.acceleration.shape[0]


@dataclass(frozen=True)
class RoadEstimate:
    """Roads back-calculated under each axle for a batch of parameter sets.

    x: (n_grid,) positions (m); road: (n_sets, n_axles, n_grid) R_i(x); residual:
    (n_sets, n_grid) R_1 - R_2 (after the high-pass filter when one is set); objective:
    (n_sets,) J; engine_force: (n_sets, n_steps) f(t) from the body's vertical equation.
    """

    x: np.ndarray
    road: np.ndarray
    residual: np.ndarray
    objective: np.ndarray
    engine_force: np.ndarray
    time: np.ndarray


class InverseProblem:
    """The objective J(theta) of one data set under one model file.

    measurement: the accelerations; model: nominal parameters; free: names of the free
    parameters (see `parameters`); window: (x_start, x_end) in m over which J is summed
    (default: everything both axles covered); highpass: cut-off in cycles/m of a zero-phase
    spatial high-pass filter on R_1 - R_2 (default: none); solver: the bridge solver, "fast"
    (modal filters, compiled) or "reference" (full matrices, plain Newmark).
    """

    def __init__(
        self,
        measurement: Measurement,
        model: Model,
        free: Sequence[str],
        *,
        window: tuple[float, float] | None = None,
        highpass: float | None = None,
        solver: str = "fast",
    ):
        self.model = model
        self.space = ParameterSpace(model, free)
        self.vehicle: VehicleModel = build_vehicle(model.vehicle)
        if self.vehicle.n_axles != 2 or self.vehicle.kind != "half_car":
            raise DataError(
                f"the inverse map needs a two-axle vehicle (half_car); the model has "
                f"{self.vehicle.kind}"
            )
        if measurement.acceleration.shape[1] != self.vehicle.n_dof:
            raise DataError(
                f"{measurement.source}: {measurement.acceleration.shape[1]} acceleration "
                f"channels, the {self.vehicle.kind} has {self.vehicle.n_dof}"
            )
        if not np.all(np.isfinite(measurement.acceleration)):
            raise DataError(f"{measurement.source}: acceleration holds NaN or inf")
        #: The record as read, before the model's sensor errors are undone (`sensor_problem`).
        self.recorded = measurement
        self._options = {"window": window, "highpass": highpass, "solver": solver}
        #: Per channel, the noise sd the map sees relative to the recorded one (1 / gain, the
        #: delay's taps): the noise models scale their channels by it.
        measurement, self.channel_noise_scale = sensor_corrected(
            measurement, model.measurement, self.vehicle
        )
        self.measurement = measurement
        self._sensor_problems: dict[tuple, InverseProblem] = {}
        if solver not in ("fast", "reference"):
            raise DataError(f"unknown bridge solver {solver!r} (fast, reference)")
        if highpass is not None and not highpass > 0:
            raise DataError(f"high-pass cut-off must be > 0 cycles/m, got {highpass}")
        self.solver = solver
        self.highpass = highpass
        self.tyre_tau = self.vehicle.tyre_time_constants
        self.tyre_varies = tyre_filter_varies(self.space)
        self._options = {"window": window, "highpass": highpass, "solver": solver}
        if measurement.initial_state not in INITIAL_STATES:
            raise DataError(f"{measurement.source}: initial_state {measurement.initial_state!r} "
                            f"(valid: {', '.join(INITIAL_STATES)})")  # fmt: skip
        if self.initial_state_unknown and (np.any(self.tyre_tau > 0.0) or self.tyre_varies):
            raise DataError(f"{measurement.source}: a record that starts mid-drive (initial "
                            "state unknown) needs spring-only tyres (c_u = 0, held): the tyre "
                            "filter's own initial state is not modelled")  # fmt: skip
        self._setup_kinematics()
        self._setup_grid(window)

    # ---------------------------------------------------------------- data-set-wide precompute

    def _setup_kinematics(self) -> None:
        m = self.measurement
        self.time = np.arange(m.n_steps) * m.dt
        self.z_ddot = m.acceleration
        self.z_dot, self.z = integrate_acceleration(m.acceleration, m.dt, axis=0)
        if m.initial_motion is not None:  # Newmark carries (z0, v0) as z0 + v0 t exactly
            v0, z0 = (np.asarray(a, dtype=float) for a in m.initial_motion)
            self.z_dot = self.z_dot + v0[None, :]
            self.z = self.z + z0[None, :] + self.time[:, None] * v0[None, :]
        self.front = m.front_position()  # (n_steps,)
        # The axles follow the front one in the direction of travel; `travel` is the distance
        # along it (increasing), in which the grid is set up whichever way the vehicle goes.
        self.travel = m.direction * self.front
        self.positions = self.front[None, :] - m.direction * self.vehicle.axle_offsets[:, None]
        L = self.model.bridge.length
        on = (self.positions >= 0.0) & (self.positions <= L)
        steps = np.flatnonzero(on.any(axis=0))
        if steps.size == 0:
            raise DataError(f"{m.source}: no axle is on the bridge during the record")
        # Start one step before the first loaded step, where the bridge is at rest under no
        # load, so that the window reproduces a whole-record integration exactly.
        self.k_start = max(int(steps[0]) - 1, 0)
        self.k_stop = int(steps[-1]) + 1
        window_pos = self.positions[:, self.k_start : self.k_stop]
        self.load_case = MovingLoadCase.from_positions(
            window_pos, L, self.model.bridge.n_elements, m.dt
        )

    def _setup_grid(self, window: tuple[float, float] | None) -> None:
        m = self.measurement
        offsets = self.vehicle.axle_offsets
        # what both axles covered, as travel (s_lo, s_hi) and as positions (x_lo, x_hi)
        s_lo, s_hi = self.travel[0], self.travel[-1] - offsets[-1]
        x_lo, x_hi = sorted((m.direction * s_lo, m.direction * s_hi))
        if window is not None:
            lo, hi = map(float, window)
            if not lo < hi:
                raise DataError(f"window start {lo} must be below its end {hi}")
            if lo < x_lo - 1e-9 or hi > x_hi + 1e-9:
                raise DataError(
                    f"window [{lo}, {hi}] m is outside what both axles covered "
                    f"[{x_lo:.6g}, {x_hi:.6g}] m"
                )
            s_lo, s_hi = sorted((m.direction * lo, m.direction * hi))
        if m.x_front is None:
            grid, lo_idx, weight = self._uniform_taps(s_lo, s_hi)
        else:
            if self.highpass is not None:
                raise DataError("the high-pass filter needs a constant speed (a uniform grid)")
            grid, lo_idx, weight = self._varying_taps(s_lo, s_hi)
        n_taps = weight.shape[-1]
        self.x = self.front[grid]
        self.sample_index = lo_idx  # (n_axles, n_grid): sample of the first tap
        self.sample_weight = weight  # (n_axles, n_grid, n_taps): weight of sample_index + t
        # Only samples taken while that axle is on the bridge carry a bridge profile (y~ = 0
        # elsewhere), and only grid points that use one depend on the bridge parameters.
        n_win = self.k_stop - self.k_start
        L = self.model.bridge.length
        axes = np.arange(lo_idx.shape[0])[:, None, None]
        idx = np.minimum(lo_idx[..., None] + np.arange(n_taps), m.n_steps - 1)
        x = self.positions[axes, idx]
        use = (x >= 0.0) & (x <= L) & (idx >= self.k_start) & (idx < self.k_stop)
        use &= self.sample_weight != 0.0
        self.bridge_points = np.flatnonzero(use.any(axis=(0, 2)))
        # Per axle and bridge point, the taps from the first used one on (the others read zero
        # profiles): the fast solver reads prof[local + t] with weight[t].
        use_b = use[:, self.bridge_points]
        first = np.argmax(use_b, axis=-1)
        t = first[..., None] + np.arange(n_taps)
        inside = t < n_taps
        t = np.minimum(t, n_taps - 1)
        weight = np.take_along_axis(self.sample_weight[:, self.bridge_points] * use_b, t, -1)
        self._grid_local = np.clip(lo_idx[:, self.bridge_points] + first - self.k_start, 0,
                                   n_win - 1)  # fmt: skip
        self._grid_weight = np.ascontiguousarray(weight * inside)
        if self.highpass is not None:
            fs = 1.0 / (m.speed * m.dt)  # samples per metre
            if self.highpass >= 0.5 * fs:
                raise DataError(f"high-pass cut-off {self.highpass} >= Nyquist {0.5 * fs}")
            self._sos = scipy.signal.butter(
                HIGHPASS_ORDER, self.highpass, btype="highpass", fs=fs, output="sos"
            )

    def _uniform_taps(self, s_lo: float, s_hi: float):
        """Constant speed: grid samples, first taps and weights (the same at every point), for
        the stretch s_lo..s_hi of travel."""
        m = self.measurement
        dx = m.speed * m.dt
        offsets = self.vehicle.axle_offsets
        s0 = self.travel[0]
        j0 = int(np.ceil((s_lo - s0) / dx - 1e-9))
        j1 = int(np.floor((s_hi - s0) / dx + 1e-9))
        # Axle i passes grid point x0 + j dx at sample j + offset_i / dx: a whole sample plus a
        # fraction that is the same for every grid point.
        shift = offsets / dx
        base = np.floor(shift + 1e-9).astype(int)
        frac = shift - base
        frac[frac < 1e-9] = 0.0
        n_taps = INTERPOLATION_TAPS if np.any(frac > 0.0) else 1
        first_tap = np.where(frac > 0.0, base - (n_taps // 2 - 1), base)
        taps = np.array([lagrange_weights(f, n_taps) for f in frac])  # (n_axles, n_taps)
        # Keep the grid points whose taps all lie inside the record.
        j0 = max(j0, int(np.max(-first_tap)))
        last_used = first_tap + np.array([np.flatnonzero(t)[-1] for t in taps])
        j1 = min(j1, int(np.min(m.n_steps - 1 - last_used)))
        if j1 < j0:
            raise DataError(f"{m.source}: the axles share no stretch of road")
        grid = np.arange(j0, j1 + 1)
        lo_idx = grid[None, :] + first_tap[:, None]
        weight = np.ascontiguousarray(np.broadcast_to(taps[:, None, :], lo_idx.shape + (n_taps,)))
        return grid, lo_idx, weight

    def _varying_taps(self, s_lo: float, s_hi: float):
        """Varying speed: the grid is the front axle's samples; every other axle reaches each
        grid point between two samples, at a fraction of its own, found on the same quintic
        Lagrange interpolant of the front positions (exact for a constant acceleration)."""
        m = self.measurement
        n_taps = VARYING_INTERPOLATION_TAPS
        front, n, half = self.travel, m.n_steps, n_taps // 2 - 1
        grid = np.flatnonzero((front >= s_lo - 1e-9) & (front <= s_hi + 1e-9))
        idx, wts = [], []
        for offset in self.vehicle.axle_offsets:
            if offset == 0.0:
                first = grid.copy()
                w = np.zeros((grid.size, n_taps))
                w[:, 0] = 1.0
            else:
                first, w = _fractional_taps(front, front[grid] + offset, half)
            idx.append(first)
            wts.append(w)
        lo_idx, weight = np.stack(idx), np.stack(wts)
        single = np.all(weight[..., 1:] == 0.0, axis=-1)  # the front axle: one tap
        last = np.where(single, lo_idx, lo_idx + n_taps - 1)
        keep = np.all((lo_idx >= 0) & (last <= n - 1), axis=0)
        if not np.any(keep):
            raise DataError(f"{m.source}: the axles share no stretch of road")
        sl = slice(int(np.argmax(keep)), int(keep.size - np.argmax(keep[::-1])))
        if not np.all(keep[sl]):
            raise DataError(f"{m.source}: the front axle positions do not increase")
        return grid[sl], np.ascontiguousarray(lo_idx[:, sl]), np.ascontiguousarray(weight[:, sl])

    def resample(self, signal: np.ndarray) -> np.ndarray:
        """Per-axle time signals (..., n_axles, n_steps) on the grid: (..., n_axles, n_grid)."""
        return interpolate_taps(signal, self.sample_index, self.sample_weight)

    # ---------------------------------------------------------------- vehicle-dependent part

    def _vehicles(self, values: dict[str, np.ndarray], n_sets: int) -> list[VehicleModel]:
        if not values:
            return [self.vehicle]
        return [
            build_vehicle(self.space.vehicle_config({k: float(v[s]) for k, v in values.items()}))
            for s in range(n_sets)
        ]

    @staticmethod
    def _contact_coefficients(vehicles: Sequence[VehicleModel], rows: np.ndarray):
        """Rows [M | C | K] of the given DOFs per vehicle, (n_v, len(rows), 3 n_dof)."""
        return np.stack([np.hstack([v.M[rows], v.C[rows], v.K[rows]]) for v in vehicles])

    @cached_property
    def _motion(self) -> np.ndarray:
        """[z''; z'; z] stacked by channel, (3 n_dof, n_steps): M, C, K rows act on it."""
        return np.ascontiguousarray(np.hstack([self.z_ddot, self.z_dot, self.z]).T)

    def vehicle_terms(
        self, vehicles: Sequence[VehicleModel]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Input profiles u (n_v, n_axles, n_steps), contact forces P (same) and engine force
        (n_v, n_steps) for each vehicle, over the whole record."""
        rows = np.asarray(vehicles[0].contact_dof)
        # Row 0 is the body's vertical equation, whose right-hand side is the engine force.
        coef = self._contact_coefficients(vehicles, np.r_[rows, 0])
        lhs = (coef.reshape(-1, coef.shape[-1]) @ self._motion).reshape(coef.shape[:2] + (-1,))
        k = np.stack([v.contact_k for v in vehicles])[:, :, None]
        c = np.stack([v.contact_c for v in vehicles])[:, :, None]
        W = np.stack([v.static_loads for v in vehicles])[:, :, None]
        u = tyre_filter(lhs[:, :-1] / k, c[..., 0] / k[..., 0], self.measurement.dt)
        P = W + lhs[:, :-1] - k * self.z[:, rows].T[None]
        if np.any(c):
            P = P - c * self.z_dot[:, rows].T[None]
        f = lhs[:, -1] / np.array([v.engine_vector[0] for v in vehicles])[:, None]
        return u, P, f

    @cached_property
    def _motion_on_grid(self) -> np.ndarray:
        """The motion resampled at each axle's grid samples, (n_axles, 3 n_dof, n_grid); through
        each axle's tyre filter (nominal tyre) where it damps: the filter is linear, so the
        contact row of the filtered motion is the filtered contact row."""
        motion = self._motion
        shape = (motion.shape[0], self.vehicle.n_axles, motion.shape[1])
        per_axle = np.broadcast_to(motion[:, None], shape)
        if np.any(self.tyre_tau):
            per_axle = tyre_filter(per_axle, np.broadcast_to(self.tyre_tau, shape[:2]),
                                   self.measurement.dt)  # fmt: skip
        return np.ascontiguousarray(self.resample(per_axle).swapaxes(0, 1))

    @cached_property
    def _motion_window(self) -> np.ndarray:
        """The motion over the on-bridge window, (3 n_dof, n_window), contiguous."""
        return np.ascontiguousarray(self._motion[:, self.k_start : self.k_stop])

    def bridge_inputs(
        self, vehicles: Sequence[VehicleModel]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the bridge-dependent part of J needs from each vehicle, computed only where
        it is used: e0 = u_1 - u_2 on the grid (n_v, n_grid); the part of J at the grid points
        that no axle on the bridge touches (n_v,); the contact forces over the on-bridge
        window (n_v, n_axles, n_window)."""
        rows = np.asarray(vehicles[0].contact_dof)
        coef = self._contact_coefficients(vehicles, rows)  # (n_v, n_axles, 3 n_dof)
        k = np.stack([v.contact_k for v in vehicles])
        c = np.stack([v.contact_c for v in vehicles])
        W = np.stack([v.static_loads for v in vehicles])
        if np.all(c / k == self.tyre_tau):
            mg = self._motion_on_grid
            u_grid = [coef[:, i] @ mg[i] / k[:, i, None] for i in range(rows.size)]
        else:  # tyre filters of their own: filter each vehicle's contact rows in time
            g = (coef.reshape(-1, coef.shape[-1]) @ self._motion).reshape(coef.shape[:2] + (-1,))
            u = self.resample(tyre_filter(g / k[..., None], c / k, self.measurement.dt))
            u_grid = [u[:, i] for i in range(rows.size)]
        e0 = u_grid[0] - u_grid[1]
        # Summed over the off-bridge points themselves: the difference of the whole sum and the
        # bridge part cancels to the rounding of the whole sum (2^-70 where J(truth) is 1e-29).
        off = np.sum(e0[:, ~self._bridge_mask] ** 2, axis=-1)
        mw = self._motion_window
        lhs = (coef.reshape(-1, coef.shape[-1]) @ mw).reshape(coef.shape[:2] + (-1,))
        # The tyre terms k z_c + c z_c', z_c and z_c' rows 2 n_dof + c and n_dof + c of the
        # stacked motion.
        P = W[:, :, None] + lhs - k[:, :, None] * mw[2 * self.vehicle.n_dof + rows][None]
        if np.any(c):
            P = P - c[:, :, None] * mw[self.vehicle.n_dof + rows][None]
        return e0, off, np.ascontiguousarray(P)

    @cached_property
    def _nominal_bridge_inputs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.bridge_inputs([self.vehicle])

    @cached_property
    def _vehicle_rows(self) -> VehicleRows:
        """Contact rows of a batch of vehicles from the free vehicle values (linear)."""
        names = self.space.vehicle_names
        return VehicleRows(
            lambda values: build_vehicle(self.space.vehicle_config(values)),
            {n: getattr(self.model.vehicle, n) for n in names},
        )

    @cached_property
    def _vehicle_signals(self):
        """Per axle, the signals that a batch of vehicles combines (all linear in the free
        values): k_i u_i on the grid and P_i - W_i... over the window, nominal and per unit
        change of each free value (only the non-zero ones)."""
        rows = self._vehicle_rows
        mg, mw = self._motion_on_grid, self._motion_window
        n_dof = self.vehicle.n_dof
        if self.tyre_varies:
            raise DataError("the batch path of the vehicle parameters needs fixed tyre filters "
                            "(c_u and its k_u held): use InverseProblem.residual")  # fmt: skip
        out = []
        for i, dof in enumerate(self.vehicle.contact_dof):
            z_c = mw[2 * n_dof + dof]

            def signals(coef, k, W, i=i, z_c=z_c):
                return coef[i] @ mg[i], W[i] + coef[i] @ mw - k[i] * z_c

            base = signals(*rows.base)
            c_i = float(self.vehicle.contact_c[i])
            if c_i:  # the tyre damper's c z_c' (the damping is held: the same in every set)
                base = (base[0], base[1] - c_i * mw[n_dof + dof])
            names = [n for n in rows.names if np.any(rows.slopes[n][0][i] != 0.0)
                     or rows.slopes[n][2][i] != 0.0]  # fmt: skip
            slopes = [signals(*rows.slopes[n]) for n in names]
            out.append((names, np.stack([base[0]] + [g for g, _ in slopes]),
                        np.stack([base[1]] + [w for _, w in slopes])))  # fmt: skip
        return out

    def batch_inputs(
        self, values: dict[str, np.ndarray], full: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`bridge_inputs` for free vehicle values (n_sets each), without a VehicleModel per
        set: e0 on the grid (full) or at the bridge points, J off the bridge, the contact
        forces over the window (see `_road_terms`). Each axle's k_i u_i and P_i are the
        nominal signal plus the change of each free value times its unit signal."""
        coef, P = self._road_terms(values)
        if full:
            e0, off = road_difference(coef, self._grid_signals, self._bridge_mask, True)
            return e0, off, P
        # Off the bridge e0 = B coef with B = Q R (thin QR, once), so its sum of squares is
        # |R coef|^2: only the bridge points are formed (to round-off, as the direct sum).
        e0, _ = road_difference(coef, self._bridge_signals, self._all_bridge, False)
        return e0, np.sum((coef @ self._off_bridge_r.T) ** 2, axis=1), P

    def _road_terms(self, values: dict[str, np.ndarray]):
        """(coef (n_sets, n_terms), P) of `batch_inputs`: e0 on the grid is coef @
        _grid_signals.T; the contact forces over the window as `LoadTerms` for the fast
        solver (formed per step in its kernel), else (n_sets, n_axles, n_window)."""
        n = len(next(iter(values.values())))
        rows = self._vehicle_rows
        k = np.broadcast_to(rows.base[1], (n, rows.base[1].size)).copy()
        for name, v in values.items():
            k += (np.asarray(v, float) - rows.nominal[name])[:, None] * rows.slopes[name][1]
        coefs = []
        weight = np.zeros((n,) + self._load_signals.shape[:2])
        for i, (names, _, _) in enumerate(self._vehicle_signals):
            c = weight[:, i, : 1 + len(names)]
            c[:, 0] = 1.0
            for j, name in enumerate(names):
                c[:, 1 + j] = values[name] - rows.nominal[name]
            coefs.append(c * ((1.0 if i == 0 else -1.0) / k[:, i, None]))
        P = LoadTerms(weight, self._load_signals)
        return np.hstack(coefs), (P if self.solver == "fast" else P.dense())

    @cached_property
    def _load_signals(self) -> np.ndarray:
        """The axles' window signals of `_vehicle_signals`, zero-padded to one number of
        terms, (n_axles, n_terms, n_window)."""
        sig = [s[2] for s in self._vehicle_signals]
        out = np.zeros((len(sig), max(s.shape[0] for s in sig), sig[0].shape[1]))
        for i, s in enumerate(sig):
            out[i, : s.shape[0]] = s
        return out

    def vehicle_free_residual(self, theta: np.ndarray):
        """Vehicle parameters free, for the whitened likelihood: (phys, e at the bridge points
        (n_sets, bridge_points.size), NaN rows for non-physical sets; coef (n_sets, n_terms))
        with the residual elsewhere on the grid coef @ _grid_signals.T (it does not depend on
        the bridge), so that the whole residual is never stored."""
        phys = self.space.physical(theta)
        coef, P = self._road_terms(phys.vehicle)
        e0, _ = road_difference(coef, self._bridge_signals, self._all_bridge, False)
        e = mismatch_residual(
            self.load_case, P, phys.EI, phys.rhoA, phys.damping_ratio, self._grid(e0),
            k_rot=self._k_rot_of(phys),
        )  # fmt: skip
        e[~phys.valid] = np.nan
        return phys, e, coef

    @cached_property
    def _off_bridge_r(self) -> np.ndarray:
        """R of the thin QR of the grid signals off the bridge, (n_terms, n_terms)."""
        return np.linalg.qr(self._grid_signals[~self._bridge_mask], mode="r")

    @cached_property
    def _bridge_signals(self) -> np.ndarray:
        return np.ascontiguousarray(self._grid_signals[self.bridge_points])

    @cached_property
    def _all_bridge(self) -> np.ndarray:
        return np.ones(self.bridge_points.size, dtype=np.bool_)

    @cached_property
    def bridge_column(self) -> np.ndarray:
        """(n_grid,) int: each grid point's column among the bridge points, -1 off them."""
        column = np.full(self.x.size, -1, dtype=np.int64)
        column[self.bridge_points] = np.arange(self.bridge_points.size)
        return column

    @cached_property
    def _grid_signals(self) -> np.ndarray:
        """The axles' grid signals side by side, (n_grid, n_terms)."""
        return np.ascontiguousarray(np.vstack([s[1] for s in self._vehicle_signals]).T)

    @cached_property
    def _bridge_mask(self) -> np.ndarray:
        mask = np.zeros(self.x.size, dtype=np.bool_)
        mask[self.bridge_points] = True
        return mask

    # ---------------------------------------------------------------- unknown initial state

    @property
    def initial_state_unknown(self) -> bool:
        """True for a record that starts mid-drive (docs/model.md section 9a)."""
        return self.measurement.initial_state == "unknown"

    @cached_property
    def initial_state_basis(self) -> np.ndarray:
        """(2 n_dof, r) the initial states (v0; z0 per channel, m/s and m) whose effect on the
        residual the likelihood marginalises: a fixed basis of the complement of the rigid-body
        states that leave R_1 - R_2 unchanged for every theta (docs/model.md section 9a): the
        vehicle lifted as a whole (both roads shift alike), and at a constant speed the vehicle
        on a tilted road (z0 = -s x_c, v0 = s v for each DOF c at x_c behind the front axle).

        Its first `n_unloaded_states` columns move each axle's body and wheel together (no
        suspension force: they shift the roads, not the bridge's load, and their columns do not
        depend on theta); the others are each axle's wheel alone (suspension deflection and
        rate). Orthonormal in (v0 T, z0), T the record's duration, within each group."""
        import scipy.linalg

        m, n_dof = self.measurement, self.vehicle.n_dof
        T = max(m.dt * (m.n_steps - 1), m.dt)
        scale = np.r_[np.full(n_dof, T), np.ones(n_dof)]  # (v0; z0) -> (v0 T; z0)
        # the half car's DOFs z_s1, z_s2, z_u1, z_u2 lie at the front, rear, front, rear axle
        axle = np.array([0, 1, 0, 1])
        behind = self.vehicle.axle_offsets[axle]
        rigid = np.zeros((2 * n_dof, 4))  # each axle's body and wheel together: z0, then v0
        for i in range(2):
            rigid[n_dof + np.flatnonzero(axle == i), i] = 1.0
            rigid[np.flatnonzero(axle == i), 2 + i] = 1.0
        null = [np.r_[np.zeros(n_dof), np.ones(n_dof)]]
        if m.x_front is None:
            null.append(np.r_[m.speed * np.ones(n_dof), -behind])
        N = np.array(null).T * scale[:, None]
        R = rigid * scale[:, None]
        # the rigid states' span less the null states, then the wheels alone (z0, v0 of z_u)
        within = scipy.linalg.null_space(N.T @ R)  # coefficients of R orthogonal to N
        unloaded = scipy.linalg.orth(R @ within)
        wheels = np.zeros((2 * n_dof, 4))
        for j, dof in enumerate(self.vehicle.contact_dof):
            wheels[n_dof + dof, j] = 1.0
            wheels[dof, 2 + j] = 1.0
        return np.hstack([unloaded, wheels]) / scale[:, None]

    @property
    def n_unloaded_states(self) -> int:
        """How many of `initial_state_basis`'s columns put no load on the bridge (first)."""
        return self.initial_state_basis.shape[1] - 2 * self.vehicle.n_axles

    @cached_property
    def _initial_state_problems(self) -> list[InverseProblem]:
        """One problem per basis state: the data's map with that initial state added."""
        n_dof = self.vehicle.n_dof
        out = []
        for b in self.initial_state_basis.T:
            m = dataclasses.replace(self.measurement, initial_state="rest",
                                    initial_motion=(b[:n_dof], b[n_dof:]))  # fmt: skip
            out.append(InverseProblem(m, self.model, self.space.names, **self._options))
        return out

    @cached_property
    def unloaded_state_columns(self) -> np.ndarray:
        """(n_grid, n_unloaded_states) the residual's change per unit of each unloaded basis
        state: the same for every theta (no bridge load, u = z on both axles for any vehicle)."""
        nominal = self.space.nominal()[None, :]
        e = self.residual(nominal)[0]
        probs = self._initial_state_problems[: self.n_unloaded_states]
        return np.stack([p.residual(nominal)[0] - e for p in probs], axis=-1)

    def initial_state_columns(
        self, theta: np.ndarray, e: np.ndarray, loaded_only: bool = False
    ) -> np.ndarray:
        """(n_sets, n_grid, r) the change of the residual per unit of each basis initial
        state (`initial_state_basis`), given e = residual(theta): the map is affine in the
        motion, so each column is the residual with that state added, less e (exact). The
        unloaded columns are `unloaded_state_columns` (left out with loaded_only)."""
        loaded = [p.residual(theta) - e
                  for p in self._initial_state_problems[self.n_unloaded_states :]]  # fmt: skip
        if not loaded_only:
            fixed = self.unloaded_state_columns
            fixed = np.broadcast_to(fixed, e.shape + fixed.shape[-1:])
            return np.concatenate([fixed, np.stack(loaded, axis=-1)], axis=-1)
        return np.stack(loaded, axis=-1)

    # ---------------------------------------------------------------- objective

    @cached_property
    def k_rot(self) -> np.ndarray | None:
        """The model's support springs (k_rot1, k_rot2) in N m/rad for the bridge solvers;
        None for a simply supported bridge (the solvers' own default)."""
        b = self.model.bridge
        return None if b.k_rot1 == 0.0 and b.k_rot2 == 0.0 else np.array([b.k_rot1, b.k_rot2])

    def _k_rot_of(self, phys) -> np.ndarray | None:
        """The support springs of a batch: per set where one is free, else the model's."""
        return self.k_rot if phys.k_rot is None else phys.k_rot

    # ---------------------------------------------------------------- free sensor parameters

    def with_free(self, free: Sequence[str]) -> InverseProblem:
        """The map of the same record, model and options with other parameters free."""
        return InverseProblem(self.recorded, self.model, free, **self._options)

    def sensor_problem(self, values: dict[str, float]) -> InverseProblem:
        """The map of the record under given sensor values (gains, speed_scale, delay_body;
        physical), the other parameters free as here; cached (samplers revisit values).

        At a free speed_scale the grid is the front axle's samples that both axles cover at
        any speed in `SPEED_SCALE_RANGE` (a fixed window in samples), so that every set has
        the same number of grid points."""
        key = tuple(sorted(values.items()))
        if key not in self._sensor_problems:
            if len(self._sensor_problems) > 64:
                self._sensor_problems.clear()
            sensor = dataclasses.replace(self.model.measurement, **values)
            model = dataclasses.replace(self.model, measurement=sensor)
            rest = [n for n in self.space.names if n not in self.space.sensor_names]
            options = dict(self._options)
            if "speed_scale" in values:
                options["window"] = self._speed_window(values["speed_scale"])
            self._sensor_problems[key] = InverseProblem(self.recorded, model, rest, **options)
        return self._sensor_problems[key]

    def _speed_window(self, speed_scale: float) -> tuple[float, float]:
        """The window of a free speed_scale: the grid samples j0..j1 that both axles cover at
        the slowest speed of the range (its rear axle reaches the farthest sample), as
        positions at this speed_scale (mid-way between samples: no rounding at the ends)."""
        if self._options["window"] is not None or self.recorded.x_front is not None:
            raise DataError("speed_scale free: for a constant speed without a window")
        m = self.recorded
        dx = m.speed * m.dt * SPEED_SCALE_RANGE[0] * float(self.model.measurement.speed_scale)
        rear = int(np.ceil(self.vehicle.axle_offsets[-1] / dx)) + INTERPOLATION_TAPS
        j0, j1 = INTERPOLATION_TAPS, m.n_steps - 1 - rear
        if j1 <= j0:
            raise DataError(f"{m.source}: the record is too short for speed_scale free")
        step = m.speed * speed_scale * m.dt
        lo, hi = (m.x0 + m.direction * step * (j + 0.5) for j in (j0 - 1, j1))
        return (min(lo, hi), max(lo, hi))

    def sensor_sets(self, theta: np.ndarray):
        """Per set: its sensor problem and the set of the other parameters, (n_rest,)."""
        theta = self.space.as_batch(theta)
        names = self.space.sensor_names
        cols = [self.space.names.index(n) for n in names]
        rest = [i for i in range(len(self.space.names)) if i not in cols]
        phys = self.space.physical(theta)
        for b in range(theta.shape[0]):
            if not phys.valid[b]:
                yield b, None, theta[b, rest]
                continue
            values = {n: float(phys.sensor[n][b]) for n in names}
            yield b, self.sensor_problem(values), theta[b, rest]

    def _by_sensor_set(self, theta: np.ndarray, method: str, bad: float) -> np.ndarray:
        """`method` of each set's sensor problem, stacked; rows of `bad` for invalid sets."""
        rows = [(b, None if sub is None else getattr(sub, method)(t[None, :])[0])
                for b, sub, t in self.sensor_sets(theta)]  # fmt: skip
        shapes = {np.shape(r) for _, r in rows if r is not None}
        if len(shapes) > 1:
            raise DataError(f"{method}: the grid changes with speed_scale: use objective")
        shape = shapes.pop() if shapes else ()
        return np.stack([np.full(shape, bad) if r is None else r for _, r in rows])

    def _split(self, theta: np.ndarray, full: bool = True):
        """Physical values of theta and the vehicle part of the map (see bridge_inputs); e0 on
        the whole grid (full) or at the bridge points."""
        phys = self.space.physical(theta)
        if phys.vehicle and self.tyre_varies:
            return phys, *self._per_vehicle_inputs(phys, full)
        if phys.vehicle:
            return phys, *self.batch_inputs(phys.vehicle, full)
        e0, off, P = self._nominal_bridge_inputs
        return phys, (e0 if full else self._nominal_e0_bridge), off, P

    def _per_vehicle_inputs(self, phys, full: bool):
        """`bridge_inputs` of one vehicle per set (tyre filters that change from set to set);
        non-physical sets take the nominal vehicle (their rows are NaN later)."""
        values = {name: np.where(phys.valid, v, getattr(self.model.vehicle, name))
                  for name, v in phys.vehicle.items()}  # fmt: skip
        e0, off, P = self.bridge_inputs(self._vehicles(values, phys.valid.size))
        return (e0 if full else np.ascontiguousarray(e0[:, self.bridge_points])), off, P

    @cached_property
    def _nominal_e0_bridge(self) -> np.ndarray:
        return np.ascontiguousarray(self._nominal_bridge_inputs[0][:, self.bridge_points])

    def _grid(self, e0_bridge: np.ndarray) -> ResidualGrid:
        return ResidualGrid(
            e0=e0_bridge, index=self._grid_local, weight=self._grid_weight,
            sign=np.array([1.0, -1.0]),
        )  # fmt: skip

    def residual(self, theta: np.ndarray) -> np.ndarray:
        """R_1 - R_2 on the grid (filtered when a high-pass is set), (n_sets, n_grid).

        Non-physical parameter sets give rows of NaN.
        """
        if self.space.sensor_names:
            return self._by_sensor_set(theta, "residual", np.nan)
        phys, e0, _, P = self._split(theta)
        n_sets = phys.EI.shape[0]
        # With free vehicle values e0 is a new (n_sets, n_grid) array: fill it in place.
        e = e0 if phys.vehicle else np.broadcast_to(e0, (n_sets, e0.shape[-1])).copy()
        pts = self.bridge_points
        if self.solver == "fast":
            grid = self._grid(e[:, pts] if phys.vehicle else self._nominal_e0_bridge[0])
            e[:, pts] = mismatch_residual(
                self.load_case,
                P,
                phys.EI,
                phys.rhoA,
                phys.damping_ratio,
                grid,
                k_rot=self._k_rot_of(phys),
            )
        else:
            e[:, pts] -= self._grid_contribution(self._profiles(phys, P))
        return self._finish_residual(e, phys.valid)

    def bridge_residual(self, theta: np.ndarray) -> np.ndarray:
        """R_1 - R_2 at the bridge-dependent grid points only, (n_sets, bridge_points.size).

        The lean path of `residual` for the whitened likelihood (no high-pass filter): the rest
        of the grid does not move with the bridge parameters. NaN rows for non-physical sets.
        """
        if self.space.sensor_names:
            return self._by_sensor_set(theta, "bridge_residual", np.nan)
        if self.highpass is not None or self.solver != "fast":
            return self.residual(theta)[:, self.bridge_points]
        phys, e0_bridge, _, P = self._split(theta, full=False)
        e = mismatch_residual(
            self.load_case, P, phys.EI, phys.rhoA, phys.damping_ratio,
            self._grid(e0_bridge if phys.vehicle else e0_bridge[0]), k_rot=self._k_rot_of(phys),
        )  # fmt: skip
        e[~phys.valid] = np.nan
        return e

    def _profiles(self, phys, P_window: np.ndarray) -> np.ndarray:
        """Bridge profiles y~_i over the on-bridge window with the chosen solver."""
        solve = bridge_profiles if self.solver == "fast" else bridge_profiles_reference
        return solve(
            self.load_case,
            P_window,
            phys.EI,
            phys.rhoA,
            phys.damping_ratio,
            k_rot=self._k_rot_of(phys),
        )

    def _finish_residual(self, e: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """NaN rows for non-physical sets, then the optional high-pass filter."""
        e[~valid] = np.nan
        if self.highpass is not None:
            e = scipy.signal.sosfiltfilt(self._sos, e, axis=-1)
        return e

    def _grid_contribution(self, yt: np.ndarray) -> np.ndarray:
        """sum_i sign_i y~_i interpolated at the bridge-dependent grid points."""
        vals = interpolate_taps(yt, self._grid_local, self._grid_weight)
        return vals[:, 0] - vals[:, 1]

    def objective(self, theta: np.ndarray) -> np.ndarray:
        """J(theta) for a batch (n_sets, n_free) -> (n_sets,); +inf for non-physical sets.
        The batch's sets run on every core (`vbi_bayes.threads`: the same J whatever the
        thread count)."""
        return map_batch(self._objective, np.atleast_2d(np.asarray(theta, dtype=float)))

    def _objective(self, theta: np.ndarray) -> np.ndarray:
        if self.space.sensor_names:
            return self._by_sensor_set(theta, "_objective", np.inf)
        if self.highpass is not None or self.solver != "fast":
            e = self.residual(theta)
            J = np.sum(e * e, axis=-1)
            return np.where(np.isfinite(J), J, np.inf)
        # Fused path: J = (part off the bridge, fixed per vehicle) + (bridge-dependent part).
        phys, e0_bridge, off, P = self._split(theta, full=False)
        J = off + mismatch_objective(
            self.load_case, P, phys.EI, phys.rhoA, phys.damping_ratio,
            self._grid(e0_bridge if phys.vehicle else e0_bridge[0]), k_rot=self._k_rot_of(phys),
        )  # fmt: skip
        return np.where(phys.valid & np.isfinite(J), J, np.inf)

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        return self.objective(theta)

    # ---------------------------------------------------------------- full outputs

    def roads(self, theta: np.ndarray) -> RoadEstimate:
        """Back-calculated roads, residual, J and engine force for a batch of sets."""
        if self.space.sensor_names:
            raise DataError("roads: one sensor value at a time (`sensor_problem(values)`)")
        phys = self.space.physical(theta)
        n_sets = phys.EI.shape[0]
        vehicles = self._vehicles(phys.vehicle, n_sets)
        u, P, f = self.vehicle_terms(vehicles)
        y_full = np.zeros((n_sets, self.vehicle.n_axles, self.measurement.n_steps))
        y_full[:, :, self.k_start : self.k_stop] = self._profiles(
            phys, P[:, :, self.k_start : self.k_stop]
        )
        road = self.resample(u - y_full)
        residual = self._finish_residual(road[:, 0] - road[:, 1], phys.valid)
        J = np.where(np.isfinite(residual).all(-1), np.sum(residual**2, axis=-1), np.inf)
        return RoadEstimate(self.x, road, residual, J, np.broadcast_to(f, (n_sets, f.shape[-1])),
                            self.time)  # fmt: skip
