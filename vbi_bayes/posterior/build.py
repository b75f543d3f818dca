"""From datasets and a model file to the target of a sampler: likelihood and priors.

`build_posterior` makes the inverse problem of each pass, its likelihood (the noise model's,
with the body equation and the cross-pass term where the settings ask) and the priors.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize
import xarray as xr

from vbi_bayes.config import Model
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood.base import Likelihood, white_noise_sd
from vbi_bayes.likelihood.body_equation import WithBodyEquation, with_body_equation
from vbi_bayes.likelihood.cross_pass import CrossPassTerm, pass_noise
from vbi_bayes.likelihood.multipass import HyperColumns, MultiPassLikelihood
from vbi_bayes.likelihood.noise_hyper import (
    NoiseHyperLikelihood,
    estimate_noise,
    make_noise_likelihood,
    true_noise_parameters,
    true_sensor_parameters,
)
from vbi_bayes.likelihood.registry import make_likelihood
from vbi_bayes.likelihood.whitened import WhitenedLikelihood
from vbi_bayes.noise import NOISE_MODELS
from vbi_bayes.physics.vehicle import build_vehicle
from vbi_bayes.posterior.settings import InferenceSettings, default_prior
from vbi_bayes.priors.damage_chain import chained
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers.laplace import ascend
from vbi_bayes.samplers.modes import search_box
from vbi_bayes.threads import map_batch


@dataclass
class PosteriorProblem:
    """Likelihood and priors of one data set: what a sampler needs."""

    #: HyperColumns: a population prior's hyper-parameters after the passes' columns.
    likelihood: Likelihood | MultiPassLikelihood | HyperColumns
    priors: PriorSet
    settings: InferenceSettings
    truths: dict[str, float]
    #: Multi-pass only: each pass's data source and nominal model (empty for one dataset).
    sources: tuple[str, ...] = ()
    models: tuple[Model, ...] = ()
    #: Each pass's sensor white-noise sd (m/s^2) as stated by its model or its simulation,
    #: None where nothing states it: what the model checks compare the fitted sd with.
    sensor_sds: tuple[float | None, ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        return self.priors.names

    def log_posterior(self, theta: np.ndarray) -> np.ndarray:
        theta = np.atleast_2d(theta)
        lp = self.priors.logpdf(theta)
        out = np.full(theta.shape[0], -np.inf)
        ok = np.isfinite(lp)
        if ok.any():
            out[ok] = lp[ok] + map_batch(self.likelihood, theta[ok])  # on every core
        return out

    def fit(self, seed: int = 0, maxiter: int = 60) -> np.ndarray:
        """Maximum a posteriori estimate by differential evolution (batched) then
        `laplace.ascend`, within the prior's finite box (quantiles 1e-6 .. 1 - 1e-6,
        `modes.search_box`)."""
        lo, hi = search_box(self.priors)

        def neg(x: np.ndarray) -> np.ndarray:
            v = -self.log_posterior(np.atleast_2d(x.T) if x.ndim > 1 else x[None, :])
            return np.where(np.isfinite(v), v, 1e300)

        res = scipy.optimize.differential_evolution(
            neg, list(zip(lo, hi, strict=True)), seed=seed, maxiter=maxiter, polish=False,
            vectorized=True, updating="deferred", tol=1e-10, popsize=16,
        )  # fmt: skip
        # Polished by Newton steps on batched differences (Nelder-Mead only where they stop
        # short): a few batches instead of thousands of single evaluations with many
        # parameters (16 per-element EI of a damage posterior).
        local = ascend(self.log_posterior, res.x, (lo, hi))
        best = local if neg(local)[0] <= res.fun else res.x
        if isinstance(self.likelihood, HyperColumns):
            best = self._hyper_maximum(best, lo, hi)
        return best

    def _hyper_maximum(self, theta: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """theta with a population's hyper-parameters at their maximum given the rest: the
        likelihood does not depend on them, so the prior alone (no likelihood evaluation)
        gives the exact conditional maximum. The differential evolution leaves them far off
        (a skewed, funnel-shaped direction), and every scan start through such a centre
        would then be climbed on its own."""
        k = self.likelihood.likelihood.ndim
        theta = np.array(theta, dtype=float)

        def neg_prior(h: np.ndarray) -> float:
            v = float(self.priors.logpdf(np.r_[theta[:k], h]))
            return -v if np.isfinite(v) else 1e300

        res = scipy.optimize.minimize(neg_prior, theta[k:], method="L-BFGS-B",
                                      bounds=list(zip(lo[k:], hi[k:], strict=True)))  # fmt: skip
        if res.fun < neg_prior(theta[k:]):
            theta[k:] = res.x
        return theta


def sensor_noise_sd(ds: xr.Dataset, model: Model) -> float | None:
    """The sensor's white-noise sd of a pass: ``[measurement] noise_sd`` of the model when it
    states one, else the simulation's own (white noise only), else None (not known)."""
    if model.measurement.noise_sd > 0:
        return float(model.measurement.noise_sd)
    if not int(ds.attrs.get("simulated", 0)):
        return None
    from vbi_bayes.io import dataset_model

    made = dataset_model(ds).measurement  # the noise the simulation added
    if made.ar_phi != 0.0 or set(made.channel_scales) - {1.0}:
        return None  # not one white sd
    return _noise_std(ds)


