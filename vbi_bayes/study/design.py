"""What a noise study computes: levels, replicates, likelihoods, sampler, seeds and truths.

Every replicate's seeds come from the study seed alone, keyed by the noise level's value and
the replicate number (`numpy.random.SeedSequence` with ``spawn_key = (level key, replicate)``):
results do not depend on which worker ran what, on the order of the levels, or on how many
replicates or levels a run asks for, so a study can grow by rerunning it with more.

A replicate's true parameter set (`StudyDesign.true_parameters`) is the model's nominal one
(``truth = "nominal"``), or, for simulation-based calibration (``truth = "prior"``, Talts et
al. 2018), a draw from the prior of the free parameters seeded the same way (``spawn_key =
(level key, replicate, TRUTH_STREAM)``): a resumed or grown study draws the same truths.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from vbi_bayes.config import Model, model_to_dict, model_to_toml, parse_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.parameters import ParameterSpace, model_at, true_multiplier
from vbi_bayes.likelihood.registry import LIKELIHOODS
from vbi_bayes.posterior.sampling import SamplerSettings
from vbi_bayes.posterior.settings import InferenceSettings, default_prior
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers.registry import sampler_names
from vbi_bayes.study.defaults import DEFAULT_LEVELS, MAX_LEVEL, NOISE_KINDS, TRUTHS
from vbi_bayes.study.defaults import parse_levels as parse_levels

__all__ = [
    "DEFAULT_LEVELS",
    "OPTIONAL_SETTINGS",
    "PASS_SPEEDS",
    "QUANTILES",
    "TRUTHS",
    "ReplicateSeeds",
    "StudyDesign",
    "level_key",
    "replicate_seeds",
    "truth_rng",
]

#: Posterior quantiles kept per replicate; 25-75 % is the 50 % interval, 5-95 % the 90 % one.
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
#: Resolution of a level in the seed key: levels closer than 1e-6 % share their seeds.
LEVEL_RESOLUTION = 1e-6
#: Third spawn-key entry of the truth's random stream: apart from the road, noise and sampler
#: seeds (whose key has two entries), which stay as they were.
TRUTH_STREAM = 1
#: Fingerprint keys present only when not at their default (older studies' fingerprints lack
#: them): a stored one that the current design omits differs from it.
OPTIONAL_SETTINGS = ("data_overrides", "truth", "passes")
#: Speeds of a replicate's passes (m/s), spread evenly from the first to the last, ends
#: included (``study --passes N``, N > 1).
PASS_SPEEDS = (8.0, 14.0)


def level_key(level: float) -> int:
    """The integer that identifies a noise level (percent) in seeds and file names."""
    return int(round(level / LEVEL_RESOLUTION))


@dataclass(frozen=True)
class ReplicateSeeds:
    """The seeds of one replicate: road phases, sensor noise, sampler and fit."""

    road: int
    noise: int
    sampler: int

    def to_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


def replicate_seeds(seed: int, level: float, replicate: int) -> ReplicateSeeds:
    """Seeds of replicate `replicate` at noise level `level` of a study with seed `seed`."""
    ss = np.random.SeedSequence(seed, spawn_key=(level_key(level), replicate))
    # 31 bits: every consumer (model seeds, emcee, scipy) takes them.
    road, noise, sampler = (int(v) for v in ss.generate_state(3) >> np.uint32(1))
    return ReplicateSeeds(road, noise, sampler)


def truth_rng(seed: int, level: float, replicate: int) -> np.random.Generator:
    """The random stream of replicate `replicate`'s true parameters (``truth = "prior"``)."""
    ss = np.random.SeedSequence(seed, spawn_key=(level_key(level), replicate, TRUTH_STREAM))
    return np.random.default_rng(ss)


