"""Unknown sensor noise: its sd per channel, and an AR(1) coefficient per channel, as
hyper-parameters of the whitened likelihood.

The whitened likelihood assumes one white noise level on every channel. A measured record
has its own level on every sensor and often coloured noise. Noise models (`NOISE_MODELS`):

- "white": the whitened likelihood as it is (one sd, given, sampled or marginalised);
- "channels": white noise with an sd per channel, parameters sigma_<channel> (m/s^2);
- "ar1": per channel an sd and an AR(1) coefficient, a_k = phi a_{k-1} + innovation,
  parameters sigma_<channel> (the stationary sd) and phi_<channel> (0 <= phi < 1).

Both enter the noise's state-space model exactly (`kalman_reference.noise_state_space`), and
`VaryingKalmanNoiseModel` gives the exact Gaussian likelihood of the residual for every set of
hyper-parameters (a new filter each: about 20 ms on the paper grid at a constant speed, where
the gains reach their steady state). `NoiseHyperLikelihood` takes the hyper-parameters as
extra columns of theta (to be sampled with priors); `estimate_noise` maximises the likelihood
over them at a given theta (a plug-in, empirical-Bayes estimate: with thousands of residual
samples and a handful of hyper-parameters their posterior is narrow).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.optimize

from ..errors import ConfigError, DataError
from .likelihood import Likelihood
from .noise_layout import axle_coefficients
from .varying_noise import VaryingKalmanNoiseModel

NOISE_MODELS = ("white", "channels", "ar1")
#: Hyper-parameter sets whose noise filters are kept (samplers revisit sets).
_CACHE = 64


def noise_channels(vehicle) -> tuple[str, ...]:
    """The channels whose noise reaches the residual (those of the axles' contact equations)."""
    ch_f, _, ch_r, _ = axle_coefficients(vehicle)
    return tuple(vehicle.dof_names[c] for c in sorted(np.r_[ch_f, ch_r]))


def noise_parameter_names(vehicle, noise_model: str) -> tuple[str, ...]:
    """Names of the noise hyper-parameters of `noise_model` for this vehicle."""
    if noise_model not in NOISE_MODELS:
        raise ConfigError(f"unknown noise model {noise_model!r} (valid: {', '.join(NOISE_MODELS)})")
    channels = noise_channels(vehicle)
    names = [] if noise_model == "white" else [f"sigma_{c}" for c in channels]
    if noise_model == "ar1":
        names += [f"phi_{c}" for c in channels]
    return tuple(names)


class NoiseHyperLikelihood(Likelihood):
    """log L(theta, noise hyper-parameters): the residual's exact Gaussian likelihood under
    per-channel noise sds (and AR(1) coefficients). theta's last columns are the
    hyper-parameters, in `noise_parameter_names` order; vehicle parameters stay fixed."""

    kind = "whitened"
    sigma_units = "m/s^2"

    def __init__(self, problem, noise_model: str = "channels"):
        if noise_model == "white" or noise_model not in NOISE_MODELS:
            raise ConfigError(f"noise model {noise_model!r}: use 'channels' or 'ar1' here")
        if problem.space.vehicle_names:
            raise ConfigError("noise hyper-parameters with vehicle parameters free: not yet")
        super().__init__(problem, 1.0)
        self.noise_model = noise_model
        self.noise_names = noise_parameter_names(problem.vehicle, noise_model)
        self._index = [problem.vehicle.dof_names.index(c) for c in noise_channels(problem.vehicle)]
        self._models: dict[bytes, VaryingKalmanNoiseModel] = {}

    @property
    def names(self) -> tuple[str, ...]:
        return self.problem.space.names + self.noise_names

    def noise_model_for(self, hyper: np.ndarray) -> VaryingKalmanNoiseModel | None:
        """The filter of one hyper-parameter row; None outside their domain."""
        m = len(self._index)
        sd, phi = hyper[:m], (hyper[m:] if self.noise_model == "ar1" else np.zeros(m))
        if not (np.all(np.isfinite(hyper)) and np.all(sd > 0) and np.all((phi >= 0) & (phi < 1))):
            return None
        key = np.asarray(hyper, dtype=float).tobytes()
        if key not in self._models:
            if len(self._models) >= _CACHE:
                self._models.pop(next(iter(self._models)))
            scales = np.ones(self.problem.vehicle.n_dof)
            phis = np.zeros(self.problem.vehicle.n_dof)
            scales[self._index], phis[self._index] = sd, phi
            try:
                self._models[key] = VaryingKalmanNoiseModel(
                    self.problem, self.problem.vehicle, scales, phis
                )
            except DataError:  # a covariance singular to working precision: outside
                return None
        return self._models[key]

    def terms(self, theta):
        raise NotImplementedError("the noise hyper-parameters change the log-determinant")

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        k = len(self.noise_names)
        params, hyper = theta[:, :-k], theta[:, -k:]
        e = self.problem.residual(params)
        out = np.full(theta.shape[0], -np.inf)
        for b in range(theta.shape[0]):
            model = self.noise_model_for(hyper[b])
            if model is None or not np.all(np.isfinite(e[b])):
                continue
            Q = model.mahalanobis(e[b : b + 1])[0]
            out[b] = -0.5 * (Q + model.logdet + model.n * np.log(2 * np.pi))
        return out

    def describe(self) -> str:
        return f"whitened, noise model {self.noise_model} ({', '.join(self.noise_names)})"


def estimate_noise(
    likelihood: NoiseHyperLikelihood,
    theta: Sequence[float],
    start_sd: float,
    start_phi: float = 0.5,
    max_evaluations: int = 600,
) -> np.ndarray:
    """Maximum-likelihood noise hyper-parameters at theta (without the noise columns).

    Powell over log sd (within 1e-3..1e3 of start_sd) and phi (0..0.999), from sd =
    start_sd and phi = start_phi. Some combinations of the channels' sds are weakly
    identified by one residual (several channels integrate into the same drift); the
    likelihood, and so the plug-in posterior, is what is well determined."""
    theta = np.asarray(theta, dtype=float)
    m = len(likelihood._index)
    ar = likelihood.noise_model == "ar1"

    def hyper(u: np.ndarray) -> np.ndarray:
        return np.r_[np.exp(u[:m]), u[m:]]

    def neg(u: np.ndarray) -> float:
        v = likelihood(np.r_[theta, hyper(u)][None, :])[0]
        return -v if np.isfinite(v) else 1e300

    lo = np.log(start_sd)
    u0 = np.r_[np.full(m, lo), np.full(m if ar else 0, start_phi)]
    bounds = [(lo - 7.0, lo + 7.0)] * m + [(0.0, 0.999)] * (m if ar else 0)
    res = scipy.optimize.minimize(
        neg,
        u0,
        method="Powell",
        bounds=bounds,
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
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        return self.hyper_likelihood(np.hstack([theta, np.tile(self.hyper, (len(theta), 1))]))

    def describe(self) -> str:
        values = ", ".join(f"{n} = {v:.4g}" for n, v in zip(self.hyper_likelihood.noise_names,
                                                             self.hyper, strict=True))  # fmt: skip
        return f"whitened, noise model {self.hyper_likelihood.noise_model} ({values})"


def make_noise_likelihood(
    problem, noise_model: str, theta: Sequence[float], start_sd: float
) -> Likelihood:
    """The plug-in likelihood of `noise_model` ("channels" or "ar1"): its hyper-parameters
    estimated by maximum likelihood at theta, then held fixed. What `[inference] noise_model`
    is to build (the wiring into `posterior.build_posterior` is left to its owner)."""
    hyper_likelihood = NoiseHyperLikelihood(problem, noise_model)
    return PluginNoiseLikelihood(
        hyper_likelihood, estimate_noise(hyper_likelihood, theta, start_sd)
    )
