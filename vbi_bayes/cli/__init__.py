"""The ``vbi-bayes`` command line.

Each subcommand is one function registered with :func:`command`, which also declares its
arguments; :func:`main` builds the parser from the registry. A command returns its exit code.
Every user error (:class:`~vbi_bayes.errors.VBIError`, or an OSError on an output file) becomes
one line ``error: ...`` on stderr and exit code 2; warnings print as ``warning: ...``. Every
command first runs its preflight (`vbi_bayes.cli.preflight`): its inputs, output paths (locked
against a second writer until the command ends), Dask scheduler and the memory, disk and time
its run will need are checked before any heavy import or computation. It creates no folder but
the one it is asked to write (``report -o DIR``, ``demo -o DIR``, whose parent must exist) and
writes atomically, so a failed command leaves nothing behind.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from vbi_bayes.cli import identify, preflight, report, sample, simulate, study
from vbi_bayes.cli.base import (
    COMMANDS,
    EXIT_ERROR,
    Command,
    Parser,
    add_command,
    arg,
    command,
    one_line,
)
from vbi_bayes.errors import VBIError
from vbi_bayes.version import __version__

__all__ = ["COMMANDS", "COMMAND_MODULES", "EXIT_ERROR", "Command", "arg", "command", "main"]

#: The command modules, in the order ``--help`` lists their commands. Each registers its
#: commands (`command`) when it is imported; none imports a numerical library before its
#: command runs, so that ``--version`` and ``--help`` stay fast.
COMMAND_MODULES = (simulate, identify, sample, report, study)

# --------------------------------------------------------------------------- parser, main


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="vbi-bayes",
        description="Bayesian identification of bridges from the vibration of a vehicle "
        "that drives over them (vehicle-bridge interaction).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    rank = {module.__name__: i for i, module in enumerate(COMMAND_MODULES)}
    # a command registered by another module (a plug-in) is listed after the built-in ones
    for cmd in sorted(COMMANDS.values(), key=lambda c: rank.get(c.run.__module__, len(rank))):
        p = sub.add_parser(
            cmd.name,
            help=cmd.help,
            description=cmd.description or cmd.help,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        add_command(p, cmd)
    return parser


def _error(message: object) -> int:
    sys.stderr.write(f"error: {one_line(message)}\n")
    sys.stderr.flush()
    return EXIT_ERROR


def _os_error(exc: OSError) -> str:
    where = exc.filename if exc.filename is not None else ""
    what = exc.strerror or str(exc)
    return f"{where}: {what}" if where else what


#: The numerical libraries' thread pools, one thread each unless the user set them: the
#: package runs parameter sets side by side on threads of its own (`vbi_bayes.threads`, every
#: core), and BLAS threads inside them oversubscribe the cores (measured on the 2-core VM at
#: load 2.7: the whitened likelihood with c_u free 3.74 -> 1.77 ms a set; one (32 x 225) x
#: (225 x 81) product 28 -> 0.02 ms). Set before the first numerical import (the commands
#: import them when they run).
BLAS_THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI on ``argv`` (default: sys.argv[1:]); returns the exit code."""
    for name in BLAS_THREAD_ENV:
        os.environ.setdefault(name, "1")
    parser = build_parser()
    try:
        args = parser.parse_args(None if argv is None else list(argv))
    except SystemExit as exc:  # --help, --version, usage errors
        return exc.code if isinstance(exc.code, int) else EXIT_ERROR
    try:
        with preflight.session():  # the outputs' locks, held until the command ends
            return int(args.func(args))
    except VBIError as exc:
        return _error(exc)
    except OSError as exc:
        return _error(_os_error(exc))
    except KeyboardInterrupt:
        return _error("interrupted")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
