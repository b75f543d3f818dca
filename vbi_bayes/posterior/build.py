"""From a dataset and a model file to a posterior: the Python API behind `vbi-bayes sample`.

The `[inference]` section of a model file (all keys optional):

    [inference]
    free = ["EI", "rhoA"]          # free parameters (multipliers of the nominal values)
    likelihood = "whitened"        # "whitened" (default), "iid" or "highpass"
    sigma = "marginal"             # a number, "marginal" (Jeffreys, analytic) or "sample"
    highpass = 0.05                # cycles/m, for likelihood = "highpass"
    init = "fit"                   # "fit": walkers start at the modes found (auto) or in a
                                   # ball around the MAP (emcee); "prior": from the prior
    sampler = "auto"               # auto (default), emcee, mcmc, pt, dynesty, grid, importance
    noise_model = "white"          # "white" (default), "channels", "ar1" (`noise_hyper`)
    noise_hyper = "plugin"         # their hyper-parameters: "plugin" (default) or "sample"
    body_equation = "auto"         # the half car's body residual (`body_equation`): "auto"
                                   # (on when a free parameter enters it), "on" or "off"
    data = ["pass1.nc", "pass2.nc"]  # the passes `vbi-bayes sample --model FILE` and
                                   # `vb.sample(model=FILE)` read when given no data
                                   # (paths relative to the model file)
    [inference.priors]
    EI = {dist = "uniform", lower = 0.5, upper = 1.5}
    rhoA = "uniform:0.5:2.0"
    [inference.emcee]              # any SamplerSettings field (also spelled [inference.sampler])
    nwalkers = 32
    max_steps = 5000
    [inference.grid]               # GridSettings of the grid sampler (likewise pt, dynesty)
    coarse_1d = 2000

Samplers (`vbi_bayes.samplers`, one registry): ``auto`` runs the cheapest sampler that is
exact enough after the scan (grid, importance or mcmc: `samplers.auto`). ``mcmc`` is emcee
with the modes of a likelihood scan: the scan (`modes.scan_modes`) runs along each free
parameter through the MAP, the walkers of every ensemble start in the modes found (in
proportion to their Laplace masses)
and a fifth of the moves are exact mode jumps (`moves.ModeJumpMove`), so walkers move between
modes and the mode masses come out right. ``emcee`` is the plain ensemble sampler (no
scan-informed moves); the scan still runs, for the modes table and the check that no mode was
missed. ``engine = ...`` is the older spelling of ``sampler = ...``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize
import xarray as xr

from vbi_bayes.config import Model, model_to_toml
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood.body_equation import BODY_EQUATION, WithBodyEquation, with_body_equation
from vbi_bayes.likelihood.core import (
    LIKELIHOODS,
    Likelihood,
    WhitenedLikelihood,
    make_likelihood,
    white_noise_sd,
)
from vbi_bayes.likelihood.cross_pass import CrossPassTerm, pass_noise
from vbi_bayes.likelihood.multipass import MultiPassLikelihood
from vbi_bayes.likelihood.noise_hyper import (
    NOISE_HYPER,
    NOISE_MODELS,
    NoiseHyperLikelihood,
    default_noise_priors,
    estimate_noise,
    make_noise_likelihood,
    true_noise_parameters,
)
from vbi_bayes.physics.vehicle import build_vehicle
from vbi_bayes.posterior.sampling import SamplerSettings, check_attrs
from vbi_bayes.posterior.tree import build_tree
from vbi_bayes.priors.distributions import Uniform
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers import SAMPLERS, get_sampler
from vbi_bayes.samplers.base import Target
from vbi_bayes.samplers.checkpoint import load_prelude, require_resumable, save_prelude
from vbi_bayes.samplers.laplace import ascend
from vbi_bayes.samplers.modes import Scan, scan_modes, search_box
from vbi_bayes.threads import map_batch, threaded, using_threads

DEFAULT_FREE = ("EI", "rhoA")
#: The keys of [inference] besides the samplers' option tables (`inference_keys`).
SETTING_KEYS = (
    "free", "likelihood", "sigma", "highpass", "init", "sampler", "engine", "priors",
    "noise_model", "noise_hyper", "body_equation", "cross_pass", "data",
)  # fmt: skip
#: The emcee / run options table: [inference.emcee], or its older spelling [inference.sampler].
RUN_TABLES = ("emcee", "sampler")


def option_tables() -> tuple[str, ...]:
    """The [inference.<table>] option tables of the registered samplers (grid, pt, ...)."""
    tables = {s.options_table for s in SAMPLERS.values()} - set(RUN_TABLES)
    return tuple(sorted(tables))


def inference_keys() -> tuple[str, ...]:
    """Every key `[inference]` may hold."""
    return (*SETTING_KEYS, "emcee", *option_tables())


#: Free parameters the likelihood does not depend on at all (exactly constant): refused.
CONSTANT_LIKELIHOOD = {
    "I_s": "the pitch inertia does not enter the input profiles the likelihood compares",
    "d3": "the sensor position does not enter the input profiles the likelihood compares",
}
#: Default prior of a free multiplier: uniform over the paper's scan range of EI.
DEFAULT_PRIOR = Uniform(0.5, 1.5)


@dataclass
class InferenceSettings:
    """What to infer and how; from `[inference]`, overridable from the CLI."""

    free: tuple[str, ...] = DEFAULT_FREE
    likelihood: str = "whitened"
    sigma: float | str = "marginal"
    highpass: float | None = None
    init: str = "fit"
    sampler: str = "auto"
    priors: dict[str, Any] = field(default_factory=dict)
    #: [inference.emcee]: `SamplerSettings` fields (emcee's options and every run's seed, ...)
    run_options: dict[str, Any] = field(default_factory=dict)
    #: [inference.<name>] of the other samplers: name -> options
    sampler_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    noise_model: str = "white"  # see likelihood.noise_hyper: "white", "channels", "ar1"
    noise_hyper: str = "plugin"  # the noise model's hyper-parameters: "plugin" or "sample"
    body_equation: str = "auto"  # see likelihood.body_equation: "auto", "on", "off"
    cross_pass: bool = False  # the passes' road consistency (likelihood.cross_pass)
    #: The data files of the passes, as written in the file (see `inference_data_files`).
    data: tuple[str, ...] = ()

    @classmethod
    def from_model(cls, model: Model) -> InferenceSettings:
        raw = dict(model.inference)
        valid = inference_keys()
        for key in raw:
            if key not in valid:
                raise ConfigError(
                    f"{model.source}: [inference] unknown key '{key}'; valid keys: "
                    f"{', '.join(valid)}"
                )
        raw = _sampler_keys(raw, model.source)
        s = cls()
        if "free" in raw:
            free = raw["free"]
            if isinstance(free, str):
                free = [f.strip() for f in free.split(",") if f.strip()]
            s.free = tuple(free)
        for key in ("likelihood", "sigma", "highpass", "init", "sampler", "noise_model",
                    "noise_hyper", "body_equation", "cross_pass"):  # fmt: skip
            if key in raw:
                setattr(s, key, raw[key])
        if "data" in raw:
            data = [raw["data"]] if isinstance(raw["data"], str) else raw["data"]
            if (
                not isinstance(data, list)
                or not data
                or not all(isinstance(d, str) and d.strip() for d in data)
            ):
                raise ConfigError(
                    f"{model.source}: [inference] data: a file name or a non-empty list of "
                    f"file names (got {raw['data']!r})"
                )
            s.data = tuple(data)
        s.priors = dict(raw.get("priors", {}))
        s.run_options = dict(raw.get("emcee", {}))
        s.sampler_options = {k: dict(raw[k]) for k in option_tables() if k in raw}
        s.validate(model.source)
        return s

    def validate(self, source: str = "<settings>") -> None:
        where = f"{source}: [inference]"
        if not self.free or not all(isinstance(f, str) for f in self.free):
            raise ConfigError(f"{where} free: a non-empty list of parameter names")
        if self.noise_model not in NOISE_MODELS:
            raise ConfigError(f"{where} noise_model: unknown {self.noise_model!r} (valid: "
                              f"{', '.join(NOISE_MODELS)})")  # fmt: skip
        if self.noise_hyper not in NOISE_HYPER:
            raise ConfigError(f"{where} noise_hyper: unknown {self.noise_hyper!r} (valid: "
                              f"{', '.join(NOISE_HYPER)})")  # fmt: skip
        if self.body_equation not in BODY_EQUATION:
            raise ConfigError(f"{where} body_equation: unknown {self.body_equation!r} (valid: "
                              f"{', '.join(BODY_EQUATION)})")  # fmt: skip
        if self.body_equation == "on" and (
            self.likelihood != "whitened" or self.noise_model != "white"
        ):
            raise ConfigError(
                f"{where} body_equation = 'on' needs the whitened likelihood with the white "
                "noise model"
            )
        if not isinstance(self.cross_pass, bool):
            raise ConfigError(f"{where} cross_pass: true or false, got {self.cross_pass!r}")
        if self.cross_pass and (
            self.likelihood != "whitened" or self.noise_hyper == "sample" or self.sigma == "sample"
        ):
            raise ConfigError(
                f"{where} cross_pass = true needs the whitened likelihood with the noise held "
                "(sigma 'marginal' or a number, noise_hyper 'plugin'): the term plugs in each "
                "pass's noise"
            )
        if self.noise_hyper == "sample" and self.noise_model == "white":
            raise ConfigError(
                f"{where} noise_hyper = 'sample' needs noise_model 'channels' or 'ar1' (the "
                "white model's one sd is sampled with sigma = 'sample')"
            )
        if self.noise_model != "white" and (
            self.likelihood != "whitened" or self.sigma != "marginal"
        ):
            raise ConfigError(
                f"{where} noise_model = {self.noise_model!r} needs the whitened likelihood "
                "with sigma = 'marginal' (the noise model sets the sds)"
            )
        if self.likelihood not in LIKELIHOODS:
            raise ConfigError(
                f"{where} likelihood: unknown '{self.likelihood}' (valid: {', '.join(LIKELIHOODS)})"
            )
        if isinstance(self.sigma, str):
            if self.sigma not in ("marginal", "sample"):
                raise ConfigError(f"{where} sigma: a number, 'marginal' or 'sample'")
        elif isinstance(self.sigma, bool) or not (
            isinstance(self.sigma, int | float) and self.sigma > 0
        ):
            raise ConfigError(f"{where} sigma: must be > 0, got {self.sigma!r}")
        for name in self.free:
            if name in CONSTANT_LIKELIHOOD:
                raise ConfigError(
                    f"{where} free: '{name}' cannot be a free parameter: the log-likelihood is "
                    f"exactly constant in it ({CONSTANT_LIKELIHOOD[name]})"
                )
        get_sampler(self.sampler, f"{where} sampler")
        if self.init not in ("prior", "fit"):
            raise ConfigError(f"{where} init: 'prior' or 'fit', got {self.init!r}")
        if self.likelihood == "highpass" and self.highpass is None:
            raise ConfigError(f"{where} highpass: the highpass likelihood needs a cut-off")
        unknown = set(self.run_options) - {
            f.name for f in dataclasses.fields(SamplerSettings) if f.name != "jump"
        }
        if unknown:
            raise ConfigError(f"{where}.emcee unknown key(s): {', '.join(sorted(unknown))}")
        names = set(self.free) | ({"sigma"} if self.sigma == "sample" else set())
        extra = {n for n in set(self.priors) - names if not self.is_noise_name(n)}
        if extra:
            raise ConfigError(
                f"{where}.priors: prior for {', '.join(sorted(extra))}, which is not free"
            )
        if self.sigma == "sample" and "sigma" not in self.priors:
            raise ConfigError(f"{where}.priors: sigma = 'sample' needs a prior for 'sigma'")

    def is_noise_name(self, name: str) -> bool:
        """Whether `name` may be a sampled noise hyper-parameter (sigma_<channel>,
        phi_<channel>; checked against the vehicle's channels by `build_posterior`)."""
        prefixes = ("sigma_", "phi_") if self.noise_model == "ar1" else ("sigma_",)
        return self.noise_hyper == "sample" and name.startswith(prefixes)


@dataclass
class PosteriorProblem:
    """Likelihood and priors of one data set: what a sampler needs."""

    likelihood: Likelihood | MultiPassLikelihood
    priors: PriorSet
    settings: InferenceSettings
    truths: dict[str, float]
    #: Multi-pass only: each pass's data source and nominal model (empty for one dataset).
    sources: tuple[str, ...] = ()
    models: tuple[Model, ...] = ()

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
        return local if neg(local)[0] <= res.fun else res.x


def inference_data_files(model: Model) -> list[Path]:
    """The data files that the model's ``[inference] data`` names, each relative to the
    model file's folder (to the working directory for a model that is not read from a file),
    for a caller given no data; none named, or a missing file, is a ConfigError naming it."""
    files = InferenceSettings.from_model(model).data
    if not files:
        raise ConfigError(f"{model.source}: no data given and its [inference] has no data")
    base = Path(model.source).parent if Path(model.source).is_file() else Path()
    out = []
    for name in files:
        path = base / name
        if not path.is_file():
            raise ConfigError(f"{model.source}: [inference] data: {name}: no such file ({path})")
        out.append(path)
    return out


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
    likelihood, defaults = _pass_likelihood(
        _inverse_problem(ds, model, settings, source, solver), settings, model.source
    )
    priors = PriorSet({
        name: settings.priors.get(name, defaults.get(name, DEFAULT_PRIOR))
        for name in likelihood.names
    })  # fmt: skip
    truths: dict[str, float] = {}
    if int(ds.attrs.get("simulated", 0)):
        truths = {name: _true_multiplier(ds, model, name) for name in settings.free}
        std = _noise_std(ds)
        if settings.sigma == "sample" and std is not None and settings.likelihood == "whitened":
            truths["sigma"] = std
        if isinstance(likelihood, NoiseHyperLikelihood) and std is not None:
            from vbi_bayes.io import dataset_model

            truths.update(true_noise_parameters(dataset_model(ds), std, likelihood.noise_names))
    return PosteriorProblem(likelihood, priors, settings, truths)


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
    likelihood = make_likelihood(settings.likelihood, problem, sigma)
    if settings.noise_model == "white":
        return with_body_equation(likelihood, problem, settings.body_equation), {}
    nominal = problem.space.nominal()
    white_sd = white_noise_sd(likelihood)
    if settings.noise_hyper == "plugin" and problem.space.vehicle_names:
        return _vehicle_free_plugin(problem, settings, likelihood, white_sd, source), {}
    if settings.noise_hyper == "plugin":
        return make_noise_likelihood(problem, settings.noise_model, nominal, white_sd), {}
    likelihood = NoiseHyperLikelihood(problem, settings.noise_model)
    names = likelihood.noise_names
    unknown = [n for n in settings.priors if settings.is_noise_name(n) and n not in names]
    if unknown:
        raise ConfigError(
            f"{source}: [inference.priors] {', '.join(unknown)}: not a noise "
            f"hyper-parameter of this vehicle (valid: {', '.join(names)})"
        )
    return likelihood, default_noise_priors(names, white_sd)


def _vehicle_free_plugin(
    problem: InverseProblem,
    settings: InferenceSettings,
    white: Likelihood,
    white_sd: float,
    source: str,
) -> Likelihood:
    """Noise model 'channels' with vehicle parameters free: each channel's sd estimated, then
    held as the vehicle-free banded likelihood's channel scales (sigma = 1, m/s^2), with the
    body equation as `settings.body_equation` says (for `white`, the problem's white-noise
    likelihood). The sds are the maximum of the bridge-only
    likelihood at the nominal bridge plus, where the body equation is on, its residual's: the
    body channels reach e only weakly, b mostly through them. Both at the body equation's own
    estimate of the suspension (the nominal vehicle otherwise)."""
    if settings.noise_model != "channels":
        raise ConfigError(
            f"{source}: [inference] noise_model = {settings.noise_model!r} with vehicle "
            "parameters free: not supported (use 'channels', or hold the vehicle)"
        )
    with_body = with_body_equation(white, problem, settings.body_equation)
    model, extra = problem.model, None
    if isinstance(with_body, WithBodyEquation):
        body = with_body.body
        model = dataclasses.replace(model, vehicle=problem.space.vehicle_config(body.reference))
    vehicle = set(problem.space.vehicle_names)
    bridge = [n for n in problem.space.names if n not in vehicle] or ["EI"]
    held = InverseProblem(problem.measurement, model, bridge, solver=problem.solver)
    hyper_likelihood = NoiseHyperLikelihood(held, "channels")

    def scales(sds: np.ndarray) -> np.ndarray:
        return hyper_likelihood.split(np.asarray(sds)[None, :])[0][0]

    if isinstance(with_body, WithBodyEquation):

        def extra(sds: np.ndarray) -> float:
            return body.log_density(body.reference, scales(sds))

    sds = estimate_noise(hyper_likelihood, held.space.nominal(), white_sd, extra=extra)
    likelihood = WhitenedLikelihood(problem, 1.0, channel_scales=scales(sds))
    return with_body_equation(likelihood, problem, settings.body_equation)


def _true_multiplier(ds: xr.Dataset, model: Model, name: str) -> float:
    """The multiplier of ``model``'s value that a simulated dataset's own model has: 1.0
    when the data were simulated with the nominal model; e.g. 0.8 for EI_j of a damaged
    bridge sampled against the intact one (1.0 where either value is not one number)."""
    from vbi_bayes.errors import VBIError
    from vbi_bayes.identify.parameters import nominal_value
    from vbi_bayes.io import dataset_model

    try:
        true, nominal = nominal_value(dataset_model(ds), name), nominal_value(model, name)
    except VBIError:
        return 1.0
    return 1.0 if true is None or not nominal else float(true / nominal)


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
    if settings.noise_model != "white" and settings.noise_hyper == "sample":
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
        noise = [pass_noise(lik) for lik in passes]
        lanes = [dataset_lane(d, s) for d, s in zip(datasets, sources, strict=True)]
        cross = CrossPassTerm(problems, [n[0] for n in noise], lanes, [n[1] for n in noise])
    likelihood = MultiPassLikelihood(passes, cross_pass=cross)
    # A pass's own parameter NAME@k takes the prior given for NAME.
    priors = PriorSet({
        name: settings.priors.get(name.partition("@")[0], DEFAULT_PRIOR)
        for name in likelihood.names
    })  # fmt: skip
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
    return PosteriorProblem(likelihood, priors, settings, truths, sources=tuple(sources),
                            models=tuple(models))  # fmt: skip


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


def sampler_settings(settings: InferenceSettings, **overrides: Any) -> SamplerSettings:
    """The run's `SamplerSettings`: [inference.emcee] with `overrides` replacing them."""
    values = {**settings.run_options, **{k: v for k, v in overrides.items() if v is not None}}
    return SamplerSettings(**values)


def _sampler_keys(raw: dict[str, Any], source: str) -> dict[str, Any]:
    """[inference] with the older spellings read: ``engine = NAME`` for ``sampler = NAME``
    and the table [inference.sampler] for [inference.emcee]."""
    raw = dict(raw)
    if isinstance(raw.get("sampler"), dict):
        if "emcee" in raw:
            raise ConfigError(
                f"{source}: [inference.sampler] and [inference.emcee] are one table "
                "(emcee's options; [inference.sampler] is its older name): give one"
            )
        raw["emcee"] = raw.pop("sampler")
    if "engine" in raw:
        if "sampler" in raw:
            raise ConfigError(
                f"{source}: [inference] engine and sampler name the same choice (engine is "
                "the older key): give sampler only"
            )
        raw["sampler"] = raw.pop("engine")
    return raw


def _prelude(post: PosteriorProblem, seed: int, checkpoint, resume: bool, fingerprint) -> Scan:
    """MAP fit and likelihood scan; stored beside a checkpoint so that a resume reuses them
    (a resumed run starts from exactly the same modes without recomputing them)."""
    saved = load_prelude(checkpoint, fingerprint) if resume else None
    if saved is not None:
        return Scan.from_json(saved["scan"])
    center = post.fit(seed=seed)
    scan = scan_modes(post.log_posterior, post.priors, center)
    if checkpoint is not None:
        save_prelude(checkpoint, fingerprint, {"map": center.tolist(), "scan": scan.to_json()})
    return scan


def sample_posterior(
    post: PosteriorProblem,
    run: SamplerSettings,
    *,
    model: Model,
    data_file: str = "",
    observed: xr.Dataset | None = None,
    sampler: str | None = None,
) -> xr.DataTree:
    """Sample a posterior problem with a sampler (default `post.settings.sampler`, auto);
    return the posterior DataTree (`tree.build_tree`: the same groups for every sampler).

    `run` holds the emcee settings and, for every sampler, the seed, checkpoint, resume and
    progress; another sampler's own options come from its ``[inference.<name>]`` table.
    The likelihood's batches run on `run.threads` threads (`vbi_bayes.threads`).
    """
    with using_threads(run.threads):
        return _sample_posterior(post, run, model, data_file, observed, sampler)


def _sample_posterior(post, run, model, data_file, observed, sampler) -> xr.DataTree:
    chosen = get_sampler(sampler or post.settings.sampler)
    attrs = check_attrs({
        "model_toml": model_to_toml(model),
        "truths": json.dumps(post.truths),
        "likelihood": post.likelihood.describe(),
        "data_file": data_file,
        "data_sha256": _sha256(data_file),
        "init_mode": post.settings.init,
        **_pass_attrs(post),
    })  # fmt: skip
    target = Target(
        threaded(post.likelihood),
        post.priors,
        {
            "data_sha256": attrs["data_sha256"],
            "likelihood": attrs["likelihood"],
            "free_parameters": list(post.names),
            "priors": post.priors.to_spec(),
        },
    )
    require_resumable(run.checkpoint, run.resume)
    # Bad settings are refused before the MAP fit and the scan, which take a while (and
    # would leave a prelude file behind the error).
    if chosen.options_table == "sampler":
        settings = chosen.settings(run)
    else:
        options = {
            **chosen.defaults_from(run),
            **post.settings.sampler_options.get(chosen.name, {}),
        }
        settings = chosen.settings(options)
    chosen.check(target, settings)
    scan = _prelude(post, run.seed, run.checkpoint, run.resume, target.fingerprint)
    settings, start = chosen.prepare(settings, scan, post.priors, post.settings.init, run.seed)
    result = chosen.run(target, settings, seed=run.seed, checkpoint=run.checkpoint,
                        resume=run.resume, progress=run.progress, start=start)  # fmt: skip
    return build_tree(result, post.priors, seed=run.seed, attrs=attrs,
                      observed=observed, scan=scan, modes=chosen.modes(result))  # fmt: skip


def _pass_attrs(post: PosteriorProblem) -> dict[str, object]:
    """Multi-pass: every pass's file and sha256 (JSON lists, in pass order; they replace the
    single ``data_file`` / ``data_sha256``, so they enter the checkpoint fingerprint) and each
    pass's model TOML. Nothing for one dataset, whose attributes stay as they were."""
    if not post.sources:
        return {}
    return {
        "passes": len(post.sources),
        "data_file": json.dumps(list(post.sources)),
        "data_sha256": json.dumps([_sha256(s) for s in post.sources]),
        "pass_models_toml": json.dumps([model_to_toml(m) for m in post.models]),
    }


def _sha256(path: str) -> str:
    if not path or not Path(path).is_file():
        return ""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
