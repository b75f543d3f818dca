"""The whitened likelihood (the default): the residual under the sensor-noise model itself.

Sensor noise, independent per sample and channel with standard deviation sigma (m/s^2),
enters the inverse map linearly: each axle's input profile is u_i = row_ci(M a + C v + K z) /
k_i with v, z the Newmark integrals of the noisy accelerations a. The residual noise is
therefore the output of a linear state-space model driven by white noise (integrator states
of each channel, the rear axle delayed by the wheelbase), and its exact Gaussian likelihood
follows from a Kalman filter's prediction-error decomposition: Q = sum_g nu_g^2 / s_g,
logdet = sum_g log s_g. `noise.banded` evaluates it as a banded recursion on the second
difference of e (a few multiply-adds per grid point, sets side by side); `noise.kalman` is
the plain filter. At a varying speed the rear axle's samples and weights change along the
grid, and `noise.varying` runs the same filter with a transition and an observation per grid
point. Through a damped tyre (c_u > 0) the input profile is an IIR filter of the contact row
(docs/model.md section 9), which the banded recursion (finite support) cannot carry: the
likelihood then runs the time-varying filter of `noise.varying` on the whole residual, with
the tyre filter's state in the noise state space (`noise.kalman`), exact, at any speed, and
per vehicle when vehicle parameters are free. The covariance depends on the vehicle only:
the bridge's share of the noise (noise in the contact force through the bridge response) is
neglected;
`tests/unit/likelihood/test_likelihood.py` checks that it is below 1e-6 of the total. Other
noise models (an sd per channel, AR(1) noise, ...) are `likelihood.noise_hyper`'s.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.identify.inverse import InverseProblem
from vbi_bayes.likelihood.base import Likelihood
from vbi_bayes.likelihood.sensor_interpolated import interpolated_sensor_q
from vbi_bayes.noise.banded import (
    STEADY_TOLERANCE,
    BandedNoiseModel,
    NoiseGram,
    whitened_mahalanobis_batch,
)
from vbi_bayes.noise.layout import NoiseLayout, axle_coefficients
from vbi_bayes.noise.tyre_banded import TyreBandedGram, tyre_banded_terms
from vbi_bayes.noise.varying import VaryingKalmanNoiseModel
from vbi_bayes.physics.newmark import tyre_filter_gain
from vbi_bayes.physics.vehicle import VehicleModel

__all__ = ["WhitenedLikelihood", "WhitenedNoiseModel"]

#: The whitened likelihood's noise model of one vehicle (exact, banded).
WhitenedNoiseModel = BandedNoiseModel
#: The paths with free sensor parameters: interpolated over the noise's scales where it applies, or
#: each set's own map and noise model (the reference).
SENSOR_PATHS = ("fast", "reference")


class WhitenedLikelihood(Likelihood):
    """Gaussian residual with the covariance implied by white sensor noise (the default)."""

    kind = "whitened"
    sigma_units = "m/s^2"

    def __init__(
        self,
        problem: InverseProblem,
        sigma: float | str | None = None,
        exact_vehicle_noise: bool = False,
        channel_scales: np.ndarray | None = None,
        noise_model: str = "channels",
        sensor_path: str = "fast",
    ):
        """channel_scales: the sensor noise sd of each vehicle channel (n_dof,), relative to
        sigma (with sigma = 1.0: in m/s^2), for the vehicle-free path (the plug-in of a noise
        model of white channels, `noise_model`: 'channels' or a registered one, the name
        `describe` gives); default the same on every channel. sensor_path: with free channel
        gains or delay_body, "fast" (`likelihood.sensor_interpolated`, where it applies) or
        "reference" (each set's own map and noise model, the slow reference)."""
        if sensor_path not in SENSOR_PATHS:
            raise ConfigError(f"sensor_path: {sensor_path!r} (valid: {', '.join(SENSOR_PATHS)})")
        if problem.highpass is not None:
            raise ConfigError(
                "the whitened likelihood models the noise drift itself: use it without a "
                "high-pass filter"
            )
        super().__init__(problem, sigma)
        self._models: dict[tuple, WhitenedNoiseModel] = {}
        self._sensor_likelihoods: dict[int, tuple[InverseProblem, WhitenedLikelihood]] = {}
        self._tyre_gram: TyreBandedGram | None = None  # damped tyres, vehicle free: below
        self._options = {"exact_vehicle_noise": exact_vehicle_noise,
                         "channel_scales": channel_scales, "noise_model": noise_model,
                         "sensor_path": sensor_path}  # fmt: skip
        # A record that starts mid-drive: its initial states marginalised (`_marginal_terms`)
        # on whitened vectors, per vehicle where vehicle parameters are free.
        self.initial_state_unknown = problem.initial_state_unknown
        if problem.space.sensor_names:  # each set's own map (`_sensor_terms`)
            if self.initial_state_unknown:
                raise ConfigError(
                    f"free {', '.join(problem.space.sensor_names)}: not with a record that "
                    "starts mid-drive (initial state unknown)"
                )
            nominal = self._sensor_likelihood(problem.sensor_problem(
                {n: float(problem.space.physical(problem.space.nominal()).sensor[n][0])
                 for n in problem.space.sensor_names}))  # fmt: skip
            self.damped_tyres, self.varying = nominal.damped_tyres, nominal.varying
            self.exact_vehicle_noise = nominal.exact_vehicle_noise
            self.channel_scales, self.noise_model = nominal.channel_scales, noise_model
            self._nominal = nominal._nominal
            # Channel gains or delay_body free (at a constant speed, spring-only tyres, no
            # vehicle parameter, the fast bridge solver): Q interpolated over the noise's
            # scales, exact to 4e-11 (`sensor_interpolated`).
            self._fast_sensor = None
            if sensor_path == "fast" and channel_scales is None:
                self._fast_sensor = interpolated_sensor_q(problem)
            return
        # At a varying speed the layout changes along the grid, and through a damped tyre the
        # noise passes an IIR filter: the time-varying Kalman filter (exact; vehicle
        # parameters free take the per-vehicle path below).
        self.damped_tyres = bool(np.any(problem.tyre_tau > 0.0) or problem.tyre_varies)
        self.varying = problem.measurement.x_front is not None or self.damped_tyres
        self._model_class = VaryingKalmanNoiseModel if self.varying else WhitenedNoiseModel
        if self.initial_state_unknown and channel_scales is not None:
            raise ConfigError("channel_scales: not with a record that starts mid-drive "
                              "(initial state unknown)")  # fmt: skip
        self.exact_vehicle_noise = exact_vehicle_noise or self.varying or self.initial_state_unknown
        if channel_scales is not None and (
            self.exact_vehicle_noise or not problem.space.vehicle_names
        ):
            raise ConfigError(
                "channel_scales: for vehicle parameters free at a constant speed only (the "
                "bridge-only plug-in is noise_hyper.PluginNoiseLikelihood)"
            )
        # A channel with noise sd s enters like unit noise through coefficients s h.
        n_dof = problem.vehicle.n_dof
        scales = np.ones(n_dof) if channel_scales is None else np.asarray(channel_scales, float)
        if scales.shape != (n_dof,) or not np.all(scales > 0):
            raise ConfigError(f"channel_scales: {n_dof} positive values, one per channel")
        self.channel_scales = scales
        self.noise_model = noise_model
        self._nominal = self._model_class(problem, problem.vehicle)
        # Damped tyres and vehicle parameters free at a constant speed: each set's noise
        # factor banded through its own tyre filters (`noise.tyre_banded`, exact for the
        # residual less its first grid points), unless the Kalman filter per vehicle is asked.
        if (self.damped_tyres and problem.measurement.x_front is None and not exact_vehicle_noise
                and problem.space.vehicle_names and not self.initial_state_unknown):  # fmt: skip
            self._tyre_gram = TyreBandedGram.build(NoiseLayout.from_problem(problem))
            self._axle_columns()
        if self.varying or self.initial_state_unknown:
            return
        # Vehicle parameters free: the noise factor of every set from the banded recursion
        # (`whitened_mahalanobis_batch`, to VEHICLE_NOISE_TOLERANCE), or exactly from a Kalman
        # filter per vehicle (slow: for checks).
        self._gram = NoiseGram.build(self._nominal.layout)
        self._axle_columns()
        if not problem.space.vehicle_names:
            pts = problem.bridge_points
            g0, g1 = int(pts[0]), int(pts[-1]) + 1
            fixed = problem.residual(problem.space.nominal()[None, :])[0]
            self._nominal.condition_on(fixed, g0, g1)
            self._contiguous = pts.size == g1 - g0
            self._fixed_stretch = fixed[g0:g1]
            self._pts_in_stretch = pts - g0

    def _axle_columns(self) -> None:
        """Per axle, the columns of its channels' (a, v, z) in the contact rows and their noise
        scales (the vehicle-free banded paths form each set's coefficients h from them)."""
        problem, n_dof = self.problem, self.problem.vehicle.n_dof
        ch_f, _, ch_r, _ = axle_coefficients(problem.vehicle)
        self._h_columns = [
            np.stack([ch, n_dof + ch, 2 * n_dof + ch], axis=-1) for ch in (ch_f, ch_r)
        ]
        map_scales = self.channel_scales * problem.channel_noise_scale  # sensor gains, ...
        self._axle_scales = [map_scales[ch][None, :, None] for ch in (ch_f, ch_r)]

    def describe(self) -> str:
        if self.sigma == 1.0 and np.any(self.channel_scales != 1.0):
            sds = ", ".join(f"sigma_{c} = {s:.4g}" for c, s in zip(
                self.problem.vehicle.dof_names, self.channel_scales, strict=True))  # fmt: skip
            return f"whitened, noise model {self.noise_model} ({sds})"
        return super().describe()

    def _model_for(self, vehicle: VehicleModel) -> WhitenedNoiseModel:
        """The noise model of a vehicle, cached by its matrices (samplers revisit sets)."""
        key = (vehicle.M.tobytes(), vehicle.C.tobytes(), vehicle.K.tobytes())
        if key not in self._models:
            if len(self._models) > 256:
                self._models.clear()
            self._models[key] = self._model_class(self.problem, vehicle)
        return self._models[key]

    def _sensor_likelihood(self, sub: InverseProblem) -> WhitenedLikelihood:
        """The likelihood of one sensor problem (cached with it)."""
        key = id(sub)  # the entry holds sub: its id is not reused while it is cached
        if key not in self._sensor_likelihoods or self._sensor_likelihoods[key][0] is not sub:
            if len(self._sensor_likelihoods) > 64:
                self._sensor_likelihoods.clear()
            lik = WhitenedLikelihood(sub, self.sigma, **self._options)
            self._sensor_likelihoods[key] = (sub, lik)
        return self._sensor_likelihoods[key][1]

    def _sensor_terms(self, theta):
        """Sensor parameters free: Q and logdet of each set's own map. The correction's change
        of the noise (1/gain, the delay's taps, the rear axle's taps at another speed) is a
        change of the data's coordinates whose Jacobian cancels its change of the residual's
        log-determinant (exactly where it scales every channel alike): the log-determinant is
        held at the nominal sensor values' (with the other parameters' own change)."""
        problem = self.problem
        theta = problem.space.as_batch(theta)
        n_sets = theta.shape[0]
        Q, logdet = np.full(n_sets, np.inf), np.zeros(n_sets)
        slow = np.ones(n_sets, dtype=bool)
        if self._fast_sensor is not None:
            phys = problem.space.physical(theta)
            x, c, inside = self._fast_sensor.variables(phys.sensor)
            fast = phys.valid & inside
            slow = phys.valid & ~inside
            if np.any(fast):
                Q[fast] = self._fast_sensor(theta[fast], x[fast], c[fast])
                logdet[fast] = self._nominal.logdet  # held at the nominal sensor values'
        for b, sub, rest in self.problem.sensor_sets(theta[slow]):
            b = int(np.flatnonzero(slow)[b])
            if sub is None:
                continue
            lik = self._sensor_likelihood(sub)
            q, ld, _ = lik.terms(rest[None, :])
            Q[b] = q[0]
            logdet[b] = ld[0] - lik._nominal.logdet + self._nominal.logdet
        return Q, logdet, self._nominal.n

    def terms(self, theta):
        if self.initial_state_unknown:
            return self._marginal_terms(theta)
        problem = self.problem
        space = problem.space
        if space.sensor_names:
            return self._sensor_terms(theta)
        if not space.vehicle_names and self.varying:
            e = problem.residual(theta)
            bad = ~np.all(np.isfinite(e), axis=1)  # non-physical sets give NaN residuals
            Q = self._nominal.mahalanobis(np.where(bad[:, None], 0.0, e))
            Q[bad] = np.inf
            return Q, np.full(Q.shape, self._nominal.logdet), self._nominal.n
        if not space.vehicle_names:
            Q = self._nominal.stretch_mahalanobis(self._stretch(theta))
            Q[~np.isfinite(Q)] = np.inf  # non-physical sets give NaN residuals
            return Q, np.full(Q.shape, self._nominal.logdet), self._nominal.n
        if not self.exact_vehicle_noise:
            if problem.solver == "fast":
                # The residual at the bridge points from the fast solver, elsewhere formed in the
                # filter's kernel from the vehicle terms (no (n_sets, n_grid) array).
                phys, e, road = problem.vehicle_free_residual(theta)
                off_bridge = (problem.bridge_column, road, problem._grid_signals)
            else:
                e, phys, off_bridge = problem.residual(theta), space.physical(theta), None
            coef, k, _ = problem._vehicle_rows(phys.vehicle)
            h = [
                coef[:, i][:, cols] / k[:, i, None, None] * self._axle_scales[i]
                for i, cols in enumerate(self._h_columns)
            ]
            Q, logdet, _ = whitened_mahalanobis_batch(
                self._gram, e, *h, tol=STEADY_TOLERANCE, off_bridge=off_bridge
            )
            Q[~phys.valid] = np.inf  # NaN residuals give Q = inf already
            return Q, logdet, self._nominal.n
        e = problem.residual(theta)
        phys = space.physical(theta)
        if self._tyre_gram is not None:
            return self._tyre_terms(e, phys)
        Q = np.empty(e.shape[0])
        logdet = np.empty(e.shape[0])
        for b, veh in enumerate(problem._vehicles(phys.vehicle, e.shape[0])):
            if not phys.valid[b]:
                Q[b], logdet[b] = np.inf, 0.0
                continue
            try:
                model = self._model_for(veh)
            except DataError:  # a set whose noise covariance is singular: outside the model
                Q[b], logdet[b] = np.inf, 0.0
                continue
            Q[b] = model.mahalanobis(e[b : b + 1])[0]
            logdet[b] = model.logdet - self._tyre_jacobian(veh)
        Q[~np.all(np.isfinite(e), axis=1)] = np.inf
        return Q, logdet, self._nominal.n

    def _tyre_terms(self, e, phys):
        """(Q, logdet, n) per set through each set's own tyre filters (`noise.tyre_banded`)."""
        problem, gram = self.problem, self._tyre_gram
        vehicles = problem._vehicles(phys.vehicle, e.shape[0])
        coef, k, _ = problem._vehicle_rows(phys.vehicle)
        h = [
            coef[:, i][:, cols] / k[:, i, None, None] * self._axle_scales[i]
            for i, cols in enumerate(self._h_columns)
        ]
        tau = np.stack([v.tyre_time_constants for v in vehicles])
        with np.errstate(invalid="ignore"):
            Q, logdet, _ = tyre_banded_terms(gram, e, *h, tau, problem.measurement.dt)
        # Only physical sets: a negative c_u's time constant overflows the filter's pole.
        logdet -= np.array([self._tyre_jacobian(v) if ok else 0.0
                            for v, ok in zip(vehicles, phys.valid, strict=True)])  # fmt: skip
        Q[~phys.valid | ~np.all(np.isfinite(e), axis=1)] = np.inf
        return Q, logdet, gram.layout.n_grid

    def _marginal_terms(self, theta):
        """(Q, logdet, n - r) with the r basis initial states of the record
        (`InverseProblem.initial_state_basis`) integrated out under a flat prior
        (docs/model.md section 9a): e = e_0 + D gamma, so with whitened w = W e, W D = Qd R,

            Q = |w - Qd Qd^T w|^2,   logdet = logdet_noise + 2 sum log|R_jj|,   n -> n - r,

        which `Likelihood.__call__` turns into the exact marginal for any sigma (D^T S^-1 D
        scales as 1/sigma^2: its r log sigma^2 is the n - r). The data's own initial state
        makes e large against the noise: the states that fit best at the nominal parameters
        are taken out first (the same marginal, a shift of gamma), so that w stays small."""
        problem = self.problem
        phys = problem.space.physical(theta)
        e = problem.residual(theta)
        # the unloaded states' columns are the same for every theta: whitened once
        D = problem.initial_state_columns(theta, e, loaded_only=True)  # (n_sets, n_grid, r_l)
        fixed = problem.unloaded_state_columns  # (n_grid, r_u)
        r_u = fixed.shape[1]
        good = np.all(np.isfinite(e), axis=1) & np.all(np.isfinite(D), axis=(1, 2)) & phys.valid
        n_sets, r = e.shape[0], r_u + D.shape[-1]
        Q = np.full(n_sets, np.inf)
        logdet = np.zeros(n_sets)
        if not np.any(good):
            return Q, logdet, self._nominal.n - r
        idx = np.flatnonzero(good)
        shift = self._initial_shift
        e = e[idx] - fixed @ shift[:r_u] - np.einsum("sgr,r->sg", D[idx], shift[r_u:])
        V = np.concatenate([e[:, None, :], np.moveaxis(D[idx], -1, 1)], axis=1)
        if problem.space.vehicle_names:
            vehicles = problem._vehicles({k: v[idx] for k, v in phys.vehicle.items()}, idx.size)
            W = np.stack([self._model_for(v).innovations(np.vstack([V[b], fixed.T]))
                          for b, v in enumerate(vehicles)])  # fmt: skip
            base = np.array([self._model_for(v).logdet for v in vehicles])
        else:
            W = self._nominal.innovations(V.reshape(-1, V.shape[-1])).reshape(V.shape)
            white = self._white_unloaded
            W = np.concatenate([W, np.broadcast_to(white, (idx.size,) + white.shape)], axis=1)
            base = np.full(idx.size, self._nominal.logdet)
        q, R = np.linalg.qr(np.swapaxes(W[:, 1:], 1, 2))  # stacked: (sets, n, r), (sets, r, r)
        w = W[:, 0]
        rest = w - np.einsum("sgr,sr->sg", q, np.einsum("sgr,sg->sr", q, w))
        Q[idx] = np.einsum("sg,sg->s", rest, rest)
        diag = np.abs(np.diagonal(R, axis1=1, axis2=2))
        logdet[idx] = base + 2.0 * np.sum(np.log(diag), axis=1)
        return Q, logdet, self._nominal.n - r

    @cached_property
    def _white_unloaded(self) -> np.ndarray:
        """The nominal noise model's whitened unloaded columns, (r_u, n_grid)."""
        return self._nominal.innovations(self.problem.unloaded_state_columns.T)

    @cached_property
    def _initial_shift(self) -> np.ndarray:
        """The basis initial states that fit the data best at the nominal parameters (GLS),
        taken out of e before whitening (`_marginal_terms`)."""
        problem = self.problem
        theta = problem.space.nominal()[None, :]
        e = problem.residual(theta)
        D = problem.initial_state_columns(theta, e)[0]
        W = self._nominal.innovations(np.vstack([e, D.T]))
        return np.linalg.lstsq(W[1:].T, W[0], rcond=None)[0]

    def _tyre_jacobian(self, vehicle: VehicleModel) -> float:
        """The tyre filters' change of the residual's log-determinant from the nominal vehicle,
        with the tyre free (0 otherwise): n sum_i log(m_i / m_i,nominal), m the filter's gain
        of the innovation sd (`physics.newmark.tyre_filter_gain`: b0 times B's zeros outside
        the unit circle).

        The residual's noise passes each axle's filter, so its log-determinant falls by about
        2 n log m as c_u grows (measured: 1,979 of 1,980 from c_u = 1000 to 1300 N s/m on the
        paper grid); that is the volume the filter takes from the data, not information
        about c_u, and the likelihood of the data themselves carries its Jacobian, which
        cancels it. With b0 alone (the diagonal of the finite filter matrix) instead of m the
        correction was short by 2 n log 2.3 wherever B's cubic has its zero near -2.3 (c_u
        above about 20 N s/m): from a spring-only nominal the posterior then took c_u = 14 N
        s/m and EI 1.19 over the true 1000 and 1.0 (log L 215-248 higher, own data, 0.01 %).
        Without the correction the posterior of c_u runs towards the prior's upper bound on our
        own data (log L +1,150 at 1300 against the true 1000, where Q alone is least at the
        truth). Exact where c_u1 = c_u2 (both axles' innovations scale alike), the mean of
        the two logs otherwise. n: the points of the density (the grid's, less those
        `noise.tyre_banded` leaves out)."""
        if not self.problem.tyre_varies:
            return 0.0
        dt = self.problem.measurement.dt
        n = self._nominal.n if self._tyre_gram is None else self._tyre_gram.layout.n_grid
        logs = [np.log(tyre_filter_gain(float(t), dt)) for t in vehicle.tyre_time_constants]
        return n * (sum(logs) - self._nominal_tyre_log_gain)

    @cached_property
    def _nominal_tyre_log_gain(self) -> float:
        """sum_i log m_i of the nominal vehicle's tyre filters (once: every set divides by it)."""
        dt = self.problem.measurement.dt
        return float(sum(np.log(tyre_filter_gain(float(t), dt)) for t in self.problem.tyre_tau))

    def innovations(self, theta) -> np.ndarray | None:
        """The whitened innovations (n_sets, n_grid) of the road mismatch at sets theta from
        this likelihood's own noise factor (white, unit variance under the model, in the unit
        of its unit noise: m/s^2 at sigma = 1), compiled for the banded factor; None where no
        single factor serves every set (vehicle or sensor parameters free, a record that
        starts mid-drive). The model checks (`posterior.model_checks`) read them."""
        space = self.problem.space
        if space.vehicle_names or space.sensor_names or self.initial_state_unknown:
            return None
        e = self.problem.residual(np.atleast_2d(np.asarray(theta, dtype=float)))
        return self._nominal.innovations(e)

    def _stretch(self, theta) -> np.ndarray:
        """The residual over the conditioned stretch [g0, g1), (n_sets, g1 - g0)."""
        e_pts = self.problem.bridge_residual(theta)
        if self._contiguous:
            return e_pts
        e = np.repeat(self._fixed_stretch[None], e_pts.shape[0], axis=0)
        e[:, self._pts_in_stretch] = e_pts
        return e
