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
    noise_model = "white"          # "white" (default), "channels", "ar1", "sensor" (the default
                                   # when [measurement] states noise_density, offset or drift)
                                   # or a registered one (`vbi_bayes.noise`, `noise_hyper`)
    noise_hyper = "plugin"         # their hyper-parameters: "plugin" (default) or "sample"
    body_equation = "auto"         # the half car's body residual (`body_equation`): "auto"
                                   # (on when a free parameter enters it), "on" or "off"
    discrepancy = "none"           # a model-discrepancy GP on the road mismatch: "none"
                                   # (default), "matern32" or "matern52"
    data = ["pass1.nc", "pass2.nc"]  # the passes `vbi-bayes sample --model FILE` and
                                   # `vb.sample(model=FILE)` read when given no data
                                   # (paths relative to the model file)
    population = ["k_s1", "m_s"]   # several passes: these free vehicle parameters per pass
                                   # (k_s1@1, k_s1@2, ...) tied by a population prior
                                   # (`priors.hierarchical`), its hyper-parameters
                                   # k_s1.median, k_s1.spread free (docs/multipass.md)
    [inference.priors]
    EI = {dist = "uniform", lower = 0.5, upper = 1.5}
    rhoA = "uniform:0.5:2.0"
    "k_s1.median" = "uniform:0.7:1.3"       # a population's hyper-priors (these defaults);
    "k_s1.spread" = "loguniform:0.005:0.5"  # k_s1 itself: the members' box (uniform)
    [inference.emcee]              # any SamplerSettings field (also spelled [inference.sampler])
    nwalkers = 32
    max_steps = 5000
    [inference.grid]               # GridSettings of the grid sampler (likewise pt, dynesty)
    coarse_1d = 2000

Samplers (`vbi_bayes.samplers`, one registry): ``auto`` runs the cheapest sampler that is
exact enough after the scan (grid, importance or mcmc: `samplers.auto`). ``mcmc`` is emcee
with the modes of a likelihood scan: the scan (`modes.scan_modes`) runs along each free
parameter through the MAP, the walkers of every ensemble start in the modes found (in
proportion to their Laplace masses) and a fifth of the moves are exact mode jumps
(`moves.ModeJumpMove`), so walkers move between modes and the mode masses come out right.
``emcee`` is the plain ensemble sampler (no scan-informed moves); the scan still runs, for the
modes table and the check that no mode was missed. ``engine = ...`` is the older spelling of
``sampler = ...``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vbi_bayes.config import Model
from vbi_bayes.errors import ConfigError
from vbi_bayes.likelihood.body_equation import BODY_EQUATION
from vbi_bayes.likelihood.noise_hyper import (
    NOISE_HYPER,
)
from vbi_bayes.likelihood.registry import LIKELIHOODS
from vbi_bayes.noise import NOISE_MODELS, get_noise_model
from vbi_bayes.noise.base import NoiseModel
from vbi_bayes.posterior.sampling import SamplerSettings
from vbi_bayes.priors.distributions import Uniform
from vbi_bayes.samplers import SAMPLERS, get_sampler

DEFAULT_FREE = ("EI", "rhoA")


#: The keys of [inference] besides the samplers' option tables (`inference_keys`).
SETTING_KEYS = (
    "free", "likelihood", "sigma", "highpass", "init", "sampler", "engine", "priors",
    "noise_model", "noise_hyper", "body_equation", "cross_pass", "data", "discrepancy",
    "population",  # the population prior of per-pass vehicle parameters (`population_priors`)
    "EI_zones",  # read by identify.parameters (`ei_zones`): EI_1..EI_k are zone multipliers
)  # fmt: skip


#: The emcee / run options table: [inference.emcee], or its older spelling [inference.sampler].
RUN_TABLES = ("emcee", "sampler")


def option_tables() -> tuple[str, ...]:
    """Return the [inference.<table>] option tables of the registered samplers (grid, pt, ...)."""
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


def default_prior(model: Model, name: str) -> Uniform:
    """Give the default prior of a free parameter.

    `DEFAULT_PRIOR` for a multiplier; uniform over its default range for one free in its own
    unit (nominal 0, e.g. the tyre damping c_u1 of a spring-only tyre: 0..5000 N s/m,
    `identify.parameters.OWN_UNIT_RANGES`); a gain 0.8..1.2, speed_scale 0.9..1.1
    (`identify.parameters.MULTIPLIER_RANGES`).
    """
    from vbi_bayes.identify.parameters import in_own_unit, multiplier_range, own_unit_range

    base = name.partition("@")[0]
    if in_own_unit(model, base):
        return Uniform(*own_unit_range(base))
    # A sensor gain or the speed: a range of its own (`MULTIPLIER_RANGES`).
    rng = multiplier_range(base)
    return Uniform(*rng) if rng else DEFAULT_PRIOR


