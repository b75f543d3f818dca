"""Unknown sensor noise: its sd per channel, and an AR(1) coefficient per channel, as
hyper-parameters of the whitened likelihood.

The whitened likelihood assumes one white noise level on every channel. A measured record
has its own level on every sensor and often coloured noise. Noise models (`NOISE_MODELS`):

- "white": the whitened likelihood as it is (one sd, given, sampled or marginalised);
- "channels": white noise with an sd per channel, parameters sigma_<channel> (m/s^2);
- "ar1": per channel an sd and an AR(1) coefficient, a_k = phi a_{k-1} + innovation,
  parameters sigma_<channel> (the stationary sd) and phi_<channel> (0 <= phi < 1).

Both enter the noise's state-space model exactly (`kalman_reference.noise_state_space`).
`NoiseHyperLikelihood` takes the hyper-parameters as extra columns of theta (`[inference]
noise_hyper = "sample"`: sampled with priors, `default_noise_priors`), each set filtered by
`hyper_filter` (its filter fused with its data pass, the gain frozen once steady);
`VaryingKalmanNoiseModel` is the exact filter of one set (`noise_model_for`, the reference).
`estimate_noise` maximises the likelihood over them at a given theta (`noise_hyper =
"plugin"`: a plug-in, empirical-Bayes estimate; with thousands of residual samples and a
handful of hyper-parameters their posterior is narrow).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import scipy.optimize

from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.likelihood.base import Likelihood
from vbi_bayes.noise.hyper_filter import FilterBatch
from vbi_bayes.noise.layout import axle_coefficients
from vbi_bayes.noise.varying import VaryingKalmanNoiseModel

NOISE_MODELS = ("white", "channels", "ar1")
#: How the hyper-parameters enter: estimated and held ("plugin") or sampled with priors.
NOISE_HYPER = ("plugin", "sample")
#: Default prior of sigma_<channel>: log-uniform over this factor either side of the white
#: model's sd estimate sqrt(Q/n) at the nominal parameters.
SIGMA_PRIOR_FACTOR = 100.0
#: Default prior of phi_<channel>: uniform on [0, PHI_PRIOR_UPPER].
PHI_PRIOR_UPPER = 0.99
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
        self._filters = FilterBatch(problem, problem.vehicle)

    @property
    def names(self) -> tuple[str, ...]:
        return self.problem.space.names + self.noise_names

    def noise_model_for(self, hyper: np.ndarray) -> VaryingKalmanNoiseModel | None:
        """The exact filter of one hyper-parameter row, built on its own (the reference of
        the batched path); None outside their domain."""
        scales, phis, ok = self.split(np.asarray(hyper, dtype=float))
        if not ok[0]:
            return None
        key = np.asarray(hyper, dtype=float).tobytes()
        if key not in self._models:
            if len(self._models) >= _CACHE:
                self._models.pop(next(iter(self._models)))
            try:
                self._models[key] = VaryingKalmanNoiseModel(
                    self.problem, self.problem.vehicle, scales[0], phis[0]
                )
            except DataError:  # a covariance singular to working precision: outside
                return None
        return self._models[key]

    def terms(self, theta):
        raise NotImplementedError("the noise hyper-parameters change the log-determinant")

    def split(self, hyper: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows of hyper-parameters (n_sets, k) as per-vehicle-channel (scales, phi), and
        whether each row is inside their domain (sd > 0, 0 <= phi < 1)."""
        hyper = np.atleast_2d(hyper)
        m = len(self._index)
        sd = hyper[:, :m]
        phi = hyper[:, m:] if self.noise_model == "ar1" else np.zeros_like(sd)
        ok = np.all(np.isfinite(hyper), axis=1) & np.all(sd > 0, axis=1)
        ok &= np.all((phi >= 0) & (phi < 1), axis=1)
        scales = np.ones((hyper.shape[0], self.problem.vehicle.n_dof))
        phis = np.zeros_like(scales)
        scales[:, self._index], phis[:, self._index] = sd, phi
        return scales, phis, ok

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        """Every set with its own filter, fused with its data pass (`hyper_filter`)."""
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        k = len(self.noise_names)
        params, hyper = theta[:, :-k], theta[:, -k:]
        scales, phis, ok = self.split(hyper)
        out = np.full(theta.shape[0], -np.inf)
        if ok.any():
            e = self.problem.residual(params[ok])
            good = np.all(np.isfinite(e), axis=1)
            rows = np.flatnonzero(ok)[good]
            if rows.size:
                ll = self._filters.loglik(e[good], scales[rows], phis[rows])
                out[rows] = np.where(np.isfinite(ll), ll, -np.inf)
        return out

    def describe(self) -> str:
        return f"whitened, noise model {self.noise_model} ({', '.join(self.noise_names)})"


def estimate_noise(
    likelihood: NoiseHyperLikelihood,
    theta: Sequence[float],
    start_sd: float,
    start_phi: float = 0.5,
    max_evaluations: int = 600,
    extra: Callable[[np.ndarray], float] | None = None,
) -> np.ndarray:
    """Maximum-likelihood noise hyper-parameters at theta (without the noise columns).

    extra(hyper): a log-density of further data under the same hyper-parameters, added (the
    body equation's residual, `posterior._vehicle_free_plugin`).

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
        if extra is not None:
            v += extra(hyper(u))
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
    problem, noise_model: str, theta: Sequence[float], start_sd: float
) -> Likelihood:
    """The plug-in likelihood of `noise_model` ("channels" or "ar1"): its hyper-parameters
    estimated by maximum likelihood at theta, then held fixed. What `[inference] noise_model`
    is to build (the wiring into `posterior.build_posterior` is left to its owner)."""
    hyper_likelihood = NoiseHyperLikelihood(problem, noise_model)
    return PluginNoiseLikelihood(
        hyper_likelihood, estimate_noise(hyper_likelihood, theta, start_sd)
    )


def default_noise_priors(names: Sequence[str], white_sd: float) -> dict[str, object]:
    """The default priors of the noise hyper-parameters `names`: sigma_<channel> log-uniform
    on white_sd / SIGMA_PRIOR_FACTOR .. white_sd x SIGMA_PRIOR_FACTOR (white_sd: the white
    model's sd estimate, m/s^2), phi_<channel> uniform on 0 .. PHI_PRIOR_UPPER."""
    from vbi_bayes.priors.distributions import LogUniform, Uniform

    out: dict[str, object] = {}
    for name in names:
        if name.startswith("sigma_"):
            out[name] = LogUniform(white_sd / SIGMA_PRIOR_FACTOR, white_sd * SIGMA_PRIOR_FACTOR)
        else:
            out[name] = Uniform(0.0, PHI_PRIOR_UPPER)
    return out


def true_noise_parameters(model, noise_sd: float, names: Sequence[str]) -> dict[str, float]:
    """The hyper-parameters a simulated dataset's own model (`model`) had: sigma_<channel> =
    noise_sd x channel_scales (m/s^2), phi_<channel> = ar_phi."""
    from vbi_bayes.physics.vehicle import build_vehicle

    channels = build_vehicle(model.vehicle).dof_names
    m = model.measurement
    scales = m.channel_scales or (1.0,) * len(channels)
    out = {}
    for name in names:
        kind, _, channel = name.partition("_")
        if channel in channels:
            c = channels.index(channel)
            out[name] = noise_sd * float(scales[c]) if kind == "sigma" else float(m.ar_phi)
    return out
