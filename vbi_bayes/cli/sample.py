"""Command sample: the posterior of one or more passes."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import vbi_bayes.cli.preflight as preflight
from vbi_bayes.cli.base import (
    DATA_ARGS,
    NOISE_MODEL_CHOICES,
    Arg,
    arg,
    check_output,
    command,
    free_names,
    name_values,
    own_model,
    parse_float,
    sampler_args,
    say,
    warn,
)
from vbi_bayes.errors import VBIError

# --------------------------------------------------------------------------- posteriors

SAMPLE_ARGS: tuple[Arg, ...] = (
    arg("--free", metavar="NAMES",
        help="comma-separated free parameters (default: [inference] free, else EI,rhoA)"),
    arg("--likelihood", choices=("whitened", "iid", "highpass"), help="default: whitened"),
    arg("--sigma", metavar="S",
        help="noise scale: a number > 0, 'marginal' (Jeffreys, analytic) or 'sample' "
             "(default: marginal)"),
    arg("--noise-model", choices=NOISE_MODEL_CHOICES, metavar="NAME",
        help="sensor noise model of the whitened likelihood (one of: %(choices)s): white, one "
        "white sd (default); channels, an sd per channel; ar1, an sd and an AR(1) coefficient "
        "per channel; or a registered one (vbi_bayes.noise.register_noise_model)"),
    arg("--noise-hyper", choices=("plugin", "sample"),
        help="the noise model's hyper-parameters: estimated by maximum likelihood and held "
        "(plugin, default) or sampled with priors (sigma_<channel>, phi_<channel>)"),
    arg("--body-equation", choices=("auto", "on", "off"),
        help="the half car's body residual (pitch minus d3 x heave) in the whitened "
        "likelihood: auto (default: on when a free parameter enters it, e.g. k_s1), on, off"),
    arg("--cross-pass", action="store_true", default=None,
        help="several passes: add the road consistency between the passes of each lane and "
        "direction (a pass's mean road must match the densest pass's at its positions) to "
        "the likelihood"),
    arg("--discrepancy", choices=("none", "matern32", "matern52", "matern32+none", "matern52+none"),
        help="a model-discrepancy Gaussian process in position on the road mismatch, its "
        "amplitude and length scale marginalised; <kernel>+none: the evidence chooses between "
        "it and none (default: none)"),
    arg("--population", metavar="NAMES",
        help="several passes: comma-separated free vehicle parameters (e.g. k_s1,m_s), each "
        "free per pass and tied by a population prior whose median and spread (columns "
        "NAME.median, NAME.spread; priors by --prior NAME.median=SPEC) are sampled too"),
    arg("--prior", action="append", default=[], metavar="NAME=SPEC",
        help="prior of a free parameter, e.g. EI=uniform:0.5:1.5, rhoA=normal:1:0.1 or "
             "EI_3=damage:WEIGHT:SIGMA:MAX_REDUCTION:UPPER (mostly intact) (repeatable; "
             "default uniform:0.5:1.5)"),
    arg("--walkers", type=int, help="walkers per ensemble, >= 4 (default 32)"),
    arg("--steps", type=int, help="most steps per ensemble (default 5000)"),
    arg("--min-steps", type=int, help="fewest steps before stopping early (default 100)"),
    arg("--moves", choices=("de-snooker", "stretch"), help="default: de-snooker"),
    *sampler_args("sampler (default auto: the cheapest exact enough, chosen after the "
                  "likelihood scan: grid, importance or mcmc; mcmc: emcee with the modes of the "
                  "scan and mode-jump moves; grid: exact, 1 or 2 free parameters)"),
    arg("--ensembles", type=int, help="independent ensembles, for R-hat (default 4)"),
    arg("--sample-seed", type=int, help="sampler seed (default 0)"),
    arg("--init", choices=("fit", "prior"),
        help="start at the modes found (auto) or around the MAP (emcee); or from the prior "
        "(default: fit)"),
    arg("--checkpoint", type=Path, metavar="FILE",
        help="the sampler's checkpoint file (emcee: HDF5 written every step; its folder must "
        "exist), plus FILE.prelude.json"),
    arg("--resume", action="store_true", help="continue from --checkpoint (must exist)"),
    arg("--checkpoint-interval", type=float, metavar="S",
        help="emcee: write the checkpoint's steps at least every S seconds (default 1.0: a "
        "kill -9 loses at most that much)"),
    arg("--ess", type=float, metavar="N",
        help="the precision asked: MCMC (and importance sampling) stops once every "
        "parameter's bulk and tail effective sample size reaches N (default 2000; the 5/95 %% "
        "quantiles' Monte Carlo error must also be below 0.05 sd); the evaluations grow about "
        "in proportion to N"),
    arg("--threads", type=int, metavar="N",
        help="threads for the likelihood's batches and the emcee ensembles side by side "
        "(default: every core; 1: one core); the posterior is the same whatever N"),
    arg("--no-progress", action="store_true", help="no progress bar"),
)  # fmt: skip


def _inference_settings(args: argparse.Namespace, model):
    """The model's [inference] settings with the flags applied; a bad flag names itself."""
    if args.free is not None:  # a misspelled name is refused before the inference imports
        from vbi_bayes.identify.parameters import valid_parameter_names

        valid = valid_parameter_names(model)
        unknown = [n for n in free_names(args.free) if n not in valid]
        if unknown:
            raise VBIError(f"--free {args.free}: unknown parameter {unknown[0]!r} (valid: "
                           f"{', '.join(valid)})")  # fmt: skip
    from vbi_bayes.posterior.settings import InferenceSettings

    st = InferenceSettings.from_model(model)  # the model's own settings, checked on their own
    if args.free is not None:
        st.free = free_names(args.free)
    if args.likelihood:
        st.likelihood = args.likelihood
    if args.highpass is not None:
        st.highpass = parse_float(str(args.highpass), "--highpass")
    if args.sigma is not None:
        if args.sigma in ("marginal", "sample"):
            st.sigma = args.sigma
        else:
            st.sigma = parse_float(args.sigma, "--sigma")
            if st.sigma <= 0:
                raise VBIError(f"--sigma {args.sigma}: must be > 0 (or 'marginal', 'sample')")
    if args.init:
        st.init = args.init
    if args.sampler:
        st.sampler = args.sampler
    if args.noise_model:
        st.noise_model = args.noise_model
    if args.noise_hyper:
        st.noise_hyper = args.noise_hyper
    if args.body_equation:
        st.body_equation = args.body_equation
    if getattr(args, "cross_pass", None):
        st.cross_pass = True
    if getattr(args, "discrepancy", None):
        st.discrepancy = args.discrepancy
    if getattr(args, "population", None) is not None:
        st.population = free_names(args.population, "--population")
    free = set(st.free) | ({"sigma"} if st.sigma == "sample" else set())
    for name, spec in name_values(args.prior, "--prior").items():
        # NAME.<anything> of a population: its hyper-priors, the suffix checked by validate
        hyper = name.rpartition(".")[0] in st.population
        if name not in free and not st.is_noise_name(name) and not hyper:
            raise VBIError(
                f"--prior {name}={spec}: {name} is not free (free: {', '.join(sorted(free))}; "
                "add it to --free)"
            )
        st.priors[name] = spec
    st.validate("command line")
    return st