def _noise_std(ds: xr.Dataset) -> float | None:
    """Standard deviation of the simulated sensor noise, when the data say."""
    A = ds.attrs.get("noise_amplitude")
    if A is None or float(A) <= 0:
        return None
    return float(A) / np.sqrt(3.0) if ds.attrs.get("noise_kind") == "uniform" else float(A)


def build_posterior(
    ds: xr.Dataset | Sequence[xr.Dataset],
    model: Model | Sequence[Model],
    settings: InferenceSettings | None = None,
    *,
    source: str | Sequence[str] = "<dataset>",
    solver: str = "fast",
) -> PosteriorProblem:
    """Inverse problem, likelihood and priors for a dataset under a model file.

    Several datasets (passes over one bridge; ``model`` one for all or one per pass,
    ``source`` one per pass) give the summed likelihood of `MultiPassLikelihood`: the bridge
    parameters shared, each pass's sigma and free vehicle parameters its own (``NAME@k``).
    A list of one dataset is the single-dataset posterior (the same code path).
    """
    if not isinstance(ds, xr.Dataset):
        datasets, models, sources = as_passes(ds, model, source)
        if len(datasets) > 1:
            return _build_multipass(datasets, models, settings, sources, solver)
        ds, model, source = datasets[0], models[0], sources[0]
    settings = settings or InferenceSettings.from_model(model)
    settings.validate(model.source)
    if settings.cross_pass:
        raise ConfigError(
            f"{model.source}: [inference] cross_pass = true needs two or more passes (got one "
            "dataset)"
        )
    if settings.population:
        raise ConfigError(
            f"{model.source}: [inference] population = {list(settings.population)}: needs two "
            "or more passes (got one dataset: nothing to pool)"
        )
    likelihood, defaults = _pass_likelihood(
        _inverse_problem(ds, model, settings, source, solver), settings, model.source
    )
    # chained: columns with the damage_chain prior joined into one chain along the beam
    priors = chained(PriorSet({
        name: settings.priors.get(name, defaults.get(name, default_prior(model, name)))
        for name in likelihood.names
    }))  # fmt: skip
    truths: dict[str, float] = {}
    if int(ds.attrs.get("simulated", 0)):
        truths = {name: _true_multiplier(ds, model, name) for name in settings.free}
        std = _noise_std(ds)
        if settings.sigma == "sample" and std is not None and settings.likelihood == "whitened":
            truths["sigma"] = std
        if isinstance(likelihood, NoiseHyperLikelihood) and std is not None:
            from vbi_bayes.io import dataset_model

            truths.update(true_noise_parameters(dataset_model(ds), std, likelihood))
        if isinstance(likelihood, NoiseHyperLikelihood) and "noise_white_sd" in ds.attrs:
            channels = [str(c) for c in ds["channel"].values]  # a simulated sensor's record
            truths.update(true_sensor_parameters(ds.attrs, channels, likelihood))
    return PosteriorProblem(likelihood, priors, settings, truths,
                            sensor_sds=(sensor_noise_sd(ds, model),))  # fmt: skip


