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
import importlib
import sys
from collections.abc import Sequence
from typing import NoReturn

from vbi_bayes.cli.base import (  # noqa: F401  (the package's interface, also for study.cli)
    COMMANDS,
    EXIT_ERROR,
    MODEL_ARGS,
    Command,
    _load,
    _name_values,
    _one_line,
    _say,
    arg,
    command,
)
from vbi_bayes.errors import VBIError
from vbi_bayes.version import __version__

# The commands register themselves on import, in the order --help lists them.
for _module in ("simulate", "identify", "sample", "report", "..study.cli"):
    importlib.import_module(_module if _module.startswith("..") else f".{_module}", __name__)

__all__ = ["COMMANDS", "EXIT_ERROR", "Command", "arg", "command", "main"]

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