@dataclass(frozen=True)
class SamplingPlan:
    """Validated inference and sampler settings: what `run_plan` needs besides data."""

    settings: Any
    sampler: Any


def sampling_plan(args: argparse.Namespace, model) -> SamplingPlan:
    """Check every sampling flag (and build the priors) before any work is done."""
    from vbi_bayes.errors import ConfigError
    from vbi_bayes.posterior.settings import default_prior, sampler_settings
    from vbi_bayes.priors.prior_set import PriorSet

    st = _inference_settings(args, model)
    flags = {"nwalkers": ("--walkers", args.walkers), "max_steps": ("--steps", args.steps),
             "min_steps": ("--min-steps", args.min_steps),
             "checkpoint_interval": ("--checkpoint-interval", args.checkpoint_interval),
             "n_ensembles": ("--ensembles", args.ensembles),
             "seed": ("--sample-seed", args.sample_seed),
             "threads": ("--threads", args.threads), "ess": ("--ess", args.ess)}  # fmt: skip
    try:
        sampler = sampler_settings(
            st, **{key: value for key, (_, value) in flags.items()}, moves=args.moves,
            checkpoint=args.checkpoint, resume=args.resume or None,
            progress=False if args.no_progress else None,
        )  # fmt: skip
    except ConfigError as exc:  # name the flag the user typed, where one set the key
        message = str(exc)
        for key, (flag, value) in flags.items():
            if value is not None and message.startswith(f"sampler.{key}:"):
                message = f"{flag} {value} ({message})"
        raise ConfigError(message) from None
    given = name_values(args.prior, "--prior")
    for name in st.free:  # a bad spec fails now, naming the flag that gave it
        try:
            PriorSet({name: st.priors.get(name, default_prior(model, name))})
        except ConfigError as exc:
            if name not in given:
                raise
            raise ConfigError(f"--prior {name}={given[name]}: {exc}") from None
    return SamplingPlan(st, sampler)


