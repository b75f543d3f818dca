"""What every command shares: the command registry, common arguments, messages, model and
data loading, value parsing."""

from __future__ import annotations

import argparse
import contextlib
import inspect
import math
import sys
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import vbi_bayes.cli.preflight as preflight
from vbi_bayes.errors import VBIError

#: Exit code of every user error (bad input, unreadable data, failed output).
EXIT_ERROR = 2

Arg = tuple[tuple[Any, ...], dict[str, Any]]


def arg(*names: Any, **options: Any) -> Arg:
    """One ``add_argument`` call, declared for :func:`command`."""
    return names, options


class LazyChoices:
    """Argparse ``choices`` read from a registry when a value is checked or the help is shown,
    not when the parser is built: a registry imports the numerical libraries (which
    ``--version`` and ``--help`` must not load), and a name registered later is offered too.
    ``names`` returns the current names."""

    def __init__(self, names: Callable[[], Iterable[str]]) -> None:
        self._names = names

    def __contains__(self, name: object) -> bool:
        return name in tuple(self._names())

    def __iter__(self) -> Iterator[str]:
        return iter(tuple(self._names()))


#: The built-in samplers and noise models (`tests/reliability/test_imports.py` checks them
#: against the registries): the choices a command checks without importing a registry. A
#: name registered by the user's code is there too, once that code imported the registry.
BUILT_IN_SAMPLERS = ("auto", "emcee", "mcmc", "pt", "dynesty", "grid", "importance")
BUILT_IN_NOISE_MODELS = ("white", "channels", "ar1", "sensor", "sensor_filtered")


def _registered(module: str, attribute: str, built_in: tuple[str, ...]) -> tuple[str, ...]:
    """The names of a registry if its module was imported (by a user's extension), else the
    built-in ones: checking a flag must not import the numerical libraries."""
    loaded = sys.modules.get(module)
    return tuple(getattr(loaded, attribute)) if loaded is not None else built_in


def _sampler_names() -> tuple[str, ...]:
    return _registered("vbi_bayes.samplers.registry", "SAMPLERS", BUILT_IN_SAMPLERS)


#: The registered samplers' names (`vbi_bayes.samplers`).
SAMPLER_CHOICES = LazyChoices(_sampler_names)


def _noise_model_names() -> tuple[str, ...]:
    return _registered("vbi_bayes.noise.registry", "NOISE_MODELS", BUILT_IN_NOISE_MODELS)


#: The registered noise models' names (`vbi_bayes.noise`).
NOISE_MODEL_CHOICES = LazyChoices(_noise_model_names)


def sampler_args(help_text: str) -> tuple[Arg, Arg]:
    """``--sampler NAME`` and its older spelling ``--engine NAME`` (hidden, same value)."""
    return (
        arg("--sampler", choices=SAMPLER_CHOICES, metavar="NAME",
            help=f"{help_text} (one of: %(choices)s)"),
        arg("--engine", dest="sampler", choices=SAMPLER_CHOICES, metavar="NAME",
            help=argparse.SUPPRESS),
    )  # fmt: skip


@dataclass(frozen=True)
class Command:
    """A registered subcommand: its name, one-line help, arguments and function."""

    name: str
    help: str
    arguments: tuple[Arg, ...]
    run: Callable[[argparse.Namespace], int]
    description: str = ""


#: Subcommand name -> Command, in the order they were registered (``--help`` orders them by
#: `vbi_bayes.cli.COMMAND_MODULES`).
COMMANDS: dict[str, Command] = {}


def command(name: str, help: str, *arguments: Arg) -> Callable[[Callable], Callable]:
    """Register the decorated function ``f(args) -> int`` as subcommand ``name``."""

    def register(func: Callable[[argparse.Namespace], int]) -> Callable:
        doc = inspect.cleandoc(func.__doc__ or "")
        COMMANDS[name] = Command(name, help, tuple(arguments), func, doc)
        return func

    return register


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line ``error: ...`` and exit code 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"error: {self.prog}: {one_line(message)} (see {self.prog} --help)\n")
        raise SystemExit(EXIT_ERROR)


def add_command(parser: argparse.ArgumentParser, cmd: Command) -> None:
    """Declare ``cmd``'s arguments on ``parser`` (its own parser or a subcommand's)."""
    for names, options in cmd.arguments:
        parser.add_argument(*names, **options)
    parser.set_defaults(func=cmd.run)


