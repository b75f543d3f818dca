"""Command study: a noise study over levels and replicates (its logic: `vbi_bayes.study`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from vbi_bayes.cli.base import (
    MODEL_ARGS,
    arg,
    command,
    model_from_args,
    name_values,
    sampler_args,
    say,
)
from vbi_bayes.study.defaults import DEFAULT_LEVELS, NOISE_KINDS

DEFAULT_LEVELS_TEXT = ",".join(f"{v:g}" for v in DEFAULT_LEVELS)


def _names(text: str) -> tuple[str, ...]:
    return tuple(s.strip() for s in text.split(",") if s.strip())


@command(
    "study",
    "noise study: point estimate and posteriors over noise levels and replicates (NetCDF)",
    *MODEL_ARGS,
    arg("-o", "--output", required=True, type=Path, metavar="STUDY.nc",
        help="study file to write (its replicates are kept in STUDY.nc.parts/)"),
    arg("--levels", default=DEFAULT_LEVELS_TEXT, metavar="P1,P2,...",
        help=f"noise levels in percent (default {DEFAULT_LEVELS_TEXT})"),
    arg("--replicates", type=int, default=20, metavar="N", help="replicates per level (20)"),
    arg("--free", default="EI,rhoA", metavar="NAMES", help="free parameters (default EI,rhoA)"),
    arg("--likelihood", default="whitened,iid", metavar="NAMES",
        help="likelihoods, comma-separated (default whitened,iid)"),
    *sampler_args("sampler, as in sample (default: grid for <= 2 free parameters, exact and "
                  "cheap; else auto)"),
    arg("--noise-kind", default="uniform", choices=NOISE_KINDS, help="default uniform"),
    arg("--prior", action="append", default=[], metavar="NAME=SPEC",
        help="prior, e.g. EI=uniform:0.5:1.5 (repeatable; default uniform 0.5..1.5)"),
    arg("--seed", dest="study_seed", type=int, default=0, metavar="S",
        help="study seed: every replicate's road, noise and sampler seeds derive from it"),
    arg("--workers", type=int, metavar="N", help="local processes (default: all cores)"),
    arg("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask scheduler"),
    arg("--scheduler-file", metavar="FILE", help="run on the Dask scheduler of this JSON file"),
    arg("--keep-posteriors", type=Path, metavar="DIR",
        help="also keep every posterior (the DataTree of sample) in DIR"),
    arg("--walkers", type=int, metavar="N", help="emcee walkers (default [inference.sampler])"),
    arg("--steps", type=int, metavar="N", help="emcee most steps (default [inference.sampler])"),
    arg("--grid-points", type=int, metavar="N",
        help="grid engine coarse points per axis (default [inference.grid])"),
    arg("--data-set", dest="data_overrides", action="append", default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a key of the model for the data only (repeatable): the records are "
        "made with it, the identification keeps the model (coverage under model error)"),
    arg("--no-progress", action="store_true", help="no progress bar"),
)  # fmt: skip
def _study(args: argparse.Namespace) -> int:
    """For each noise level and replicate: simulate with a new road and noise (seeds from
    --seed), estimate the parameters by the minimum of J (the paper) and summarise the
    posterior of each likelihood. Rerunning the same command resumes an interrupted study;
    more --replicates or --levels make it grow. Report: vbi-bayes report STUDY.nc -o DIR."""
    from vbi_bayes.posterior.settings import InferenceSettings
    from vbi_bayes.study.design import StudyDesign, parse_levels
    from vbi_bayes.study.execution import run_study

    model = model_from_args(args)
    settings = InferenceSettings.from_model(model)
    settings.priors.update(name_values(args.prior, "--prior"))
    design = StudyDesign(
        model, levels=parse_levels(args.levels), replicates=args.replicates,
        free=_names(args.free), likelihoods=_names(args.likelihood), sampler=args.sampler,
        noise_kind=args.noise_kind, seed=args.study_seed, settings=settings, walkers=args.walkers,
        steps=args.steps, grid_points=args.grid_points,
        data_overrides=tuple(args.data_overrides),
    )  # fmt: skip
    ds = run_study(
        design, args.output, workers=args.workers, scheduler=args.scheduler,
        scheduler_file=args.scheduler_file, keep_posteriors=args.keep_posteriors,
        progress=not args.no_progress,
    )  # fmt: skip
    say(f"wrote {args.output}: {int(ds['done'].sum())} of {ds['done'].size} replicates done")
    return 0