def run_plan(plan: SamplingPlan, ds, model, output: Path, source: str):
    from vbi_bayes.api import run_sampling
    from vbi_bayes.posterior.files import save_posterior

    st = plan.settings
    say(f"sampling {', '.join(st.free)} with the {st.likelihood} likelihood, sampler {st.sampler}")
    if st.init == "fit" and not plan.sampler.resume:
        say("finding the MAP start point (differential evolution, then Newton steps) ...")
    try:
        tree = run_sampling(ds, model, st, plan.sampler, source)
    except KeyboardInterrupt:
        if plan.sampler.checkpoint is None:
            raise
        warn(f"interrupted; the checkpoint {plan.sampler.checkpoint} holds the run so far: "
              "rerun the same command with --resume to continue it")  # fmt: skip
        raise SystemExit(130) from None
    save_posterior(tree, output)
    a = tree.attrs
    facts = [f"sampler {a['sampler']}", f"converged {a['converged']}"]
    facts += [f"{k} {a[k]}" for k in ("steps", "tau") if k in a]  # none for the grid
    if "model_adequate" in a:
        facts.append("model adequate" if int(a["model_adequate"]) else "model misfit")
    facts += [f"evaluations {a['evaluations']}", f"{float(a['wall_s']):.1f} s"]
    say(f"wrote {output}: {', '.join(facts)}")
    for key, lead in (
        ("auto_reason", f"auto chose {a.get('auto_choice')}: "),
        ("stopped_by", "stopped by "),
    ):
        if key in a:
            say(lead + str(a[key]))
    for line in posterior_warnings(tree):
        warn(line)
    return tree


def posterior_warnings(tree) -> list[str]:
    """Every diagnostic warning of a posterior tree: the same list the report shows."""
    from vbi_bayes.posterior.diagnostics import (
        diagnostic_warnings,
        posterior_correlation,
        summarize,
    )

    return diagnostic_warnings(summarize(tree), posterior_correlation(tree))


#: The sampler's sizes when neither a flag nor the model sets them: `SamplerSettings`'
#: nwalkers, max_steps and n_ensembles, and the grid's `GridSettings` (coarse_1d, fine_1d,
#: coarse_2d, fine_2d), as numbers here so that the preflight imports no sampler (a test keeps
#: them equal).
SAMPLER_DEFAULTS = {"nwalkers": 32, "max_steps": 5000, "n_ensembles": 4}
GRID_DEFAULTS = {"coarse_1d": 2000, "fine_1d": 401, "coarse_2d": 200, "fine_2d": 81}


