"""From a dataset and a model file to a posterior: the Python API behind `vbi-bayes sample`.

The `[inference]` section of a model file (all keys optional):

    [inference]
    free = ["EI", "rhoA"]          # free parameters (multipliers of the nominal values)
    likelihood = "whitened"        # "whitened" (default), "iid" or "highpass"
    sigma = "marginal"             # a number, "marginal" (Jeffreys, analytic) or "sample"
    highpass = 0.05                # cycles/m, for likelihood = "highpass"
    init = "fit"                   # "prior", or "fit": walkers in a ball around the MAP
    [inference.priors]
    EI = {dist = "uniform", lower = 0.5, upper = 1.5}
    rhoA = "uniform:0.5:2.0"
    [inference.sampler]            # any SamplerSettings field
    nwalkers = 32
    max_steps = 5000
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize
import xarray as xr

from ..config import Model, model_to_toml
from ..errors import ConfigError
from ..identify.inverse import InverseProblem, Measurement
from ..physics.vehicle import build_vehicle
from .likelihood import LIKELIHOODS, Likelihood, make_likelihood
from .noise_hyper import NOISE_MODELS, make_noise_likelihood
from .priors import PriorSet, Uniform
from .sampling import SamplerSettings, run_sampler

DEFAULT_FREE = ("EI", "rhoA")
INFERENCE_KEYS = (
    "free", "likelihood", "sigma", "highpass", "init", "priors", "sampler", "noise_model",
)  # fmt: skip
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
    priors: dict[str, Any] = field(default_factory=dict)
    sampler: dict[str, Any] = field(default_factory=dict)
    noise_model: str = "white"  # see inference.noise_hyper: "white", "channels", "ar1"

    @classmethod
    def from_model(cls, model: Model) -> InferenceSettings:
        raw = dict(model.inference)
        for key in raw:
            if key not in INFERENCE_KEYS:
                raise ConfigError(
                    f"{model.source}: [inference] unknown key '{key}'; valid keys: "
                    f"{', '.join(INFERENCE_KEYS)}"
                )
        s = cls()
        if "free" in raw:
            free = raw["free"]
            if isinstance(free, str):
                free = [f.strip() for f in free.split(",") if f.strip()]
            s.free = tuple(free)
        for key in ("likelihood", "sigma", "highpass", "init", "noise_model"):
            if key in raw:
                setattr(s, key, raw[key])
        s.priors = dict(raw.get("priors", {}))
        s.sampler = dict(raw.get("sampler", {}))
        s.validate(model.source)
        return s

    def validate(self, source: str = "<settings>") -> None:
        where = f"{source}: [inference]"
        if not self.free or not all(isinstance(f, str) for f in self.free):
            raise ConfigError(f"{where} free: a non-empty list of parameter names")
        if self.noise_model not in NOISE_MODELS:
            raise ConfigError(f"{where} noise_model: unknown {self.noise_model!r} (valid: "
                              f"{', '.join(NOISE_MODELS)})")  # fmt: skip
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
        if self.init not in ("prior", "fit"):
            raise ConfigError(f"{where} init: 'prior' or 'fit', got {self.init!r}")
        if self.likelihood == "highpass" and self.highpass is None:
            raise ConfigError(f"{where} highpass: the highpass likelihood needs a cut-off")
        unknown = set(self.sampler) - {f.name for f in dataclasses.fields(SamplerSettings)}
        if unknown:
            raise ConfigError(f"{where}.sampler unknown key(s): {', '.join(sorted(unknown))}")
        names = set(self.free) | ({"sigma"} if self.sigma == "sample" else set())
        extra = set(self.priors) - names
        if extra:
            raise ConfigError(
                f"{where}.priors: prior for {', '.join(sorted(extra))}, which is not free"
            )
        if self.sigma == "sample" and "sigma" not in self.priors:
            raise ConfigError(f"{where}.priors: sigma = 'sample' needs a prior for 'sigma'")


@dataclass
class PosteriorProblem:
    """Likelihood and priors of one data set: what a sampler needs."""

    likelihood: Likelihood
    priors: PriorSet
    settings: InferenceSettings
    truths: dict[str, float]

    @property
    def names(self) -> tuple[str, ...]:
        return self.priors.names

    def log_posterior(self, theta: np.ndarray) -> np.ndarray:
        theta = np.atleast_2d(theta)
        lp = self.priors.logpdf(theta)
        out = np.full(theta.shape[0], -np.inf)
        ok = np.isfinite(lp)
        if ok.any():
            out[ok] = lp[ok] + self.likelihood(theta[ok])
        return out

    def fit(self, seed: int = 0, maxiter: int = 60) -> np.ndarray:
        """Maximum a posteriori estimate by differential evolution (batched) then polish."""
        lo, hi = self.priors.support
        lo = np.maximum(lo, -1e6)
        hi = np.minimum(hi, 1e6)

        def neg(x: np.ndarray) -> np.ndarray:
            v = -self.log_posterior(np.atleast_2d(x.T) if x.ndim > 1 else x[None, :])
            return np.where(np.isfinite(v), v, 1e300)

        res = scipy.optimize.differential_evolution(
            neg, list(zip(lo, hi, strict=True)), seed=seed, maxiter=maxiter, polish=False,
            vectorized=True, updating="deferred", tol=1e-10, popsize=16,
        )  # fmt: skip
        local = scipy.optimize.minimize(
            lambda x: float(neg(x)[0]), res.x, method="Nelder-Mead",
            bounds=list(zip(lo, hi, strict=True)),
            options={"xatol": 1e-9, "fatol": 1e-6, "maxiter": 4000},
        )  # fmt: skip
        return local.x if local.fun <= res.fun else res.x


def _noise_std(ds: xr.Dataset) -> float | None:
    """Standard deviation of the simulated sensor noise, when the data say."""
    A = ds.attrs.get("noise_amplitude")
    if A is None or float(A) <= 0:
        return None
    return float(A) / np.sqrt(3.0) if ds.attrs.get("noise_kind") == "uniform" else float(A)


def build_posterior(
    ds: xr.Dataset,
    model: Model,
    settings: InferenceSettings | None = None,
    *,
    source: str = "<dataset>",
    engine: str = "fast",
) -> PosteriorProblem:
    """Inverse problem, likelihood and priors for a dataset under a model file."""
    settings = settings or InferenceSettings.from_model(model)
    settings.validate(model.source)
    channels = build_vehicle(model.vehicle).dof_names
    measurement = Measurement.from_dataset(ds, channels, source)
    highpass = settings.highpass if settings.likelihood == "highpass" else None
    problem = InverseProblem(measurement, model, settings.free, highpass=highpass, engine=engine)
    sigma = None if settings.sigma == "marginal" else settings.sigma
    likelihood = make_likelihood(settings.likelihood, problem, sigma)
    if settings.noise_model != "white":
        # Hyper-parameters by maximum likelihood at the nominal parameters, then held (a
        # plug-in); the white model's noise sd, sqrt(Q/n), is where the search starts.
        nominal = problem.space.nominal()
        Q, _, n = likelihood.terms(nominal[None, :])
        likelihood = make_noise_likelihood(
            problem, settings.noise_model, nominal, float(np.sqrt(Q[0] / n))
        )
    priors = PriorSet({name: settings.priors.get(name, DEFAULT_PRIOR) for name in likelihood.names})
    truths: dict[str, float] = {}
    if int(ds.attrs.get("simulated", 0)):
        truths = {name: 1.0 for name in settings.free}
        std = _noise_std(ds)
        if settings.sigma == "sample" and std is not None and settings.likelihood == "whitened":
            truths["sigma"] = std
    return PosteriorProblem(likelihood, priors, settings, truths)


def sampler_settings(settings: InferenceSettings, **overrides: Any) -> SamplerSettings:
    values = {**settings.sampler, **{k: v for k, v in overrides.items() if v is not None}}
    return SamplerSettings(**values)


def sample_posterior(
    post: PosteriorProblem,
    sampler: SamplerSettings,
    *,
    model: Model,
    data_file: str = "",
    observed: xr.Dataset | None = None,
) -> xr.DataTree:
    """Run the ensemble sampler on a posterior problem; return the posterior DataTree."""
    # Deterministic for a seed, so a resumed run finds the same centre as the first.
    if post.settings.init == "fit" and sampler.init == "prior":
        center = post.fit(seed=sampler.seed)
        sampler = dataclasses.replace(sampler, init="ball", init_center=tuple(center))
    attrs = {
        "model_toml": model_to_toml(model),
        "truths": json.dumps(post.truths),
        "likelihood": post.likelihood.describe(),
        "data_file": data_file,
        "data_sha256": _sha256(data_file),
        "init_mode": post.settings.init,
    }
    return run_sampler(post.likelihood, post.priors, sampler, attrs=attrs, observed=observed)


def _sha256(path: str) -> str:
    if not path or not Path(path).is_file():
        return ""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
