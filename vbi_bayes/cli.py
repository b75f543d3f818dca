"""The ``vbi-bayes`` command line.

Each subcommand is one function registered with :func:`command`, which also declares its
arguments; :func:`main` builds the parser from the registry. A command returns its exit code.
Every user error (:class:`~vbi_bayes.errors.VBIError`, or an OSError on an output file) becomes
one line ``error: ...`` on stderr and exit code 2; warnings print as ``warning: ...``. Outputs
are written atomically, so a failed command leaves no output file behind.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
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
    """Print the Python warnings raised inside the block as ``warning: ...`` lines."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield
        finally:
            seen = set()
            for w in caught:
                text = str(w.message)
                if text not in seen:
                    seen.add(text)
                    _warn(text)


def _load(args: argparse.Namespace):
    """The model of MODEL_ARGS (and MEASUREMENT_ARGS, where the command has them)."""
    from .config import load_model

    overrides = list(args.overrides)
    if getattr(args, "noise", None) is not None:
        overrides.append(f"measurement.noise_percent={args.noise!r}")
    if getattr(args, "seed", None) is not None:
        overrides.append(f"measurement.seed={args.seed!r}")
    return load_model(args.model, overrides)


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
    arg("-o", "--output", required=True, type=Path, metavar="DATA.nc", help="dataset to write"),
    *MEASUREMENT_ARGS,
)
def _simulate(args: argparse.Namespace) -> int:
    """Simulate the crossing of MODEL and write the measured accelerations, the true
    responses and the model to DATA.nc (schema in the README)."""
    from .io import write_dataset

    ds = _simulate_dataset(_load(args))
    write_dataset(ds, args.output)
    _say(f"wrote {args.output}")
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

    plot_simulation(read_dataset(args.data), args.output)
    _say(f"wrote {args.output}")
    return 0


DEMO_MODEL = "paper2021"
DEMO_NOISE_PERCENT = 0.01


@command(
    "demo",
    "run the main job on the paper scenario and write its outputs to a folder",
    arg(
        "-o",
        "--output",
        type=Path,
        default=Path("demo-output"),
        metavar="DIR",
        help="output folder (default: demo-output)",
    ),
)
def _demo(args: argparse.Namespace) -> int:
    """Simulate the paper scenario (preset paper2021) with the paper's 0.01 % uniform noise
    and write DIR/data.nc and DIR/simulation.png."""
    from .config import load_model
    from .io import atomic_path, write_dataset
    from .report.simulation_plots import plot_simulation

    out: Path = args.output
    out.mkdir(parents=True, exist_ok=True)
    model = load_model(DEMO_MODEL, [f"measurement.noise_percent={DEMO_NOISE_PERCENT!r}"])
    ds = _simulate_dataset(model)
    data, figure = out / "data.nc", out / "simulation.png"
    # Both files appear together, or neither does.
    with atomic_path(data) as tmp_data, atomic_path(figure) as tmp_figure:
        write_dataset(ds, tmp_data)
        ds.encoding["source"] = str(data)
        plot_simulation(ds, tmp_figure)
    _say(f"wrote {data} (dataset)")
    _say(f"wrote {figure} (simulation figure)")
    return 0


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