def _setting(table: dict, key: str, default: int) -> int | None:
    value = table.get(key, default) if isinstance(table, dict) else default
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def grid_evaluations(inference: dict, n_free: int, coarse: int | None = None) -> int | None:
    """The grid sampler's evaluations: its coarse grid and its refinement (None beyond 2
    free parameters, which it refuses)."""
    if n_free not in (1, 2):
        return None
    grid = inference.get("grid", {})
    d = f"{n_free}d"
    c = coarse or _setting(grid, f"coarse_{d}", GRID_DEFAULTS[f"coarse_{d}"])
    f = _setting(grid, f"fine_{d}", GRID_DEFAULTS[f"fine_{d}"])
    return None if c is None or f is None else c**n_free + f**n_free


def run_sizes(
    inference: dict, walkers: int | None, steps: int | None, ensembles: int | None
) -> tuple[int | None, int | None, int | None]:
    """walkers, most steps and ensembles of a run: the flags, else the model's
    [inference.sampler] (or [inference.emcee]), else the defaults."""
    table = {}
    for name in ("emcee", "sampler"):
        if isinstance(inference.get(name), dict):
            table.update(inference[name])
    flags = {"nwalkers": walkers, "max_steps": steps, "n_ensembles": ensembles}
    return tuple(
        value if value is not None else _setting(table, key, SAMPLER_DEFAULTS[key])
        for key, value in flags.items()
    )  # type: ignore[return-value]


def check_sampling_cost(args: argparse.Namespace, paths: list[Path]) -> None:
    """The preflight's estimate of a sampling run (`resources.sample_cost`): walkers x steps x
    ensembles x the data's size, the checkpoint's and the posterior's size; refused when it
    cannot fit, announced when long. Needs only the datasets' headers and the model's TOML."""
    from vbi_bayes.resources import sample_cost

    inference = preflight.model_inference(args.model, args.overrides, paths)
    walkers, steps, ensembles = run_sizes(inference, args.walkers, args.steps, args.ensembles)
    if None in (walkers, steps, ensembles) or min(walkers, steps, ensembles) < 1:
        return  # a bad setting: the settings' own check names it
    free = free_names(args.free) if args.free else inference.get("free", ("EI", "rhoA"))
    n_free = len(free) if isinstance(free, list | tuple) else 2
    sampler = args.sampler or inference.get("sampler") or inference.get("engine") or "auto"
    grid = grid_evaluations(inference, n_free) if sampler == "grid" else None
    n_samples = sum(preflight.record_size(p) or 0 for p in paths)
    cost = sample_cost(walkers=walkers, steps=steps, ensembles=ensembles, n_free=n_free,
                       n_samples=n_samples, grid_evaluations=grid, output=args.output,
                       checkpoint=args.checkpoint)  # fmt: skip
    flags = (("--walkers", args.walkers), ("--steps", args.steps),
             ("--ensembles", args.ensembles))  # fmt: skip
    given = [f"{flag} {value}" for flag, value in flags if value is not None]
    culprit = " ".join(given) if given else (
        f"[inference] sampler {sampler}: nwalkers {walkers} x max_steps {steps} x "
        f"n_ensembles {ensembles}")  # fmt: skip
    preflight.check_run(cost, culprit, "use fewer --walkers, --steps or --ensembles, or "
                        "a shorter record")  # fmt: skip


#: `sample` takes one or more datasets (passes over one bridge) where the others take one.
PASSES_ARG = arg(
    "data",
    type=Path,
    nargs="*",
    metavar="DATA.nc",
    help="dataset(s) (vbi-bayes simulate or import-csv); several: passes over one bridge in "
    "one posterior (log-likelihood summed, bridge parameters shared); none: the files that "
    "--model's [inference] data names",
)