#: The default noise model of data whose model states a sensor in physical units
#: (``[measurement] noise_density``, ``offset`` or ``drift``; docs/sensors.md).
SENSOR_NOISE_MODEL = "sensor"
#: ... and of one whose density's noise enters before the anti-aliasing filter
#: (``noise_stage = "before_filter"`` with an ``output_rate``; `noise.sensor_filtered`).
FILTERED_SENSOR_NOISE_MODEL = "sensor_filtered"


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
    noise_model: str = "white"  # a registered noise model (vbi_bayes.noise): "white", ...
    noise_hyper: str = "plugin"  # the noise model's hyper-parameters: "plugin" or "sample"
    body_equation: str = "auto"  # see likelihood.body_equation: "auto", "on", "off"
    cross_pass: bool = False  # the passes' road consistency (likelihood.cross_pass)
    #: A model-discrepancy term on the road mismatch (likelihood.discrepancy): "none",
    #: "matern32" or "matern52"
    discrepancy: str = "none"
    #: The data files of the passes, as written in the file (see `inference_data_files`).
    data: tuple[str, ...] = ()
    #: Vehicle parameters free per pass and tied by a population prior (several passes;
    #: `priors.hierarchical`): their hyper-parameters NAME.median, NAME.spread are free too.
    population: tuple[str, ...] = ()

    @classmethod
    def from_model(cls, model: Model) -> InferenceSettings:
        """Read and validate the model's ``[inference]`` (its older spellings included)."""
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
        m = model.measurement  # a sensor with an offset or a drift: the model that has them
        if m.noise_density or m.offset or m.drift:
            s.noise_model = SENSOR_NOISE_MODEL
        if m.noise_density and m.noise_stage == "before_filter" and m.output_rate:
            s.noise_model = FILTERED_SENSOR_NOISE_MODEL  # its noise low-passed with the signal
        if "free" in raw:
            free = raw["free"]
            if isinstance(free, str):
                free = [f.strip() for f in free.split(",") if f.strip()]
            s.free = tuple(free)
        for key in ("likelihood", "sigma", "highpass", "init", "sampler", "noise_model",
                    "noise_hyper", "body_equation", "cross_pass", "discrepancy"):  # fmt: skip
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
        if "population" in raw:
            s.population = _population_names(raw["population"], model.source)
        s.priors = _hyper_prior_keys(dict(raw.get("priors", {})))
        s.run_options = dict(raw.get("emcee", {}))
        s.sampler_options = {k: dict(raw[k]) for k in option_tables() if k in raw}
        s.validate(model.source)
        return s

    def _validate_discrepancy(self, where: str, noise: NoiseModel) -> None:
        """Check the discrepancy term's settings.

        A known kernel, on the whitened likelihood of the white noise model with sigma
        marginal or given, one pass (`likelihood.discrepancy`).
        """
        from vbi_bayes.likelihood.discrepancy import DISCREPANCY

        if self.discrepancy not in DISCREPANCY:
            raise ConfigError(f"{where} discrepancy: unknown {self.discrepancy!r} (valid: "
                              f"{', '.join(DISCREPANCY)})")  # fmt: skip
        if self.discrepancy != "none" and (
            self.likelihood != "whitened" or not noise.takes_sigma or self.sigma == "sample"
            or self.cross_pass
        ):  # fmt: skip
            raise ConfigError(
                f"{where} discrepancy = {self.discrepancy!r} needs the whitened likelihood "
                "with the white noise model, sigma 'marginal' or a number, no cross_pass"
            )

    def validate(self, source: str = "<settings>") -> None:
        """Refuse invalid or inconsistent settings: a ConfigError naming `source` and the key."""
        where = f"{source}: [inference]"
        if not self.free or not all(isinstance(f, str) for f in self.free):
            raise ConfigError(f"{where} free: a non-empty list of parameter names")
        noise = get_noise_model(self.noise_model, f"{where} noise_model")
        if self.noise_hyper not in NOISE_HYPER:
            raise ConfigError(f"{where} noise_hyper: unknown {self.noise_hyper!r} (valid: "
                              f"{', '.join(NOISE_HYPER)})")  # fmt: skip
        if self.body_equation not in BODY_EQUATION:
            raise ConfigError(f"{where} body_equation: unknown {self.body_equation!r} (valid: "
                              f"{', '.join(BODY_EQUATION)})")  # fmt: skip
        if self.body_equation == "on" and (self.likelihood != "whitened" or not noise.takes_sigma):
            raise ConfigError(
                f"{where} body_equation = 'on' needs the whitened likelihood with the white "
                "noise model"
            )
        self._validate_discrepancy(where, noise)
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
        if self.noise_hyper == "sample" and noise.takes_sigma:
            others = [repr(m.name) for m in NOISE_MODELS.values() if not m.takes_sigma]
            raise ConfigError(
                f"{where} noise_hyper = 'sample' needs noise_model {' or '.join(others)} (the "
                f"{self.noise_model} model's one sd is sampled with sigma = 'sample')"
            )
        if not noise.takes_sigma and (self.likelihood != "whitened" or self.sigma != "marginal"):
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
        self._validate_population(where)
        names = set(self.free) | ({"sigma"} if self.sigma == "sample" else set())
        extra = {n for n in set(self.priors) - names
                 if not self.is_noise_name(n) and not self.is_population_name(n)}  # fmt: skip
        if extra:
            raise ConfigError(
                f"{where}.priors: prior for {', '.join(sorted(extra))}, which is not free"
            )
        if self.sigma == "sample" and "sigma" not in self.priors:
            raise ConfigError(f"{where}.priors: sigma = 'sample' needs a prior for 'sigma'")

    def _validate_population(self, where: str) -> None:
        """Check the population: free parameters, each once, and its hyper-priors' keys.

        Those are NAME.median and NAME.spread of a population parameter. Whether each is a
        vehicle parameter (per pass) is checked by `build_posterior`, which knows the passes.
        """
        from vbi_bayes.priors.hierarchical import population_names

        given: Any = self.population  # set from Python, it may be anything
        if isinstance(given, str) or not all(isinstance(p, str) and p for p in given):
            raise ConfigError(f"{where} population: a list of vehicle parameter names "
                              f"(got {given!r})")  # fmt: skip
        for name in self.population:
            if name not in self.free:
                raise ConfigError(f"{where} population: {name!r} is not free (free: "
                                  f"{', '.join(self.free)}; add it to free)")  # fmt: skip
            if self.population.count(name) > 1:
                raise ConfigError(f"{where} population: {name!r} given twice")
        for key in self.priors:
            base, dot, suffix = key.rpartition(".")
            if dot and base in self.population and key not in population_names(base):
                raise ConfigError(
                    f"{where}.priors: {key!r}: a population has the hyper-parameters "
                    f"{' and '.join(population_names(base))} (no {suffix!r})"
                )

    def is_population_name(self, name: str) -> bool:
        """Whether `name` is a hyper-parameter of a population: ``k_s1.median``, ...."""
        from vbi_bayes.priors.hierarchical import population_names

        return any(name in population_names(p) for p in self.population)

    @property
    def noise(self) -> NoiseModel:
        """The noise model `noise_model` names (`vbi_bayes.noise`)."""
        return get_noise_model(self.noise_model, "[inference] noise_model")

    def is_noise_name(self, name: str) -> bool:
        """Whether `name` may be a sampled noise hyper-parameter of the noise model.

        E.g. sigma_<channel>, phi_<channel>; checked against the vehicle's channels by
        `build_posterior`.
        """
        return self.noise_hyper == "sample" and self.noise.is_parameter_name(name)