def command_parser(name: str) -> Parser:
    """The parser of the one registered command ``name``, as ``vbi-bayes NAME`` parses it (a
    command that runs another, as demo runs sample, builds that one's arguments with it)."""
    cmd = COMMANDS[name]
    parser = Parser(prog=f"vbi-bayes {name}", description=cmd.description or cmd.help,
                    formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    add_command(parser, cmd)
    return parser


# --------------------------------------------------------------------------- shared pieces


#: The model file and its overrides, shared by every command that takes a model.
def _overrides_arg(help: str) -> Arg:
    """The repeatable ``--set SECTION.KEY=VALUE`` of a model."""
    return arg("--set", dest="overrides", action="append", default=[],
               metavar="SECTION.KEY=VALUE", help=help)  # fmt: skip


MODEL_ARGS: tuple[Arg, ...] = (
    arg(
        "model",
        metavar="MODEL",
        help="model file (.toml) or preset name (e.g. paper2021)",
    ),
    _overrides_arg("override one key of the model file (repeatable), e.g. --set road.class=B"),
)

MEASUREMENT_ARGS: tuple[Arg, ...] = (
    arg("--noise", type=float, metavar="PERCENT", help="measurement.noise_percent"),
    arg("--seed", type=int, metavar="N", help="measurement.seed (seed of the sensor noise)"),
)


def say(message: str) -> None:
    print(message, flush=True)


def warn(message: str) -> None:
    print(f"warning: {one_line(message)}", file=sys.stderr, flush=True)


def one_line(text: object) -> str:
    lines = [s.strip() for s in str(text).strip().splitlines() if s.strip()]
    return " ".join(lines) if lines else "unknown error"


@contextlib.contextmanager
def printed_warnings() -> Iterator[None]:
    """Print the Python warnings raised inside the block as ``warning: ...`` lines, each once,
    as they happen (a long run announces itself before it starts)."""
    seen: set[str] = set()

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        text = str(message)
        if text not in seen:
            seen.add(text)
            warn(text)

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = show
        yield


def model_from_args(args: argparse.Namespace):
    """The model of MODEL_ARGS (and MEASUREMENT_ARGS, where the command has them)."""
    from vbi_bayes.config import load_model
    from vbi_bayes.errors import ConfigError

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


def check_output(path: Path | None, what: str, figure: bool = False) -> None:
    """Refuse an output path that cannot be written, before the command does any work, and
    lock it against a second writer until the command ends (`preflight.output`)."""
    preflight.output(path, what, figure=figure)


# --------------------------------------------------------------------------- identification

DATA_ARGS: tuple[Arg, ...] = (
    arg("data", type=Path, metavar="DATA.nc", help="dataset (vbi-bayes simulate or import-csv)"),
    arg(
        "--model",
        metavar="MODEL",
        help="model file or preset with the nominal parameters (default: the dataset's own)",
    ),
    _overrides_arg("override one key of the model (repeatable)"),
    arg("--highpass", type=float, metavar="CYCLES_PER_M", help="spatial high-pass on R1 - R2"),
)
#: The spatial window of J: objective, scan and fit only (the likelihood uses the full grid).
WINDOW_ARG = arg("--window", metavar="X0:X1", help="spatial window of J in m (default: both axles)")


def _data_and_model(args: argparse.Namespace):
    from vbi_bayes.config import load_model
    from vbi_bayes.io import read_dataset

    ds = read_dataset(args.data)
    if args.model:
        return ds, load_model(args.model, args.overrides)
    return ds, own_model(ds, args.overrides)


def own_model(ds, overrides: Sequence[str]):
    """The model stored in a dataset, with ``--set`` overrides."""
    from vbi_bayes.config import model_to_dict, parse_with_overrides
    from vbi_bayes.io import dataset_model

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


def inverse_problem(args: argparse.Namespace, free: Sequence[str]):
    from vbi_bayes.identify.inverse import InverseProblem, Measurement
    from vbi_bayes.physics.vehicle import build_vehicle

    ds, model = _data_and_model(args)
    channels = build_vehicle(model.vehicle).dof_names
    meas = Measurement.from_dataset(ds, channels, str(args.data))
    problem = InverseProblem(meas, model, free, window=_window(args.window), highpass=args.highpass)
    return ds, model, problem


def name_values(items: Sequence[str], what: str) -> dict[str, str]:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise VBIError(f"{what}: expected NAME=VALUE, got {item!r}")
        out[name.strip()] = value.strip()
    return out


def parse_float(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise VBIError(f"{what}: not a number: {text!r}") from None
    if not math.isfinite(value):
        raise VBIError(f"{what}: must be finite, got {text!r}")
    return value


def parse_multiplier(text: str, what: str) -> float:
    """A parameter multiplier: a finite number > 0 (1.0 = the model's value)."""
    value = parse_float(text, what)
    if value <= 0:
        raise VBIError(f"{what}: a multiplier of the model's value must be > 0, got {text!r}")
    return value


def parse_fraction(value: float, what: str) -> float:
    """A damage threshold: a fraction of EI in (0, 1)."""
    if not (math.isfinite(value) and 0 < value < 1):
        raise VBIError(f"{what} {value!r}: a fraction of EI in (0, 1), e.g. 0.05")
    return value


def print_json(obj: Any) -> None:
    import json

    print(json.dumps(obj, indent=2, allow_nan=False, default=float))


def free_names(text: str, flag: str = "--free") -> tuple[str, ...]:
    """The names of a comma-separated flag (``--free``, ``--population``), at least one."""
    names = tuple(f.strip() for f in text.split(",") if f.strip())
    if not names:
        raise VBIError(f"{flag} {text!r}: no parameter names given (e.g. {flag} "
                       f"{'k_s1,m_s' if flag == '--population' else 'EI,rhoA'})")  # fmt: skip
    return names