def _passes_and_models(args: argparse.Namespace):
    """The data files of `sample` (the arguments or, when none, the files that ``--model``'s
    ``[inference] data`` names), their datasets and one nominal model per pass (``--model``
    for all, else each dataset's own, with the ``--set`` overrides)."""
    from vbi_bayes.config import load_model
    from vbi_bayes.io import read_dataset
    from vbi_bayes.posterior.settings import inference_data_files

    model = load_model(args.model, args.overrides) if args.model else None
    paths = list(args.data)
    if not paths:
        if model is None:
            raise VBIError("sample: give the DATA.nc files, or --model MODEL whose [inference] "
                           "data names them")  # fmt: skip
        paths = inference_data_files(model)
    seen = set()
    for path in paths:
        if path.resolve() in seen:
            raise VBIError(f"{path}: given twice (each pass once)")
        seen.add(path.resolve())
    datasets = [read_dataset(path) for path in paths]
    if model is not None:
        return paths, datasets, [model] * len(datasets)
    return paths, datasets, [own_model(ds, args.overrides) for ds in datasets]


def _check_prior_specs(items: list[str]) -> None:
    """Refuse a --prior whose spec does not parse, before the data are read (the priors
    package alone; whether the name is free is checked once the model is known)."""
    from vbi_bayes.errors import ConfigError
    from vbi_bayes.priors import prior_from_spec

    for name, spec in name_values(items, "--prior").items():
        try:
            prior_from_spec(name, spec)
        except ConfigError as exc:
            raise ConfigError(f"--prior {name}={spec}: {exc}") from None


@command(
    "sample",
    "sample the posterior of the free parameters of one or more passes (samplers auto, emcee, "
    "pt, dynesty, grid; ArviZ NetCDF output)",
    PASSES_ARG,
    *DATA_ARGS[1:],
    *SAMPLE_ARGS,
    arg("-o", "--output", required=True, type=Path, metavar="POSTERIOR.nc",
        help="posterior file to write (its folder must exist)"),
)  # fmt: skip
def _sample(args: argparse.Namespace) -> int:
    """Posterior of prior x likelihood of the road mismatch. The default sampler (auto) scans
    the log-likelihood along each free parameter through the MAP, starts walkers in every mode
    found and adds exact mode-jump moves to emcee; it stops once every ensemble is longer than
    50 autocorrelation times, R-hat across the ensembles is below 1.01 and no walker is stuck.
    Every diagnostic warning is printed on stderr; checkpoints with --checkpoint. Several
    datasets: one posterior of all passes (bridge parameters shared, each pass's sigma
    marginalised, its free vehicle parameters NAME@k its own)."""
    if preflight.same_file(args.checkpoint, args.output):
        raise VBIError(f"--checkpoint {args.checkpoint}: the same file as -o")
    check_output(args.output, "posterior file")
    check_output(args.checkpoint, "checkpoint")
    if args.checkpoint is not None and args.checkpoint.exists() and not args.resume:
        raise VBIError(
            f"checkpoint file '{args.checkpoint}' exists: pass --resume to continue it, "
            "or delete it"
        )
    if args.resume and args.checkpoint is None:
        raise VBIError("--resume: needs --checkpoint FILE (the run to continue)")
    if args.checkpoint is not None and args.resume and not args.checkpoint.exists():
        raise VBIError(f"checkpoint file '{args.checkpoint}' does not exist: nothing to resume")
    check_sampling_cost(args, [preflight.input_file(p) for p in args.data])
    _check_prior_specs(args.prior)
    paths, datasets, models = _passes_and_models(args)
    plan = sampling_plan(args, models[0])
    preflight.announce()  # every check passed: the work starts
    if len(datasets) == 1:  # one pass: the single-dataset path, unchanged
        run_plan(plan, datasets[0], models[0], args.output, str(paths[0]))
    else:
        run_plan(plan, datasets, models, args.output, [str(p) for p in paths])
    return 0