def _pass_likelihood(
    problem: InverseProblem, settings: InferenceSettings, source: str
) -> tuple[Likelihood, dict[str, str]]:
    """The likelihood of one dataset (or pass) under the settings, and the default priors of
    its noise hyper-parameters where they are sampled. A noise model other than white gets
    its hyper-parameters by maximum likelihood at the nominal parameters, then held (a
    plug-in, per pass), or sampled (`NoiseHyperLikelihood`); the white model's noise sd,
    sqrt(Q/n) at the nominal parameters, starts the plug-in's search and centres the sampled
    sds' default priors."""
    sigma = None if settings.sigma == "marginal" else settings.sigma
    if settings.discrepancy != "none":
        from vbi_bayes.likelihood.discrepancy import DiscrepancyLikelihood

        return DiscrepancyLikelihood(problem, sigma, settings.discrepancy), {}
    likelihood = make_likelihood(settings.likelihood, problem, sigma)
    noise = settings.noise
    if noise.takes_sigma:
        out = with_body_equation(likelihood, problem, settings.body_equation)
        plain = out is likelihood and isinstance(likelihood, WhitenedLikelihood)
        if not problem.initial_state_unknown or plain:
            return out, {}
    if problem.initial_state_unknown:  # docs/model.md section 9a: only there marginalised
        raise ConfigError(
            f"{source}: a record that starts mid-drive (initial state unknown): only the "
            "whitened likelihood with white noise and without the body equation marginalises "
            f"it (likelihood {settings.likelihood}, noise model {settings.noise_model}, "
            f"body_equation {settings.body_equation})"
        )
    nominal = problem.space.nominal()
    white_sd = white_noise_sd(likelihood)
    if settings.noise_hyper == "plugin" and problem.space.vehicle_names:
        return _vehicle_free_plugin(problem, settings, likelihood, white_sd, source), {}
    if settings.noise_hyper == "plugin":
        return make_noise_likelihood(problem, noise, nominal, white_sd), {}
    likelihood = NoiseHyperLikelihood(problem, noise)
    names = likelihood.noise_names
    unknown = [n for n in settings.priors if settings.is_noise_name(n) and n not in names]
    if unknown:
        raise ConfigError(
            f"{source}: [inference.priors] {', '.join(unknown)}: not a noise "
            f"hyper-parameter of this vehicle (valid: {', '.join(names)})"
        )
    return likelihood, likelihood.default_priors(white_sd)


def _vehicle_free_plugin(
    problem: InverseProblem,
    settings: InferenceSettings,
    white: Likelihood,
    white_sd: float,
    source: str,
) -> Likelihood:
    """A noise model of white channels ('channels', or a registered one with
    `white_channels`) with vehicle parameters free: its hyper-parameters estimated, then each
    channel's sd held as the vehicle-free banded likelihood's channel scales (sigma = 1,
    m/s^2), with the body equation as `settings.body_equation` says (for `white`, the
    problem's white-noise likelihood). The sds are the maximum of the bridge-only
    likelihood at the nominal bridge plus, where the body equation is on, its residual's: the
    body channels reach e only weakly, b mostly through them. Both at the body equation's own
    estimate of the suspension (the nominal vehicle otherwise)."""
    noise = settings.noise
    if not noise.white_channels:
        white = [repr(m.name) for m in NOISE_MODELS.values()
                 if m.white_channels and not m.takes_sigma]  # fmt: skip
        raise ConfigError(
            f"{source}: [inference] noise_model = {settings.noise_model!r} with vehicle "
            f"parameters free: not supported (use {' or '.join(white)}, or hold the vehicle)"
        )
    with_body = with_body_equation(white, problem, settings.body_equation)
    model, extra = problem.model, None
    if isinstance(with_body, WithBodyEquation):
        body = with_body.body
        model = dataclasses.replace(model, vehicle=problem.space.vehicle_config(body.reference))
    vehicle = set(problem.space.vehicle_names)
    bridge = [n for n in problem.space.names if n not in vehicle] or ["EI"]
    held = InverseProblem(problem.measurement, model, bridge, solver=problem.solver)
    hyper_likelihood = NoiseHyperLikelihood(held, noise)

    def scales(hyper: np.ndarray) -> np.ndarray:
        """Each vehicle channel's sd (white noise) under the hyper-parameters."""
        return np.array([c.sd for c in hyper_likelihood.channel_noise(np.asarray(hyper))])

    if isinstance(with_body, WithBodyEquation):

        def extra(hyper: np.ndarray) -> float:
            return body.log_density(body.reference, scales(hyper))

    hyper = estimate_noise(hyper_likelihood, held.space.nominal(), white_sd, extra=extra)
    likelihood = WhitenedLikelihood(problem, 1.0, channel_scales=scales(hyper),
                                    noise_model=noise.name)  # fmt: skip
    return with_body_equation(likelihood, problem, settings.body_equation)


