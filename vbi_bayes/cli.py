"""The ``vbi-bayes`` command line.

Each subcommand is one function registered with :func:`command`, which also declares its
arguments; :func:`main` builds the parser from the registry. A command returns its exit code.
Every user error (:class:`~vbi_bayes.errors.VBIError`, or an OSError on an output file) becomes
one line ``error: ...`` on stderr and exit code 2; warnings print as ``warning: ...``. Every
command checks all of its inputs and output paths before it does any work, creates no folder
but the one it is asked to write (``report -o DIR``, ``demo -o DIR``, whose parent must exist)
and writes atomically, so a failed command leaves no output file behind.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import math
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

from . import __version__
from .errors import VBIError

__all__ = ["COMMANDS", "EXIT_ERROR", "Command", "arg", "command", "main"]

#: Exit code of every user error (bad input, unreadable data, failed output).
EXIT_ERROR = 2

Arg = tuple[tuple[Any, ...], dict[str, Any]]


def arg(*names: Any, **options: Any) -> Arg:
    """One ``add_argument`` call, declared for :func:`command`."""
    return names, options


@dataclass(frozen=True)
class Command:
    """A registered subcommand: its name, one-line help, arguments and function."""

    name: str
    help: str
    arguments: tuple[Arg, ...]
    run: Callable[[argparse.Namespace], int]
    description: str = ""


#: Subcommand name -> Command, in the order they are listed by ``--help``.
COMMANDS: dict[str, Command] = {}


def command(name: str, help: str, *arguments: Arg) -> Callable[[Callable], Callable]:
    """Register the decorated function ``f(args) -> int`` as subcommand ``name``."""

    def register(func: Callable[[argparse.Namespace], int]) -> Callable:
        doc = inspect.cleandoc(func.__doc__ or "")
        COMMANDS[name] = Command(name, help, tuple(arguments), func, doc)
        return func

    return register


# --------------------------------------------------------------------------- shared pieces

#: The model file and its overrides, shared by every command that takes a model.
MODEL_ARGS: tuple[Arg, ...] = (
    arg(
        "model",
        metavar="MODEL",
        help="model file (.toml) or preset name (e.g. paper2021)",
    ),
    arg(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one key of the model file (repeatable), e.g. --set road.class=B",
    ),
)

MEASUREMENT_ARGS: tuple[Arg, ...] = (
    arg("--noise", type=float, metavar="PERCENT", help="measurement.noise_percent"),
    arg("--seed", type=int, metavar="N", help="measurement.seed (seed of the sensor noise)"),
)


def _say(message: str) -> None:
    print(message, flush=True)


def _warn(message: str) -> None:
    print(f"warning: {_one_line(message)}", file=sys.stderr, flush=True)


def _one_line(text: object) -> str:
    lines = [s.strip() for s in str(text).strip().splitlines() if s.strip()]
    return " ".join(lines) if lines else "unknown error"


@contextlib.contextmanager
def _printed_warnings() -> Iterator[None]:
    """Print the Python warnings raised inside the block as ``warning: ...`` lines, each once,
    as they happen (a long run announces itself before it starts)."""
    seen: set[str] = set()

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        text = str(message)
        if text not in seen:
            seen.add(text)
            _warn(text)

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = show
        yield


def _load(args: argparse.Namespace):
    """The model of MODEL_ARGS (and MEASUREMENT_ARGS, where the command has them)."""
    from .config import load_model
    from .errors import ConfigError

    overrides = list(args.overrides)
    flags = {}  # the override a flag stands for -> the flag, for error messages
    for flag, key in (("noise", "noise_percent"), ("seed", "seed")):
        value = getattr(args, flag, None)
        if value is not None:
            overrides.append(f"measurement.{key}={value!r}")
            flags[f"--set {overrides[-1]}"] = f"--{flag} {value!r} (measurement.{key})"
    try:
        return load_model(args.model, overrides)
    except ConfigError as exc:
        message = str(exc)
        for override, flag in flags.items():
            message = message.replace(override, flag)
        raise ConfigError(message) from None


def _check_output(path: Path | None, what: str, figure: bool = False) -> None:
    """Refuse an output path that cannot be written, before the command does any work."""
    from .io import check_output_file

    if path is not None:
        check_output_file(path, what, _figure_formats() if figure else ())


def _figure_formats() -> tuple[str, ...]:
    from matplotlib.figure import Figure

    return tuple(Figure().canvas.get_supported_filetypes())


def _simulate_dataset(model):
    """Simulate a model, print its summary and warnings; return the dataset."""
    from .simulate import simulate

    with _printed_warnings():
        sim = simulate(model)
    ds = sim.to_dataset()
    sc = model.scenario
    lost = sim.loss_of_contact
    for i, axle in enumerate(sim.vehicle.axle_names):
        if lost[:, i].any():
            k = int(lost[:, i].argmax())
            _warn(
                f"the {axle} wheel loses contact (contact force < 0) in "
                f"{int(lost[:, i].sum())} steps, first at t = {sim.time[k]:.4g} s"
            )
    iters = sim.response.iterations
    m = model.measurement
    _say(f"model: {model.source} ({sim.vehicle.kind}, {sc.coupling} coupling)")
    _say(f"steps: {sim.time.size} of dt = {sc.dt:g} s ({sc.n_steps * sc.dt:g} s)")
    _say(f"max coupling iterations: {int(iters.max())} (mean {float(iters.mean()):.3g})")
    _say(f"loss-of-contact steps: {int(lost.any(axis=1).sum())}")
    _say(f"bridge midspan min: {1e3 * float(sim.midspan_displacement.min()):.4g} mm")
    _say(
        f"noise: {m.noise_kind} {m.noise_percent:g} % "
        f"(A = {ds.attrs['noise_amplitude']:.3g} m/s^2, seed {m.seed})"
    )
    return ds


# --------------------------------------------------------------------------- commands


@command(
    "simulate",
    "simulate a vehicle crossing a bridge and write the dataset (NetCDF)",
    *MODEL_ARGS,
    arg("-o", "--output", required=True, type=Path, metavar="DATA.nc",
        help="dataset to write; with --passes or --campaign a folder (DIR/pass_01.nc ...) "
        "or a prefix (PREFIX_01.nc ...)"),
    *MEASUREMENT_ARGS,
    arg("--passes", type=int, metavar="N",
        help="a campaign of N passes over the same bridge and road, each with its own noise "
        "seed (spawned from --seed) and file"),
    arg("--speeds", metavar="V0:V1|V1,V2,...",
        help="speeds of the passes (m/s): V0:V1 spread uniformly, or one per pass "
        "(default: the model's)"),
    arg("--campaign", type=Path, metavar="CAMPAIGN.toml",
        help="the passes from a campaign file ([[campaign.pass]] speed, set, seed)"),
    arg("--dx", type=float, metavar="M",
        help="with --passes or --campaign: sample every pass every M metres (dt = M / speed), "
        "so that all passes sample the road at the same positions (what --cross-pass needs)"),
)  # fmt: skip
def _simulate(args: argparse.Namespace) -> int:
    """Simulate the crossing of MODEL and write the measured accelerations, the true
    responses and the model to DATA.nc (schema in the README). With --passes or --campaign,
    simulate a campaign of passes over one bridge and road, one dataset per pass."""
    from .io import write_dataset

    if args.passes is not None or args.campaign is not None:
        return _simulate_campaign(args)
    if args.speeds is not None or args.dx is not None:
        from .errors import ConfigError

        flag = "--speeds" if args.speeds is not None else "--dx"
        raise ConfigError(f"{flag} needs --passes N (or a --campaign file)")
    _check_output(args.output, "dataset")
    ds = _simulate_dataset(_load(args))
    write_dataset(ds, args.output)
    _say(f"wrote {args.output}")
    return 0


def _simulate_campaign(args: argparse.Namespace) -> int:
    """Plan and check every pass and output first, then simulate all, then write all."""
    from .campaign import (
        campaign_attrs,
        output_paths,
        parse_speeds,
        plan_campaign,
        read_campaign,
        uniform_passes,
        write_all,
    )
    from .errors import ConfigError

    if args.passes is not None and args.passes < 1:
        raise ConfigError(f"--passes {args.passes}: must be >= 1")
    seed = None
    if args.campaign is not None:
        if args.speeds is not None:
            raise ConfigError("--speeds and --campaign: give the speeds in one place")
        seed, specs = read_campaign(args.campaign)
        if args.passes is not None and args.passes != len(specs):
            raise ConfigError(f"--passes {args.passes}: {args.campaign} has {len(specs)} passes")
    else:
        speeds = None if args.speeds is None else parse_speeds(args.speeds, args.passes)
        specs = uniform_passes(args.passes, speeds)
    if seed is not None and args.seed is not None:
        raise ConfigError(f"--seed {args.seed}: {args.campaign} sets the campaign's seed itself")
    model = _load(args)
    paths = output_paths(args.output, len(specs))
    for path in paths:
        _check_output(path, "dataset")
    plan = plan_campaign(model, specs, seed, dx=args.dx)
    datasets = []
    for p in plan:
        sc = p.model.scenario
        changes = "".join(f" --set {o}" for o in p.overrides)
        _say(f"pass {p.index}/{len(plan)}: speed {sc.speed:g} m/s, duration {sc.duration:.4g} s,"
             f" dt {sc.dt:.4g} s, noise seed {p.noise_seed}{changes}")  # fmt: skip
        ds = _simulate_dataset(p.model)
        ds.attrs.update(campaign_attrs(p, len(plan)))
        datasets.append(ds)
    write_all(datasets, paths)
    for path in paths:
        _say(f"wrote {path}")
    return 0


@command(
    "plot-sim",
    "draw the vehicle, bridge and contact-force histories of a simulated dataset",
    arg("data", type=Path, metavar="DATA.nc", help="dataset written by 'vbi-bayes simulate'"),
    arg("-o", "--output", required=True, type=Path, metavar="FIG.png", help="figure to write"),
)
def _plot_sim(args: argparse.Namespace) -> int:
    """Draw what the paper's figures 3 and 4 show (vehicle displacements with the input
    profile, bridge midspan displacement) and the contact forces."""
    from .io import read_dataset
    from .report.simulation_plots import plot_simulation

    _check_output(args.output, "figure", figure=True)
    plot_simulation(read_dataset(args.data), args.output)
    _say(f"wrote {args.output}")
    return 0


DEMO_MODEL = "paper2021"
DEMO_NOISE_PERCENT = 0.01


@command(
    "demo",
    "the whole pipeline on the paper scenario: simulate, sample the posterior, report",
    arg(
        "-o",
        "--output",
        type=Path,
        default=Path("demo-output"),
        metavar="DIR",
        help="output folder, created if missing (its parent must exist; default: demo-output)",
    ),
    arg("--steps", type=int, default=3000, help="most sampler steps (default 3000)"),
    arg("--walkers", type=int, default=16, help="walkers, >= 4 (default 16)"),
    arg("--no-progress", action="store_true", help="no progress bar"),
)
def _demo(args: argparse.Namespace) -> int:
    """Simulate the paper scenario (preset paper2021) with 0.01 % uniform noise, sample the
    posterior of EI and rhoA with the whitened likelihood, and write DIR/data.nc,
    DIR/simulation.png, DIR/posterior.nc and the report DIR/report/index.html."""
    from .config import load_model
    from .io import atomic_path, check_output_folder, write_dataset
    from .report.posterior_report import check_report_folder, write_report
    from .report.simulation_plots import plot_simulation

    out: Path = args.output
    check_output_folder(out, "demo folder")
    model = load_model(DEMO_MODEL, [f"measurement.noise_percent={DEMO_NOISE_PERCENT!r}"])
    data, figure, posterior = out / "data.nc", out / "simulation.png", out / "posterior.nc"
    sample_args = build_parser().parse_args(
        ["sample", str(data), "-o", str(posterior), "--free", "EI,rhoA",
         "--walkers", str(args.walkers), "--steps", str(args.steps),
         "--prior", "EI=uniform:0.5:1.5", "--prior", "rhoA=uniform:0.5:1.5"]
        + (["--no-progress"] if args.no_progress else [])
    )  # fmt: skip
    # Everything is checked before the first file is written.
    plan = _sampling_plan(sample_args, model)
    for path in (data, figure, posterior):
        if path.is_dir():
            raise VBIError(f"{path}: is a folder; the demo writes a file there")
    if out.is_dir():
        check_report_folder(out / "report", posterior, force=False)
    out.mkdir(exist_ok=True)
    ds = _simulate_dataset(model)
    # Both files appear together, or neither does.
    with atomic_path(data) as tmp_data, atomic_path(figure) as tmp_figure:
        write_dataset(ds, tmp_data)
        ds.encoding["source"] = str(data)
        plot_simulation(ds, tmp_figure)
    _say(f"wrote {data} (dataset)")
    _say(f"wrote {figure} (simulation figure)")
    _run_sampling(plan, ds, model, posterior, str(data))
    index = write_report(posterior, out / "report")
    _say(f"wrote {index} (report)")
    return 0


# --------------------------------------------------------------------------- identification

DATA_ARGS: tuple[Arg, ...] = (
    arg("data", type=Path, metavar="DATA.nc", help="dataset (vbi-bayes simulate or import-csv)"),
    arg(
        "--model",
        metavar="MODEL",
        help="model file or preset with the nominal parameters (default: the dataset's own)",
    ),
    arg(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one key of the model (repeatable)",
    ),
    arg("--highpass", type=float, metavar="CYCLES_PER_M", help="spatial high-pass on R1 - R2"),
)
#: The spatial window of J: objective, scan and fit only (the likelihood uses the full grid).
WINDOW_ARG = arg("--window", metavar="X0:X1", help="spatial window of J in m (default: both axles)")


def _data_and_model(args: argparse.Namespace):
    from .config import load_model
    from .io import read_dataset

    ds = read_dataset(args.data)
    if args.model:
        return ds, load_model(args.model, args.overrides)
    return ds, _own_model(ds, args.overrides)


def _own_model(ds, overrides: Sequence[str]):
    """The model stored in a dataset, with ``--set`` overrides."""
    from .config import model_to_dict, parse_with_overrides
    from .io import dataset_model

    model = dataset_model(ds)
    if overrides:
        model = parse_with_overrides(model_to_dict(model), overrides, model.source)
    return model


def _window(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        lo, hi = (float(v) for v in text.split(":"))
    except ValueError:
        raise VBIError(f"--window: expected X0:X1 in m, got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise VBIError(f"--window {text}: expected finite X0 < X1 in m")
    return lo, hi


def _problem(args: argparse.Namespace, free: Sequence[str]):
    from .identify.inverse import InverseProblem, Measurement
    from .physics.vehicle import build_vehicle

    ds, model = _data_and_model(args)
    channels = build_vehicle(model.vehicle).dof_names
    meas = Measurement.from_dataset(ds, channels, str(args.data))
    problem = InverseProblem(meas, model, free, window=_window(args.window), highpass=args.highpass)
    return ds, model, problem


def _name_values(items: Sequence[str], what: str) -> dict[str, str]:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise VBIError(f"{what}: expected NAME=VALUE, got {item!r}")
        out[name.strip()] = value.strip()
    return out


def _float(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise VBIError(f"{what}: not a number: {text!r}") from None
    if not math.isfinite(value):
        raise VBIError(f"{what}: must be finite, got {text!r}")
    return value


def _multiplier(text: str, what: str) -> float:
    """A parameter multiplier: a finite number > 0 (1.0 = the model's value)."""
    value = _float(text, what)
    if value <= 0:
        raise VBIError(f"{what}: a multiplier of the model's value must be > 0, got {text!r}")
    return value


def _fraction(value: float, what: str) -> float:
    """A damage threshold: a fraction of EI in (0, 1)."""
    if not (math.isfinite(value) and 0 < value < 1):
        raise VBIError(f"{what} {value!r}: a fraction of EI in (0, 1), e.g. 0.05")
    return value


def _print_json(obj: Any) -> None:
    import json

    print(json.dumps(obj, indent=2, allow_nan=False, default=float))


@command(
    "objective",
    "print the road-mismatch objective J for one parameter set",
    *DATA_ARGS,
    WINDOW_ARG,
    arg("--param", action="append", default=[], metavar="NAME=VALUE",
        help="a free parameter and its multiplier of the nominal value, > 0 (repeatable; "
             "default EI=1.0)"),
    arg("--json", action="store_true", help="print JSON"),
)  # fmt: skip
def _objective(args: argparse.Namespace) -> int:
    """J(theta) = sum_x (R_1(x) - R_2(x))^2 with the given multipliers (others nominal)."""
    import numpy as np

    params = _name_values(args.param, "--param") or {"EI": "1.0"}
    _, _, problem = _problem(args, list(params))
    theta = np.array([[_multiplier(v, f"--param {k}") for k, v in params.items()]])
    J = float(problem.objective(theta)[0])
    if not np.isfinite(J):
        given = " ".join(f"{k}={v}" for k, v in params.items())
        raise VBIError(
            f"--param {given}: J is not finite: the parameters make the model non-physical "
            "(every value must stay > 0 and damping_ratio < 1)"
        )
    if args.json:
        values = {k: float(v) for k, v in zip(params, theta[0], strict=True)}
        finite = J if np.isfinite(J) else None
        _print_json({"parameters": values, "J": finite, "n_grid": int(problem.x.size)})
    else:
        _say(f"J = {J:.10g} (over {problem.x.size} grid points)")
    return 0


def _range(text: str, what: str):
    import numpy as np

    parts = text.split(":")
    if len(parts) != 3:
        raise VBIError(f"{what}: expected START:STOP:N, got {text!r}")
    start, stop = _float(parts[0], what), _float(parts[1], what)
    try:
        n = int(parts[2])
    except ValueError:
        raise VBIError(f"{what}: N must be an integer, got {parts[2]!r}") from None
    if n < 2:
        raise VBIError(f"{what}: N must be >= 2, got {n}")
    return np.linspace(start, stop, n)


@command(
    "scan",
    "brute-force 1-D or 2-D scan of J, written to NetCDF and plotted",
    *DATA_ARGS,
    WINDOW_ARG,
    arg("--param", required=True, metavar="NAME", help="parameter to scan"),
    arg("--range", required=True, metavar="START:STOP:N", help="multipliers to scan"),
    arg("--param2", metavar="NAME2", help="second parameter (2-D scan)"),
    arg("--range2", metavar="START:STOP:N", help="multipliers of the second parameter"),
    arg("-o", "--output", required=True, type=Path, metavar="SCAN.nc", help="scan to write"),
    arg("--plot", type=Path, metavar="SCAN.png", help="also draw the scan"),
    arg("--log", action="store_true", help="logarithmic J axis (1-D plots)"),
)
def _scan(args: argparse.Namespace) -> int:
    """Evaluate J on a grid of multipliers; list the local minima; mark truth and minimum."""
    from .identify.scan import scan_1d, scan_2d, scan_minima, write_scan
    from .io import atomic_path
    from .report.scan_plots import plot_scan

    if (args.param2 is None) != (args.range2 is None):
        raise VBIError("--param2 and --range2 go together")
    _check_output(args.output, "scan file")
    _check_output(args.plot, "figure", figure=True)
    if args.plot is not None and Path(args.plot).resolve() == Path(args.output).resolve():
        raise VBIError(f"--plot {args.plot}: the same file as -o")
    grid = _range(args.range, "--range")
    grid2 = _range(args.range2, "--range2") if args.param2 else None
    free = [args.param] + ([args.param2] if args.param2 else [])
    ds, _, problem = _problem(args, free)
    if args.param2:
        scan = scan_2d(problem, args.param, grid, args.param2, grid2, data=ds)
    else:
        scan = scan_1d(problem, args.param, grid, data=ds)
    # The scan and its figure appear together, or neither does.
    with contextlib.ExitStack() as stack:
        write_scan(scan, stack.enter_context(atomic_path(args.output)))
        if args.plot:
            plot_scan(scan, stack.enter_context(atomic_path(args.plot)), log=args.log)
    _say(f"wrote {args.output}")
    if args.plot:
        _say(f"wrote {args.plot}")
    minima, best = scan_minima(scan)
    if best:
        _say("minimum: " + ", ".join(f"{k} = {v:.6g}" for k, v in best.items()))
    _say(f"local minima: {len(minima)}")
    for m in minima:
        _say("  " + ", ".join(f"{k} = {v:.6g}" for k, v in m.items()))
    return 0


@command(
    "fit",
    "point estimates of free parameters by minimising J",
    *DATA_ARGS,
    WINDOW_ARG,
    arg("--free", required=True, metavar="NAMES", help="comma-separated free parameters"),
    arg("--method", default="local", metavar="METHOD",
        help="secant-paper, secant, local, global or pso (default: local)"),
    arg("--bounds", action="append", default=[], metavar="NAME=LO:HI",
        help="bounds of a parameter (repeatable; default 0.5:1.5)"),
    arg("--x0", action="append", default=[], metavar="NAME=VALUE",
        help="start of secant and local (repeatable; default: the middle of the bounds)"),
    arg("--fit-seed", type=int, default=0, metavar="N", help="seed of global and pso (default 0)"),
    arg("--json", action="store_true", help="print JSON"),
)  # fmt: skip
def _fit(args: argparse.Namespace) -> int:
    """Estimate the free parameters; report the estimate, J and the evaluations used."""
    from .identify.fit import fit

    free = _free_names(args.free)
    bounds = {}
    for name, text in _name_values(args.bounds, "--bounds").items():
        lo, _, hi = text.partition(":")
        what = f"--bounds {name}={text}"
        bounds[name] = (_float(lo, what), _float(hi, what))
        if not 0 <= bounds[name][0] < bounds[name][1]:
            raise VBIError(f"{what}: expected 0 <= LO < HI")
    x0 = {k: _multiplier(v, f"--x0 {k}") for k, v in _name_values(args.x0, "--x0").items()}
    _, _, problem = _problem(args, free)
    res = fit(problem, free, method=args.method, bounds=bounds or None, x0=x0 or None,
              seed=args.fit_seed)  # fmt: skip
    if args.json:
        out = res.to_dict()
        out.pop("history", None)
        _print_json(out)
    else:
        est = ", ".join(f"{k} = {v:.8g}" for k, v in res.as_mapping().items())
        _say(f"{res.method}: {est}")
        _say(f"J = {res.objective:.6g}, evaluations: {res.evaluations}, "
             f"converged: {res.converged}")  # fmt: skip
    return 0


@command(
    "import-csv",
    "turn a CSV table of measured accelerations into a dataset",
    arg("csv", type=Path, metavar="DATA.csv",
        help="header row, then columns time, z_s1, z_s2, z_u1, z_u2 (and optional speed, x0, "
             "or x_front: the front axle position per sample, for a varying speed)"),
    arg("-o", "--output", required=True, type=Path, metavar="DATA.nc", help="dataset to write"),
    arg("--model", default="paper2021", metavar="MODEL",
        help="model whose vehicle names the channels (default: paper2021)"),
    arg("--speed", type=float, metavar="M_PER_S", help="vehicle speed (else the speed column)"),
    arg("--x0", type=float, metavar="M", help="front axle position at t = 0 (else column x0)"),
)  # fmt: skip
def _import_csv(args: argparse.Namespace) -> int:
    """Validate a CSV measurement (NaN, inf, time order, channels) and write it as NetCDF."""
    from .config import load_model, model_to_toml
    from .io import read_csv_measurement, write_dataset
    from .physics.vehicle import build_vehicle

    _check_output(args.output, "dataset")
    model = load_model(args.model)
    ds = read_csv_measurement(args.csv, build_vehicle(model.vehicle).dof_names, args.speed, args.x0)
    ds.attrs["model_toml"] = model_to_toml(model)
    write_dataset(ds, args.output)
    _say(f"wrote {args.output} ({ds.sizes['time']} samples)")
    return 0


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
        help="several passes on one spatial grid (simulate --dx): add the road consistency "
        "between passes (each pass's mean road must match pass 1's) to the likelihood"),
    arg("--prior", action="append", default=[], metavar="NAME=SPEC",
        help="prior of a free parameter, e.g. EI=uniform:0.5:1.5, rhoA=normal:1:0.1 or "
             "EI_3=damage:WEIGHT:SIGMA:MAX_REDUCTION:UPPER (mostly intact) (repeatable; "
             "default uniform:0.5:1.5)"),
    arg("--walkers", type=int, help="walkers per ensemble, >= 4 (default 32)"),
    arg("--steps", type=int, help="most steps per ensemble (default 5000)"),
    arg("--min-steps", type=int, help="fewest steps before stopping early (default 500)"),
    arg("--moves", choices=("de-snooker", "stretch"), help="default: de-snooker"),
    arg("--engine", choices=("auto", "emcee", "pt", "dynesty", "grid"),
        help="posterior engine (default auto: emcee with the modes of a likelihood scan and "
        "mode-jump moves; grid: exact, 1 or 2 free parameters)"),
    arg("--ensembles", type=int, help="independent ensembles, for R-hat (default 4)"),
    arg("--sample-seed", type=int, help="sampler seed (default 0)"),
    arg("--init", choices=("fit", "prior"),
        help="start at the modes found (auto) or around the MAP (emcee); or from the prior "
        "(default: fit)"),
    arg("--checkpoint", type=Path, metavar="FILE",
        help="the engine's checkpoint file (emcee: HDF5 written every step; its folder must "
        "exist), plus FILE.prelude.json"),
    arg("--resume", action="store_true", help="continue from --checkpoint (must exist)"),
    arg("--no-progress", action="store_true", help="no progress bar"),
)  # fmt: skip