@dataclass(frozen=True)
class StudyDesign:
    """A noise study: the base model, what varies, and how each replicate is analysed.

    model: the base model (its own road and noise seeds are replaced per replicate);
    levels: noise levels in percent; replicates: replicates per level; free: free parameters;
    likelihoods: posteriors computed per replicate; sampler: any sampler of `vbi-bayes sample`
    (default: "grid", exact, for up to two free parameters, else "auto"); noise_kind:
    "uniform" (the paper) or "gaussian"; seed: the study seed; settings: priors, sigma and
    sampler settings ([inference] of the model); walkers, steps: emcee overrides;
    grid_points: the grid sampler's coarse points per axis (default: [inference.grid]);
    fit_method: the `identify.fit` method of the point estimate; data_overrides:
    ``SECTION.KEY=VALUE`` overrides applied to the data only (the records are simulated with
    them, the identification keeps the model): a study of coverage under model error;
    truth: "nominal" (every replicate's true set is the model's) or "prior" (drawn from the
    prior of the free parameters per replicate: simulation-based calibration); passes: passes
    per replicate (a campaign over the replicate's bridge and road at PASS_SPEEDS, each pass
    its own noise seed, spawned from the replicate's; one posterior of all of them; the point
    estimate is the first pass's).
    """

    model: Model
    levels: tuple[float, ...] = DEFAULT_LEVELS
    replicates: int = 20
    free: tuple[str, ...] = ("EI", "rhoA")
    likelihoods: tuple[str, ...] = ("whitened", "iid")
    sampler: str | None = None
    noise_kind: str = "uniform"
    seed: int = 0
    settings: InferenceSettings = dataclasses.field(default_factory=InferenceSettings)
    walkers: int | None = None
    steps: int | None = None
    grid_points: int | None = None
    fit_method: str = "global"
    data_overrides: tuple[str, ...] = ()
    truth: str = "nominal"
    passes: int = 1

    def __post_init__(self) -> None:
        levels = tuple(float(v) for v in self.levels)
        if not levels:
            raise ConfigError("study --levels: at least one noise level")
        for v in levels:
            if not math.isfinite(v) or v < 0 or v > MAX_LEVEL:
                raise ConfigError(
                    f"study --levels: a level is a noise in percent, 0 .. {MAX_LEVEL:g}, got {v:g}"
                )
        if len({level_key(v) for v in levels}) != len(levels):
            raise ConfigError(f"study --levels: a level is listed twice ({levels})")
        object.__setattr__(self, "levels", levels)
        if isinstance(self.replicates, bool) or int(self.replicates) != self.replicates:
            raise ConfigError(f"study --replicates: an integer, got {self.replicates!r}")
        if self.replicates < 1:
            raise ConfigError(f"study --replicates: must be >= 1, got {self.replicates}")
        if not self.likelihoods or len(set(self.likelihoods)) != len(self.likelihoods):
            raise ConfigError(f"study --likelihood: distinct names, got {self.likelihoods}")
        for lik in self.likelihoods:
            if lik not in LIKELIHOODS:
                raise ConfigError(
                    f"study --likelihood: unknown '{lik}' (valid: {', '.join(LIKELIHOODS)})"
                )
        if self.sampler is None:  # cheap and exact where it can: the grid for <= 2 parameters
            object.__setattr__(self, "sampler", "grid" if len(self.free) <= 2 else "auto")
        if self.sampler not in sampler_names():
            valid = ", ".join(sampler_names())
            raise ConfigError(f"study --sampler: unknown '{self.sampler}' (valid: {valid})")
        if self.sampler == "grid" and len(self.free) > 2:
            raise ConfigError(
                f"study --sampler grid: at most two free parameters, got {len(self.free)} "
                f"({', '.join(self.free)}); use --sampler auto"
            )
        if self.noise_kind not in NOISE_KINDS:
            raise ConfigError(
                f"study --noise-kind: '{self.noise_kind}' (valid: {', '.join(NOISE_KINDS)})"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"study --seed: an integer >= 0, got {self.seed!r}")
        if self.grid_points is not None and self.grid_points < 5:
            raise ConfigError(f"study grid_points: at least 5, got {self.grid_points}")
        if self.settings.sigma == "sample":
            raise ConfigError("study: sigma = 'sample' is not supported (use 'marginal')")
        for lik in self.likelihoods:
            self.settings_for(lik).validate(self.model.source)
        if self.truth not in TRUTHS:
            raise ConfigError(f"study --truth: '{self.truth}' (valid: {', '.join(TRUTHS)})")
        if self.truth == "prior":
            self.priors()  # a prior that cannot be drawn from is refused before any work
        if isinstance(self.passes, bool) or not isinstance(self.passes, int) or self.passes < 1:
            raise ConfigError(f"study --passes: an integer >= 1, got {self.passes!r}")
        if self.passes > 1:
            space = ParameterSpace(self.model, self.free)
            if space.vehicle_names:  # each pass would have its own (NAME@k): no one truth
                raise ConfigError(
                    f"study --passes {self.passes}: bridge parameters only (free vehicle "
                    f"parameter {space.vehicle_names[0]} is every pass's own)"
                )
        object.__setattr__(self, "data_overrides", tuple(str(o) for o in self.data_overrides))
        if self.data_overrides:
            self.data_model(self.model)  # a bad override is refused before any work

    def settings_for(self, likelihood: str) -> InferenceSettings:
        """The inference settings of one likelihood's posterior."""
        return dataclasses.replace(
            self.settings, free=tuple(self.free), likelihood=likelihood,
            priors=dict(self.settings.priors), run_options=dict(self.settings.run_options),
        )  # fmt: skip

    def sampler_overrides(self) -> dict[str, int]:
        """emcee settings from `walkers` and `steps` (min_steps capped at steps)."""
        out = {}
        if self.walkers is not None:
            out["nwalkers"] = int(self.walkers)
        if self.steps is not None:
            out["max_steps"] = int(self.steps)
            minimum = self.settings.run_options.get("min_steps", SamplerSettings.min_steps)
            out["min_steps"] = min(int(self.steps), int(minimum))
        return out

    def keys(self) -> list[tuple[float, int]]:
        """Every (level, replicate) of the study, level-major."""
        return [(lv, r) for lv in self.levels for r in range(self.replicates)]

    def replicate_model(self, level: float, replicate: int) -> Model:
        """The base model with this replicate's road and noise seeds at noise level `level`."""
        seeds = replicate_seeds(self.seed, level, replicate)
        d = model_to_dict(self.model)
        d["road"]["seed"] = seeds.road
        d["measurement"]["seed"] = seeds.noise
        d["measurement"]["noise_percent"] = float(level)
        d["measurement"]["noise_kind"] = self.noise_kind
        return parse_model(d, self.model.source)

    def priors(self) -> PriorSet:
        """The prior of the free parameters, as the posteriors have it (`--prior`, else the
        default of `posterior.settings.default_prior`)."""
        return PriorSet({n: self.settings.priors.get(n, default_prior(self.model, n))
                         for n in self.free})  # fmt: skip

    def true_parameters(self, level: float, replicate: int) -> np.ndarray:
        """The true parameter set of one replicate (multipliers, or values in their own unit):
        the nominal one, or a draw from the prior (``truth = "prior"``). The nominal one is
        that of the data's model (`data_model`, by `identify.parameters.true_multiplier`,
        as a posterior built on the records has it): a data override of a free parameter
        moves it, e.g. 1e9 for ``bridge.k_rot1=1e9``, 1.01 for ``measurement.speed_scale=1.01``."""
        if self.truth == "prior":
            return self.priors().sample(truth_rng(self.seed, level, replicate), 1)[0]
        data = self.data_model(self.model)
        return np.array([true_multiplier(data, self.model, name) for name in self.free])

    def pass_models(self, model: Model, noise_seed: int) -> list[Model]:
        """The models of a replicate's passes: `model` itself for one pass; else a campaign
        (`campaign.plan_campaign`) at PASS_SPEEDS, the noise seeds spawned from noise_seed."""
        if self.passes == 1:
            return [model]
        from vbi_bayes.campaign import plan_campaign, uniform_passes

        speeds = np.linspace(*PASS_SPEEDS, self.passes).tolist()
        plan = plan_campaign(model, uniform_passes(self.passes, speeds), seed=noise_seed)
        return [p.model for p in plan]

    def data_model(self, model: Model, truth: np.ndarray | None = None) -> Model:
        """The model the records are made with: `model` at the true parameter set `truth`
        (`identify.parameters.model_at`; None: as it is), with the data-only overrides."""
        if truth is not None and self.truth != "nominal":
            model = model_at(model, self.free, truth)
        if not self.data_overrides:
            return model
        from vbi_bayes.config import parse_with_overrides

        try:
            return parse_with_overrides(model_to_dict(model), self.data_overrides, model.source)
        except ConfigError as exc:
            raise ConfigError(str(exc).replace("--set ", "study --data-set ", 1)) from None

    def fingerprint(self) -> dict[str, Any]:
        """Everything that determines one replicate's result (levels and replicates do not:
        a study may grow)."""
        s = self.settings
        return {
            "model_toml": model_to_toml(self.model).split("\n", 1)[1],  # not the source line
            "free": list(self.free),
            "likelihoods": list(self.likelihoods),
            # The keys are stored in every study file: their spelling stays, so that a study
            # written before the samplers were named so still resumes.
            "engine": self.sampler,
            "noise_kind": self.noise_kind,
            "seed": self.seed,
            "sigma": s.sigma,
            "highpass": s.highpass,
            "init": s.init,
            "priors": json.loads(json.dumps(s.priors, default=str)),
            "sampler": json.loads(json.dumps(s.run_options, default=str)),
            "walkers": self.walkers,
            "steps": self.steps,
            "grid_points": self.grid_points,
            # the samplers: those of `sample` (a stored fingerprint value: keep its old spelling)
            "engine_layer": "inference.engines",
            "engine_options": json.loads(json.dumps(s.sampler_options, default=str)),
            "fit_method": self.fit_method,
            # only when given: the fingerprints of studies without it stay as they were
            **({"data_overrides": list(self.data_overrides)} if self.data_overrides else {}),
            **({"truth": self.truth} if self.truth != "nominal" else {}),
            **(
                {"passes": self.passes, "pass_speeds": list(PASS_SPEEDS)} if self.passes > 1 else {}
            ),
        }