def _true_multiplier(ds: xr.Dataset, model: Model, name: str) -> float:
    """`identify.parameters.true_multiplier` of the model a simulated dataset was made with
    (1.0 where the dataset holds no readable model)."""
    from vbi_bayes.errors import VBIError
    from vbi_bayes.identify.parameters import true_multiplier
    from vbi_bayes.io import dataset_model

    try:
        data_model = dataset_model(ds)
    except VBIError:
        return 1.0
    return true_multiplier(data_model, model, name)


def _inverse_problem(
    ds: xr.Dataset, model: Model, settings: InferenceSettings, source: str, solver: str
) -> InverseProblem:
    channels = build_vehicle(model.vehicle).dof_names
    measurement = Measurement.from_dataset(ds, channels, source)
    highpass = settings.highpass if settings.likelihood == "highpass" else None
    return InverseProblem(measurement, model, settings.free, highpass=highpass, solver=solver)


def as_passes(
    datasets: Sequence[xr.Dataset], model: Model | Sequence[Model], source: str | Sequence[str]
) -> tuple[list[xr.Dataset], list[Model], list[str]]:
    """The passes as three lists of the same length (one model or source for all is
    repeated)."""
    datasets = list(datasets)
    if not datasets:
        raise ConfigError("no datasets given: a posterior needs at least one pass")
    models = [model] * len(datasets) if isinstance(model, Model) else list(model)
    if isinstance(source, str):
        sources = [source if len(datasets) == 1 else f"{source} (pass {k})"
                   for k in range(1, len(datasets) + 1)]  # fmt: skip
    else:
        sources = [str(s) for s in source]
    if len(models) != len(datasets) or len(sources) != len(datasets):
        raise ConfigError(
            f"{len(datasets)} datasets need as many models and sources "
            f"(got {len(models)} and {len(sources)})"
        )
    return datasets, models, sources


