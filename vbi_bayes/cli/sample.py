"""Command sample: the posterior of one or more passes."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vbi_bayes.cli.base import (
    DATA_ARGS,
    Arg,
    _check_output,
    _float,
    _free_names,
    _name_values,
    _own_model,
    _say,
    _warn,
    arg,
    command,
    sampler_args,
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
    arg("--noise-model", choices=("white", "channels", "ar1"),
        help="sensor noise model of the whitened likelihood: one white sd (default), an sd "
        "per channel, or an sd and an AR(1) coefficient per channel"),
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
    from vbi_bayes.posterior.build import InferenceSettings

    st = InferenceSettings.from_model(model)  # the model's own settings, checked on their own
    if args.free is not None:
        st.free = _free_names(args.free)
    if args.likelihood:
        st.likelihood = args.likelihood
    if args.highpass is not None:
        st.highpass = _float(str(args.highpass), "--highpass")
    if args.sigma is not None:
        if args.sigma in ("marginal", "sample"):
            st.sigma = args.sigma
        else:
            st.sigma = _float(args.sigma, "--sigma")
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
    free = set(st.free) | ({"sigma"} if st.sigma == "sample" else set())
    for name, spec in _name_values(args.prior, "--prior").items():
        if name not in free and not st.is_noise_name(name):
            raise VBIError(
                f"--prior {name}={spec}: {name} is not free (free: {', '.join(sorted(free))}; "
                "add it to --free)"
            )
        st.priors[name] = spec
    st.validate("command line")
    return st


@dataclass(frozen=True)
class _SamplingPlan:
    """Validated inference and sampler settings: what `_run_sampling` needs besides data."""

    settings: Any
    sampler: Any


def _sampling_plan(args: argparse.Namespace, model) -> _SamplingPlan:
    """Check every sampling flag (and build the priors) before any work is done."""
    from vbi_bayes.errors import ConfigError
    from vbi_bayes.posterior.build import DEFAULT_PRIOR, sampler_settings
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
    given = _name_values(args.prior, "--prior")
    for name in st.free:  # a bad spec fails now, naming the flag that gave it
        try:
            PriorSet({name: st.priors.get(name, DEFAULT_PRIOR)})
        except ConfigError as exc:
            if name not in given:
                raise
            raise ConfigError(f"--prior {name}={given[name]}: {exc}") from None
    return _SamplingPlan(st, sampler)


def _run_sampling(plan: _SamplingPlan, ds, model, output: Path, source: str):
    from vbi_bayes.api import run_sampling
    from vbi_bayes.posterior.files import save_posterior

    st = plan.settings
    _say(f"sampling {', '.join(st.free)} with the {st.likelihood} likelihood, sampler {st.sampler}")
    if st.init == "fit" and not plan.sampler.resume:
        _say("finding the MAP start point (differential evolution, then Newton steps) ...")
    try:
        tree = run_sampling(ds, model, st, plan.sampler, source)
    except KeyboardInterrupt:
        if plan.sampler.checkpoint is None:
            raise
        _warn(f"interrupted; the checkpoint {plan.sampler.checkpoint} holds the run so far: "
              "rerun the same command with --resume to continue it")  # fmt: skip
        raise SystemExit(130) from None
    save_posterior(tree, output)
    a = tree.attrs
    facts = [f"sampler {a['sampler']}", f"converged {a['converged']}"]
    facts += [f"{k} {a[k]}" for k in ("steps", "tau") if k in a]  # none for the grid
    facts += [f"evaluations {a['evaluations']}", f"{float(a['wall_s']):.1f} s"]
    _say(f"wrote {output}: {', '.join(facts)}")
    for key, say in (
        ("auto_reason", f"auto chose {a.get('auto_choice')}: "),
        ("stopped_by", "stopped by "),
    ):
        if key in a:
            _say(say + str(a[key]))
    for line in posterior_warnings(tree):
        _warn(line)
    return tree


def posterior_warnings(tree) -> list[str]:
    """Every diagnostic warning of a posterior tree: the same list the report shows."""
    from vbi_bayes.posterior.diagnostics import (
        diagnostic_warnings,
        posterior_correlation,
        summarize,
    )

    return diagnostic_warnings(summarize(tree), posterior_correlation(tree))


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
    from vbi_bayes.posterior.build import inference_data_files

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
    return paths, datasets, [_own_model(ds, args.overrides) for ds in datasets]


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
    _check_output(args.output, "posterior file")
    _check_output(args.checkpoint, "checkpoint")
    if args.checkpoint is not None and Path(args.checkpoint).resolve() == args.output.resolve():
        raise VBIError(f"--checkpoint {args.checkpoint}: the same file as -o")
    if args.checkpoint is not None and args.checkpoint.exists() and not args.resume:
        raise VBIError(
            f"checkpoint file '{args.checkpoint}' exists: pass --resume to continue it, "
            "or delete it"
        )
    if args.checkpoint is not None and args.resume and not args.checkpoint.exists():
        raise VBIError(f"checkpoint file '{args.checkpoint}' does not exist: nothing to resume")
    paths, datasets, models = _passes_and_models(args)
    plan = _sampling_plan(args, models[0])
    if len(datasets) == 1:  # one pass: the single-dataset path, unchanged
        _run_sampling(plan, datasets[0], models[0], args.output, str(paths[0]))
    else:
        _run_sampling(plan, datasets, models, args.output, [str(p) for p in paths])
    return 0
