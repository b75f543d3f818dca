"""Command study: a noise study over levels and replicates (its logic: `vbi_bayes.study`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import vbi_bayes.cli.preflight as preflight
from vbi_bayes.cli.base import (
    MODEL_ARGS,
    arg,
    check_output,
    command,
    model_from_args,
    name_values,
    sampler_args,
    say,
)
from vbi_bayes.errors import OutputError
from vbi_bayes.outputs import check_output_folder
from vbi_bayes.study.defaults import (
    DEFAULT_LEVELS,
    NOISE_KINDS,
    TRUTHS,
    parse_levels,
    part_failed,
)

DEFAULT_LEVELS_TEXT = ",".join(f"{v:g}" for v in DEFAULT_LEVELS)


def _names(text: str) -> tuple[str, ...]:
    return tuple(s.strip() for s in text.split(",") if s.strip())


def _done_parts(output: Path, retry_failed: bool = False) -> int:
    """Replicates an earlier run of this study already stored (its part files), less the
    failed ones where they are to run again (`retry_failed`; an unreadable part counts done:
    the run itself says what is wrong with it)."""
    folder = output.with_name(output.name + ".parts")
    try:
        parts = [p for p in folder.iterdir() if p.name.startswith("L") and p.suffix == ".json"]
    except OSError:
        return 0
    if not retry_failed:
        return len(parts)

    def failed(path: Path) -> bool:
        try:
            return part_failed(json.loads(path.read_text()))
        except (OSError, ValueError, AttributeError):
            return False

    return sum(not failed(p) for p in parts)


def _preflight(args: argparse.Namespace, model) -> tuple[float, ...]:
    """Outputs, scheduler, sizes and the study's cost, before anything is imported or made:
    levels x replicates x one replicate's cost (its simulation, point estimate and one
    posterior per likelihood), against the memory, the disk and MAX_STUDY_S."""
    from vbi_bayes.cli.sample import grid_evaluations, run_sizes
    from vbi_bayes.resources import (
        LONG_STUDY_S,
        START_EVALUATIONS,
        replicate_seconds,
        study_cost,
    )
    from vbi_bayes.resources import MAX_STUDY_S as limit

    check_output(args.output, "study file")
    levels = parse_levels(args.levels)
    preflight.positive_int(args.replicates, "--replicates")
    preflight.positive_int(args.workers, "--workers")
    preflight.positive_int(args.walkers, "--walkers", 4)
    preflight.positive_int(args.steps, "--steps")
    preflight.positive_int(args.grid_points, "--grid-points", 5)
    preflight.positive_int(args.passes, "--passes")
    if args.keep_posteriors is not None:
        try:
            check_output_folder(args.keep_posteriors, "folder of the posteriors")
        except OutputError as exc:
            raise OutputError(f"--keep-posteriors {exc}") from None
    preflight.scheduler(args.scheduler, args.scheduler_file)
    free, likelihoods = _names(args.free), _names(args.likelihood)
    inference = dict(model.inference or {})
    sampler = args.sampler or ("grid" if len(free) <= 2 else "auto")
    per_posterior = grid_evaluations(inference, len(free), args.grid_points)
    if sampler != "grid" or per_posterior is None:
        walkers, steps, ensembles = run_sizes(inference, args.walkers, args.steps, None)
        per_posterior = (walkers or 0) * (steps or 0) * (ensembles or 0) + START_EVALUATIONS
    total = len(levels) * args.replicates
    dask = bool(args.scheduler or args.scheduler_file)
    workers = 1 if dask else preflight.env_workers(args.workers)
    cost = study_cost(
        todo=max(0, total - _done_parts(args.output, args.retry_failed)), total=total,
        workers=workers,
        # a pass's simulation and likelihood each: about passes times one pass's cost
        replicate_s=args.passes
        * replicate_seconds(model, len(free), per_posterior * len(likelihoods)),
        entries=len(free) * len(likelihoods), output=args.output,
    )  # fmt: skip
    given = args.levels != DEFAULT_LEVELS_TEXT
    culprit = (f"--levels {args.levels}" if given else f"{len(levels)} levels") + \
        f" x --replicates {args.replicates}"  # fmt: skip
    preflight.check_run(cost, culprit, "run fewer levels or replicates (a study grows when "
                        "rerun with more)", long_s=LONG_STUDY_S,
                        max_s=float("inf") if dask else limit)  # fmt: skip
    return levels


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
    arg("--truth", default="nominal", choices=TRUTHS,
        help="each replicate's true parameters: the model's (nominal, default) or drawn from "
        "the prior of the free parameters (prior: simulation-based calibration, ranks)"),
    arg("--passes", type=int, default=1, metavar="N",
        help="passes per replicate (default 1): a campaign at 8..14 m/s, each pass its own "
        "noise, one posterior of all"),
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
        help="grid sampler coarse points per axis (default [inference.grid])"),
    arg("--data-set", dest="data_overrides", action="append", default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a key of the model for the data only (repeatable): the records are "
        "made with it, the identification keeps the model (coverage under model error)"),
    arg("--retry-failed", action="store_true",
        help="on resume, run again the done replicates whose posterior failed (verdict "
        "'failed: ...'); without it they count as done"),
    arg("--no-progress", action="store_true", help="no progress bar"),
)  # fmt: skip
def _study(args: argparse.Namespace) -> int:
    """For each noise level and replicate: simulate with a new road and noise (seeds from
    --seed), estimate the parameters by the minimum of J (the paper) and summarise the
    posterior of each likelihood. Rerunning the same command resumes an interrupted study;
    more --replicates or --levels make it grow. Report: vbi-bayes report STUDY.nc -o DIR."""
    model = model_from_args(args)
    levels = _preflight(args, model)
    from vbi_bayes.posterior.settings import InferenceSettings
    from vbi_bayes.study.design import StudyDesign
    from vbi_bayes.study.execution import run_study

    settings = InferenceSettings.from_model(model)
    settings.priors.update(name_values(args.prior, "--prior"))
    design = StudyDesign(
        model, levels=levels, replicates=args.replicates,
        free=_names(args.free), likelihoods=_names(args.likelihood), sampler=args.sampler,
        noise_kind=args.noise_kind, seed=args.study_seed, settings=settings, walkers=args.walkers,
        steps=args.steps, grid_points=args.grid_points,
        data_overrides=tuple(args.data_overrides), truth=args.truth,
        passes=args.passes,
    )  # fmt: skip
    preflight.announce()  # every check passed: the work starts
    ds = run_study(
        design, args.output, workers=args.workers, scheduler=args.scheduler,
        scheduler_file=args.scheduler_file, keep_posteriors=args.keep_posteriors,
        progress=not args.no_progress, retry_failed=args.retry_failed,
    )  # fmt: skip
    say(f"wrote {args.output}: {int(ds['done'].sum())} of {ds['done'].size} replicates done")
    return 0
