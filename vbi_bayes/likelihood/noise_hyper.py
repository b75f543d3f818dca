"""Unknown sensor noise: the hyper-parameters of a noise model (an sd per channel, an
AR(1) coefficient per channel, ...) as extra parameters of the whitened likelihood.

The whitened likelihood assumes one white noise level on every channel. A measured record
has its own level on every sensor and often coloured noise. The noise models are registered
by name (`vbi_bayes.noise`, `NOISE_MODELS`; each a `noise.base.NoiseModel`):

- "white": the whitened likelihood as it is (one sd, given, sampled or marginalised);
- "channels": white noise with an sd per channel, parameters sigma_<channel> (m/s^2);
- "ar1": per channel an sd and an AR(1) coefficient, a_k = phi a_{k-1} + innovation,
  parameters sigma_<channel> (the stationary sd) and phi_<channel> (0 <= phi < 1);

and any model registered with `noise.register_noise_model`. Each enters the noise's
state-space model exactly through the per-channel form it gives (`NoiseModel.channel_noise`,
`noise.kalman.noise_state_space`). `NoiseHyperLikelihood` takes the hyper-parameters as
extra columns of theta (`[inference] noise_hyper = "sample"`: sampled with priors, the
model's `default_priors`), each set filtered by `hyper_filter` (its filter fused with its data
pass, the gain frozen once steady); `VaryingKalmanNoiseModel` is the exact filter of one set
(`noise_model_for`, the reference). `estimate_noise` maximises the likelihood over them at a
given theta (`noise_hyper = "plugin"`: a plug-in, empirical-Bayes estimate; with thousands of
residual samples and a handful of hyper-parameters their posterior is narrow).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import scipy.optimize

from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.likelihood.base import Likelihood
from vbi_bayes.noise import NOISE_MODELS, get_noise_model
from vbi_bayes.noise.base import UNIT_WHITE, ChannelNoise, NoiseModel
from vbi_bayes.noise.hyper_filter import FilterBatch
from vbi_bayes.noise.layout import axle_coefficients
from vbi_bayes.noise.varying import VaryingKalmanNoiseModel

__all__ = [
    "NOISE_HYPER",
    "NOISE_MODELS",
    "NoiseHyperLikelihood",
    "PluginNoiseLikelihood",
    "estimate_noise",
    "make_noise_likelihood",
    "noise_channels",
    "noise_parameter_names",
    "true_noise_parameters",
    "true_sensor_parameters",
]

#: How the hyper-parameters enter: estimated and held ("plugin") or sampled with priors.
NOISE_HYPER = ("plugin", "sample")
#: Hyper-parameter sets whose noise filters are kept (samplers revisit sets).
_CACHE = 64


def noise_channels(vehicle) -> tuple[str, ...]:
    """The channels whose noise reaches the residual (those of the axles' contact equations)."""
    ch_f, _, ch_r, _ = axle_coefficients(vehicle)
    return tuple(vehicle.dof_names[c] for c in sorted(np.r_[ch_f, ch_r]))


def noise_parameter_names(vehicle, noise_model: str | NoiseModel) -> tuple[str, ...]:
    """Names of the noise hyper-parameters of `noise_model` for this vehicle."""
    model = _noise_model(noise_model)
    return model.parameter_names(noise_channels(vehicle))


def _noise_model(noise_model: str | NoiseModel) -> NoiseModel:
    if isinstance(noise_model, NoiseModel):
        return noise_model
    return get_noise_model(noise_model, "noise model")


class NoiseHyperLikelihood(Likelihood):
    """log L(theta, noise hyper-parameters): the residual's exact Gaussian likelihood under a
    noise model with hyper-parameters (per-channel sds, AR(1) coefficients, ...). theta's
    last columns are the hyper-parameters, in `noise_parameter_names` order; vehicle
    parameters stay fixed. noise_model: a registered name or a `NoiseModel`."""

    kind = "whitened"
    sigma_units = "m/s^2"

    def __init__(self, problem, noise_model: str | NoiseModel = "channels"):
        noise = _noise_model(noise_model).for_problem(problem)
        channels = noise_channels(problem.vehicle)
        if noise.takes_sigma or not noise.parameter_names(channels):
            valid = [m.name for m in NOISE_MODELS.values()
                     if not m.takes_sigma and m.parameter_names(channels)]  # fmt: skip
            raise ConfigError(f"noise model {noise.name!r}: use one with hyper-parameters here "
                              f"({', '.join(map(repr, valid))})")  # fmt: skip
        if problem.space.vehicle_names:
            raise ConfigError("noise hyper-parameters with vehicle parameters free: not yet")
        super().__init__(problem, 1.0)
        self.noise = noise
        self.noise_model = noise.name
        self.channels = channels
        self.noise_names = noise.parameter_names(channels)
        self._index = [problem.vehicle.dof_names.index(c) for c in channels]
        self._models: dict[bytes, VaryingKalmanNoiseModel] = {}
        typical = noise.from_search(noise.plugin_start(channels, 1.0), channels)
        self._filters = FilterBatch(problem, problem.vehicle, self.channel_noise(typical))

    @property
    def names(self) -> tuple[str, ...]:
        return self.problem.space.names + self.noise_names

    def in_domain(self, hyper: np.ndarray) -> np.ndarray:
        """Whether each row of hyper-parameters (n_sets, k) is inside the model's domain."""
        hyper = np.atleast_2d(np.asarray(hyper, dtype=float))
        return np.all(np.isfinite(hyper), axis=1) & self.noise.in_domain(hyper, self.channels)

    def channel_noise(self, hyper: np.ndarray) -> tuple[ChannelNoise, ...]:
        """The noise of every vehicle channel under one row of hyper-parameters inside the
        domain (what the filters take): the model's on the channels that reach the residual,
        white unit noise on the others (which no filter sees)."""
        out = [UNIT_WHITE] * self.problem.vehicle.n_dof
        given = self.noise.channel_noise(np.asarray(hyper, dtype=float), self.channels)
        if len(given) != len(self._index):
            raise ValueError(f"noise model {self.noise_model!r}: {len(given)} channel noises "
                             f"for {len(self._index)} channels")  # fmt: skip
        for i, noise in zip(self._index, given, strict=True):
            out[i] = noise
        return tuple(out)

    def default_priors(self, white_sd: float) -> dict[str, object]:
        """The model's default priors of the hyper-parameters (white_sd: the white model's sd
        estimate at the nominal parameters, m/s^2)."""
        return self.noise.default_priors(self.channels, white_sd)

    def noise_model_for(self, hyper: np.ndarray) -> VaryingKalmanNoiseModel | None:
        """The exact filter of one hyper-parameter row, built on its own (the reference of
        the batched path); None outside their domain."""
        hyper = np.asarray(hyper, dtype=float)
        if not self.in_domain(hyper)[0]:
            return None
        key = hyper.tobytes()
        if key not in self._models:
            if len(self._models) >= _CACHE:
                self._models.pop(next(iter(self._models)))
            try:
                self._models[key] = VaryingKalmanNoiseModel(
                    self.problem, self.problem.vehicle, noise=self.channel_noise(hyper)
                )
            except DataError:  # a covariance singular to working precision: outside
                return None
        return self._models[key]

    def terms(self, theta):
        raise NotImplementedError("the noise hyper-parameters change the log-determinant")

    def split(self, hyper: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows of hyper-parameters (n_sets, k) as per-vehicle-channel (scales, phi), the
        first-order (white or AR(1)) form of the channels' noise, and whether each row is
        inside the domain (rows outside: white unit noise). For models of first-order
        channels only (the built-in ones); `channel_noise` is the general form."""
        hyper = np.atleast_2d(np.asarray(hyper, dtype=float))
        ok = self.in_domain(hyper)
        n_dof = self.problem.vehicle.n_dof
        scales, phis = np.ones((hyper.shape[0], n_dof)), np.zeros((hyper.shape[0], n_dof))
        for b in np.flatnonzero(ok):
            for c, noise in enumerate(self.channel_noise(hyper[b])):
                if noise.order != 1 or noise.c[0] != 1.0:
                    raise ConfigError(f"noise model {self.noise_model!r}: not first-order noise "
                                      "(no (scales, phi) form; use channel_noise)")  # fmt: skip
                scales[b, c], phis[b, c] = noise.sd, noise.A[0, 0]
        return scales, phis, ok

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        """Every set with its own filter, fused with its data pass (`hyper_filter`)."""
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        k = len(self.noise_names)
        params, hyper = theta[:, :-k], theta[:, -k:]
        ok = self.in_domain(hyper)
        out = np.full(theta.shape[0], -np.inf)
        if ok.any():
            e = self.problem.residual(params[ok])
            good = np.all(np.isfinite(e), axis=1)
            rows = np.flatnonzero(ok)[good]
            if rows.size:
                noises = [self.channel_noise(hyper[b]) for b in rows]
                ll = self._filters.loglik(e[good], noises)
                out[rows] = np.where(np.isfinite(ll), ll, -np.inf)
        return out

    def describe(self) -> str:
        return f"whitened, noise model {self.noise_model} ({', '.join(self.noise_names)})"


def estimate_noise(
    likelihood: NoiseHyperLikelihood,
    theta: Sequence[float],
    start_sd: float,
    max_evaluations: int = 600,
    extra: Callable[[np.ndarray], float] | None = None,
) -> np.ndarray:
    """Maximum-likelihood noise hyper-parameters at theta (without the noise columns).

    extra(hyper): a log-density of further data under the same hyper-parameters, added (the
    body equation's residual, `posterior._vehicle_free_plugin`).

    Powell over the model's search coordinates, from its start within its bounds
    (`NoiseModel.plugin_start`, `plugin_bounds`, `from_search`; for the built-in models log
    sd within 1e-3..1e3 of start_sd from sd = start_sd, and phi in 0..0.999 from 0.5). Some
    combinations of the channels' sds are weakly identified by one residual (several
    channels integrate into the same drift); the likelihood, and so the plug-in posterior,
    is what is well determined."""
    theta = np.asarray(theta, dtype=float)
    noise, channels = likelihood.noise, likelihood.channels

    def hyper(u: np.ndarray) -> np.ndarray:
        return noise.from_search(u, channels)

    def neg(u: np.ndarray) -> float:
        v = likelihood(np.r_[theta, hyper(u)][None, :])[0]
        if extra is not None:
            v += extra(hyper(u))
        return -v if np.isfinite(v) else 1e300

    res = scipy.optimize.minimize(
        neg,
        noise.plugin_start(channels, start_sd),
        method="Powell",
        bounds=noise.plugin_bounds(channels, start_sd),
        options={"xtol": 1e-2, "ftol": 1e-9, "maxfev": max_evaluations},
    )
    return hyper(res.x)


class PluginNoiseLikelihood(Likelihood):
    """The bridge parameters' log L with the noise hyper-parameters held at given values (for
    example `estimate_noise`'s): the same names as the problem, so any sampler takes it."""

    kind = "whitened"
    sigma_units = "m/s^2"

    def __init__(self, hyper_likelihood: NoiseHyperLikelihood, hyper: Sequence[float]):
        super().__init__(hyper_likelihood.problem, 1.0)
        self.hyper_likelihood = hyper_likelihood
        self.hyper = np.asarray(hyper, dtype=float)
        if self.hyper.shape != (len(hyper_likelihood.noise_names),):
            raise ConfigError(
                f"noise hyper-parameters: {self.hyper.size} values for "
                f"{', '.join(hyper_likelihood.noise_names)}"
            )

    @property
    def names(self) -> tuple[str, ...]:
        return self.problem.space.names

    def terms(self, theta):
        raise NotImplementedError("see NoiseHyperLikelihood")

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        """The exact filter of the held hyper-parameters, built once (`noise_model_for`)."""
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        model = self.hyper_likelihood.noise_model_for(self.hyper)
        out = np.full(theta.shape[0], -np.inf)
        if model is None:
            return out
        e = self.problem.residual(theta)
        ok = np.all(np.isfinite(e), axis=1)
        if ok.any():
            Q = model.mahalanobis(e[ok])
            out[ok] = -0.5 * (Q + model.logdet + model.n * np.log(2 * np.pi))
        return out

    def describe(self) -> str:
        values = ", ".join(f"{n} = {v:.4g}" for n, v in zip(self.hyper_likelihood.noise_names,
                                                             self.hyper, strict=True))  # fmt: skip
        return f"whitened, noise model {self.hyper_likelihood.noise_model} ({values})"


def make_noise_likelihood(
    problem, noise_model: str | NoiseModel, theta: Sequence[float], start_sd: float
) -> Likelihood:
    """The plug-in likelihood of `noise_model` (one with hyper-parameters: "channels",
    "ar1", ...): its hyper-parameters estimated by maximum likelihood at theta, then held
    fixed (`[inference] noise_hyper = "plugin"`)."""
    hyper_likelihood = NoiseHyperLikelihood(problem, noise_model)
    return PluginNoiseLikelihood(
        hyper_likelihood, estimate_noise(hyper_likelihood, theta, start_sd)
    )


def default_noise_priors(likelihood: NoiseHyperLikelihood, white_sd: float) -> dict[str, object]:
    """The default priors of a likelihood's noise hyper-parameters, its noise model's
    (`NoiseModel.default_priors`; white_sd: the white model's sd estimate, m/s^2)."""
    return likelihood.default_priors(white_sd)


def true_noise_parameters(model, noise_sd: float, likelihood: NoiseHyperLikelihood
                          ) -> dict[str, float]:  # fmt: skip
    """The hyper-parameters a simulated dataset's own model (`model`) had, where the
    likelihood's noise model has them (`NoiseModel.simulated_values`): for the built-in
    models sigma_<channel> = noise_sd x channel_scales (m/s^2), phi_<channel> = ar_phi."""
    from vbi_bayes.physics.vehicle import build_vehicle

    channels = build_vehicle(model.vehicle).dof_names
    m = model.measurement
    scales = m.channel_scales or (1.0,) * len(channels)
    sds = [noise_sd * float(scales[channels.index(c)]) for c in likelihood.channels]
    values = likelihood.noise.simulated_values(likelihood.channels, sds, float(m.ar_phi))
    return {name: values[name] for name in likelihood.noise_names if name in values}


def true_sensor_parameters(attrs, channels: Sequence[str], likelihood: NoiseHyperLikelihood
                           ) -> dict[str, float]:  # fmt: skip
    """The hyper-parameters a record of a simulated sensor had (`simulation.sensor_attributes`:
    its ``noise_white_sd``, ``drift`` and ``dt``), where the likelihood's noise model has them:
    sigma_<channel> = the white sd per sample with the rounding's, walk_<channel> = drift
    density x sqrt(dt). channels: the dataset's channels, in its order."""
    import json

    sd = dict(zip(channels, json.loads(attrs["noise_white_sd"]), strict=True))
    walk = dict(zip(channels, json.loads(attrs["drift"]), strict=True))
    step = float(np.sqrt(float(attrs["dt"])))
    values = {f"sigma_{c}": float(sd[c]) for c in likelihood.channels}
    values.update({f"walk_{c}": float(walk[c]) * step for c in likelihood.channels})
    return {name: values[name] for name in likelihood.noise_names if name in values}