def _build_multipass(
    datasets: list[xr.Dataset],
    models: list[Model],
    settings: InferenceSettings | None,
    sources: list[str],
    solver: str,
) -> PosteriorProblem:
    """The posterior of several passes: one likelihood per pass, summed."""
    settings = settings or InferenceSettings.from_model(models[0])
    settings.validate(models[0].source)
    if not settings.noise.takes_sigma and settings.noise_hyper == "sample":
        raise ConfigError(
            f"{models[0].source}: [inference] noise_hyper = 'sample': one dataset at a time "
            "(several passes take each pass's plug-in estimate: noise_hyper = 'plugin')"
        )
    problems = [_inverse_problem(d, m, settings, s, solver)
                for d, m, s in zip(datasets, models, sources, strict=True)]  # fmt: skip
    passes = [_pass_likelihood(p, settings, m.source)[0]
              for p, m in zip(problems, models, strict=True)]  # fmt: skip
    cross = None
    if settings.cross_pass:
        from vbi_bayes.io import dataset_lane

        # each pass's noise as its own likelihood holds it (a white sd or per channel)
        noises = [pass_noise(lik) for lik in passes]
        lanes = [dataset_lane(d, s) for d, s in zip(datasets, sources, strict=True)]
        cross = CrossPassTerm(problems, lanes=lanes, noises=noises)
    likelihood = MultiPassLikelihood(passes, cross_pass=cross)
    # A pass's own parameter NAME@k takes the prior given for NAME.
    priors = chained(PriorSet({
        name: settings.priors.get(name.partition("@")[0], default_prior(models[0], name))
        for name in likelihood.names
    }))  # fmt: skip
    simulated = [bool(int(d.attrs.get("simulated", 0))) for d in datasets]
    truths: dict[str, float] = {}
    for name in likelihood.names:
        base, _, k = name.partition("@")
        known = simulated[int(k) - 1] if k else all(simulated)
        if base == "sigma":
            std = _noise_std(datasets[int(k) - 1])
            if known and std is not None and settings.likelihood == "whitened":
                truths[name] = std
        elif known:
            truths[name] = _true_multiplier(datasets[int(k or 1) - 1], models[int(k or 1) - 1],
                                            base)  # fmt: skip
    sensor_sds = tuple(sensor_noise_sd(d, m) for d, m in zip(datasets, models, strict=True))
    if settings.population:
        likelihood, priors = population_posterior(likelihood, priors, settings, models[0].source)
    return PosteriorProblem(likelihood, priors, settings, truths, sources=tuple(sources),
                            models=tuple(models), sensor_sds=sensor_sds)  # fmt: skip


def population_posterior(
    likelihood: MultiPassLikelihood, priors: PriorSet, settings: InferenceSettings, source: str
) -> tuple[HyperColumns, PriorSet]:
    """The likelihood and prior with ``settings.population``'s vehicle parameters tied.

    Their per-pass columns' prior (uniform: the box) and the hyper-priors ``NAME.median``,
    ``NAME.spread`` from ``settings.priors`` (defaults `DEFAULT_MEDIAN`, `DEFAULT_SPREAD`):
    `population_prior`; the likelihood gets the hyper-parameters as columns it ignores."""
    from vbi_bayes.priors.distributions import Uniform
    from vbi_bayes.priors.hierarchical import (
        DEFAULT_MEDIAN,
        DEFAULT_SPREAD,
        population_names,
        population_prior,
    )

    where = f"{source}: [inference] population"
    vehicle = likelihood.passes[0].problem.space.vehicle_names
    box, median, spread = {}, {}, {}
    for name in settings.population:
        if name not in vehicle:
            raise ConfigError(f"{where}: {name!r} is not a vehicle parameter (free per pass: "
                              f"{', '.join(vehicle) or 'none'})")  # fmt: skip
        member = priors[f"{name}@1"]
        if not isinstance(member, Uniform):
            raise ConfigError(f"{where}: {name}: its members' prior must be uniform (the box the "
                              f"population is truncated to), got {member.to_spec()}")  # fmt: skip
        box[name] = member.support
        m, s = population_names(name)
        median[name] = settings.priors.get(m, DEFAULT_MEDIAN)
        spread[name] = settings.priors.get(s, DEFAULT_SPREAD)
    hier = population_prior(likelihood.names, settings.population, priors, box, median, spread)
    return HyperColumns(likelihood, hier.names[likelihood.ndim :]), hier


def observed_passes(datasets: Sequence[xr.Dataset]) -> xr.Dataset:
    """Every pass's measured accelerations in one dataset (the ``observed_data`` group):
    ``acceleration_pass{k}`` over its own axes ``time_pass{k}``, ``channel_pass{k}``."""
    out = {}
    for k, ds in enumerate(datasets, 1):
        # own dims per pass: the passes' time axes (and vehicles' channels) differ
        acc = ds["acceleration"].rename({"time": f"time_pass{k}", "channel": f"channel_pass{k}"})
        out[f"acceleration_pass{k}"] = acc
    observed = xr.Dataset(out)
    observed.attrs["passes"] = len(datasets)
    return observed