def _population_names(value: Any, source: str) -> tuple[str, ...]:
    """[inference] population: a list of names, or one comma-separated string."""
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",") if v.strip()]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{source}: [inference] population: a non-empty list of vehicle "
                          f"parameter names, e.g. ['k_s1', 'm_s'] (got {value!r})")  # fmt: skip
    return tuple(value)


def _hyper_prior_keys(priors: dict[str, Any]) -> dict[str, Any]:
    """Return [inference.priors] with the hyper-priors' unquoted spelling flattened.

    ``k_s1.median = "..."`` unquoted is a TOML table k_s1 = {median = ...}: read as the column
    name ``k_s1.median``.
    """
    out: dict[str, Any] = {}
    for name, spec in priors.items():
        if isinstance(spec, dict) and spec and set(spec) <= {"median", "spread"}:
            out.update({f"{name}.{k}": v for k, v in spec.items()})
        else:
            out[name] = spec
    return out


def inference_data_files(model: Model) -> list[Path]:
    """Return the data files that the model's ``[inference] data`` names.

    Each is relative to the model file's folder (to the working directory for a model that is
    not read from a file), for a caller given no data; none named, or a missing file, is a
    ConfigError naming it.
    """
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


def sampler_settings(settings: InferenceSettings, **overrides: Any) -> SamplerSettings:
    """Return the run's `SamplerSettings`: [inference.emcee] with `overrides` replacing them."""
    values = {**settings.run_options, **{k: v for k, v in overrides.items() if v is not None}}
    return SamplerSettings(**values)


def _sampler_keys(raw: dict[str, Any], source: str) -> dict[str, Any]:
    """Return [inference] with the older spellings read.

    ``engine = NAME`` for ``sampler = NAME`` and the table [inference.sampler] for
    [inference.emcee].
    """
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
