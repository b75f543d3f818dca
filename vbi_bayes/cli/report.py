"""Commands report and compare."""

from __future__ import annotations

import argparse
from pathlib import Path

from vbi_bayes.cli.base import arg, command, parse_fraction, say, warn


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
    from vbi_bayes.api import report
    from vbi_bayes.study.store import is_study_file

    if is_study_file(args.posterior):  # a noise study has its own report
        from vbi_bayes.study.report import write_study_report

        say(f"wrote {write_study_report(args.posterior, args.output)}")
        return 0
    d = parse_fraction(args.damage_threshold, "--damage-threshold")
    index = report(args.posterior, args.output, force=args.force, fmt=args.fmt,
                   damage_threshold=d)  # fmt: skip
    warnings_file = Path(args.output) / "warnings.txt"
    if warnings_file.exists():
        for line in warnings_file.read_text().splitlines():
            if line.strip():
                warn(line)
    summary = (Path(args.output) / "summary.md").read_text(encoding="utf-8").splitlines()
    for line in summary:
        if line.startswith("- "):
            say(line[2:])
    say(f"wrote {index}")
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
    from vbi_bayes.reporting.compare import compare_campaigns

    d = parse_fraction(args.damage_threshold, "--damage-threshold")
    m = compare_campaigns(args.baseline, args.current, args.output, d=d, fmt=args.fmt)
    s = m.summary
    for j, p, med, lo, hi in zip(m.elements, s.probability, s.median, s.lower, s.upper,
                                 strict=True):  # fmt: skip
        say(f"EI_{j}: P(reduction > {d:g}) = {p:.3f}, median {med:+.4f} "
             f"({s.interval:.0%}: {lo:+.4f} .. {hi:+.4f})")  # fmt: skip
    say(f"wrote {args.output / 'change.csv'}, change.md, change.{args.fmt}")
    return 0