def _free_names(text: str) -> tuple[str, ...]:
    names = tuple(f.strip() for f in text.split(",") if f.strip())
    if not names:
        raise VBIError(f"--free {text!r}: no parameter names given (e.g. --free EI,rhoA)")
    return names


def _inference_settings(args: argparse.Namespace, model):
    """The model's [inference] settings with the flags applied; a bad flag names itself."""
    from .inference.posterior import InferenceSettings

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
    if args.engine:
        st.engine = args.engine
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
    from .errors import ConfigError
    from .inference.posterior import DEFAULT_PRIOR, sampler_settings
    from .inference.priors import PriorSet

    st = _inference_settings(args, model)
    flags = {"nwalkers": ("--walkers", args.walkers), "max_steps": ("--steps", args.steps),
             "min_steps": ("--min-steps", args.min_steps),
             "n_ensembles": ("--ensembles", args.ensembles),
             "seed": ("--sample-seed", args.sample_seed)}  # fmt: skip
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
    from .api import run_sampling
    from .inference.result import save_posterior

    st = plan.settings
    _say(f"sampling {', '.join(st.free)} with the {st.likelihood} likelihood, engine {st.engine}")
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
    facts = ", ".join(f"{k} {a[k]}" for k in ("steps", "tau") if k in a)
    _say(f"wrote {output}: engine {a['engine']}, converged {a['converged']}, {facts}, "
         f"evaluations {a['evaluations']}, {float(a['wall_s']):.1f} s")  # fmt: skip
    for line in posterior_warnings(tree):
        _warn(line)
    return tree


def posterior_warnings(tree) -> list[str]:
    """Every diagnostic warning of a posterior tree: the same list the report shows."""
    from .inference.diagnostics import diagnostic_warnings, posterior_correlation, summarize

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
    from .config import load_model
    from .inference.posterior import inference_data_files
    from .io import read_dataset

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
    "sample the posterior of the free parameters of one or more passes (engines auto, emcee, "
    "pt, dynesty, grid; ArviZ NetCDF output)",
    PASSES_ARG,
    *DATA_ARGS[1:],
    *SAMPLE_ARGS,
    arg("-o", "--output", required=True, type=Path, metavar="POSTERIOR.nc",
        help="posterior file to write (its folder must exist)"),
)  # fmt: skip
def _sample(args: argparse.Namespace) -> int:
    """Posterior of prior x likelihood of the road mismatch. The default engine (auto) scans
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


@command(
    "report",
    "corner, trace, rank and marginal plots, summary table and index.html of a posterior",
    arg("posterior", type=Path, metavar="POSTERIOR.nc",
        help="file written by 'sample' (or a STUDY.nc of 'study')"),
    arg("-o", "--output", required=True, type=Path, metavar="DIR",
        help="report folder: created if missing (its parent must exist); in an existing one "
             "only the report's own files are replaced"),
    arg("--format", dest="fmt", choices=("png", "svg", "pdf"), default="png",
        help="format of the figures (default: png)"),
    arg("--force", action="store_true",
        help="write into a folder that holds other files (they are kept)"),
    arg("--damage-threshold", type=float, default=0.05, metavar="D",
        help="per-element EI free: the damage section's P(EI_j < (1 - D) EI_j,ref) "
        "(default 0.05)"),
)  # fmt: skip
def _report(args: argparse.Namespace) -> int:
    """Write the posterior report (or a noise study's report) and print its diagnostic
    warnings and the physical values (multiplier x nominal value, with units)."""
    from .api import report
    from .study.store import is_study_file

    if is_study_file(args.posterior):  # a noise study has its own report
        from .study.report import write_study_report

        _say(f"wrote {write_study_report(args.posterior, args.output)}")
        return 0
    d = _fraction(args.damage_threshold, "--damage-threshold")
    index = report(args.posterior, args.output, force=args.force, fmt=args.fmt,
                   damage_threshold=d)  # fmt: skip
    warnings_file = Path(args.output) / "warnings.txt"
    if warnings_file.exists():
        for line in warnings_file.read_text().splitlines():
            if line.strip():
                _warn(line)
    summary = (Path(args.output) / "summary.md").read_text(encoding="utf-8").splitlines()
    for line in summary:
        if line.startswith("- "):
            _say(line[2:])
    _say(f"wrote {index}")
    return 0


@command(
    "compare",
    "the change of per-element EI between two campaigns' posteriors (table and figure)",
    arg("baseline", type=Path, metavar="BASELINE.nc", help="the earlier campaign's posterior"),
    arg("current", type=Path, metavar="CURRENT.nc", help="the later campaign's posterior"),
    arg("-o", "--output", required=True, type=Path, metavar="DIR",
        help="folder for change.csv, change.md and the figure (created if missing; its parent "
        "must exist)"),
    arg("--damage-threshold", type=float, default=0.05, metavar="D",
        help="P(EI_now < (1 - D) EI_then) per element (default 0.05)"),
    arg("--format", dest="fmt", choices=("png", "svg", "pdf"), default="png",
        help="format of the figure (default: png)"),
)  # fmt: skip
def _compare(args: argparse.Namespace) -> int:
    """Both posteriors need the same per-element EI free (EI_1..EI_n) on the same mesh; each
    current draw is divided by a randomly paired baseline draw (independent campaigns), in
    physical EI. Prints P(reduction > D), the median and 90 % interval per element."""
    from .report.compare import compare_campaigns

    d = _fraction(args.damage_threshold, "--damage-threshold")
    m = compare_campaigns(args.baseline, args.current, args.output, d=d, fmt=args.fmt)
    s = m.summary
    for j, p, med, lo, hi in zip(m.elements, s.probability, s.median, s.lower, s.upper,
                                 strict=True):  # fmt: skip
        _say(f"EI_{j}: P(reduction > {d:g}) = {p:.3f}, median {med:+.4f} "
             f"({s.interval:.0%}: {lo:+.4f} .. {hi:+.4f})")  # fmt: skip
    _say(f"wrote {args.output / 'change.csv'}, change.md, change.{args.fmt}")
    return 0


from .study import cli as _study_cli  # noqa: E402, F401  (registers 'study')

# --------------------------------------------------------------------------- parser, main


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line ``error: ...`` and exit code 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"error: {self.prog}: {_one_line(message)} (see {self.prog} --help)\n")
        raise SystemExit(EXIT_ERROR)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="vbi-bayes",
        description="Bayesian identification of bridges from the vibration of a vehicle "
        "that drives over them (vehicle-bridge interaction).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for cmd in COMMANDS.values():
        p = sub.add_parser(
            cmd.name,
            help=cmd.help,
            description=cmd.description or cmd.help,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        for names, options in cmd.arguments:
            p.add_argument(*names, **options)
        p.set_defaults(func=cmd.run)
    return parser


def _error(message: object) -> int:
    sys.stderr.write(f"error: {_one_line(message)}\n")
    sys.stderr.flush()
    return EXIT_ERROR


def _os_error(exc: OSError) -> str:
    where = exc.filename if exc.filename is not None else ""
    what = exc.strerror or str(exc)
    return f"{where}: {what}" if where else what


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI on ``argv`` (default: sys.argv[1:]); returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(None if argv is None else list(argv))
    except SystemExit as exc:  # --help, --version, usage errors
        return exc.code if isinstance(exc.code, int) else EXIT_ERROR
    try:
        return int(args.func(args))
    except VBIError as exc:
        return _error(exc)
    except OSError as exc:
        return _error(_os_error(exc))
    except KeyboardInterrupt:
        return _error("interrupted")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
