"""Commands objective, scan, fit and import-csv: J and point estimates."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

import vbi_bayes.cli.preflight as preflight
from vbi_bayes.cli.base import (
    DATA_ARGS,
    WINDOW_ARG,
    arg,
    check_output,
    command,
    free_names,
    inverse_problem,
    name_values,
    parse_float,
    parse_multiplier,
    print_json,
    say,
)
from vbi_bayes.errors import ConfigError, VBIError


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

    preflight.input_file(args.data)
    given = name_values(args.param, "--param")
    params = given or {"EI": "1.0"}
    _, _, problem = inverse_problem(args, list(params))
    # A parameter free in its own unit (nominal 0: delay_body, the springs of a simply
    # supported model, a zero damper) is a value, possibly negative (delay_body), not a
    # multiplier; the check of its domain is J's finiteness below.
    own = dict(zip(problem.space.names, problem.space.own_unit, strict=True))
    parse = {True: parse_float, False: parse_multiplier}
    theta = np.array([[parse[own[k]](v, f"--param {k}") for k, v in params.items()]])
    with np.errstate(all="ignore"):  # a non-finite J is the error below, not a warning
        J = float(problem.objective(theta)[0])
    if not np.isfinite(J) and given:
        text = " ".join(f"{k}={v}" for k, v in params.items())
        raise VBIError(
            f"--param {text}: J is not finite: the parameters make the model non-physical "
            "(every value must stay > 0, a value in its own unit >= 0, and damping_ratio < 1)"
        )
    if not np.isfinite(J):  # at the nominal model: the data (or the model) are at fault
        raise VBIError(
            f"{args.data}: J is not finite at the nominal parameters: the record's values or "
            "the model (--model / --set) give a non-finite road"
        )
    if args.json:
        values = {k: float(v) for k, v in zip(params, theta[0], strict=True)}
        finite = J if np.isfinite(J) else None
        print_json({"parameters": values, "J": finite, "n_grid": int(problem.x.size)})
    else:
        say(f"J = {J:.10g} (over {problem.x.size} grid points)")
    return 0


def _range(text: str, what: str) -> tuple[float, float, int]:
    """START:STOP:N of a scan, checked (the grid itself is made once the scan's cost is)."""
    parts = text.split(":")
    if len(parts) != 3:
        raise VBIError(f"{what}: expected START:STOP:N, got {text!r}")
    start, stop = parse_float(parts[0], what), parse_float(parts[1], what)
    try:
        n = int(parts[2])
    except ValueError:
        raise VBIError(f"{what}: N must be an integer, got {parts[2]!r}") from None
    if n < 2:
        raise VBIError(f"{what}: N must be >= 2, got {n}")
    return start, stop, n


def _grid(spec: tuple[float, float, int]):
    import numpy as np

    return np.linspace(*spec)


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
    from vbi_bayes.resources import scan_cost

    if (args.param2 is None) != (args.range2 is None):
        raise VBIError("--param2 and --range2 go together")
    if preflight.same_file(args.plot, args.output):
        raise VBIError(f"--plot {args.plot}: the same file as -o")
    check_output(args.output, "scan file")
    check_output(args.plot, "figure", figure=True)
    preflight.input_file(args.data)
    spec = _range(args.range, "--range")
    spec2 = _range(args.range2, "--range2") if args.param2 else None
    n_sets = spec[2] * (spec2[2] if spec2 else 1)
    n_free = 2 if args.param2 else 1
    culprit = f"--range {args.range}" + (f" x --range2 {args.range2}" if spec2 else "")
    cost = scan_cost(n_sets, n_free, preflight.record_size(args.data) or 0)
    preflight.check_run(cost, culprit, "scan fewer points (N)")
    from vbi_bayes.identify.scan import scan_1d, scan_2d, scan_minima, write_scan
    from vbi_bayes.io import atomic_path
    from vbi_bayes.reporting.scan_plots import plot_scan

    grid, grid2 = _grid(spec), (_grid(spec2) if spec2 else None)
    free = [args.param] + ([args.param2] if args.param2 else [])
    ds, _, problem = inverse_problem(args, free)
    preflight.announce()  # every check passed: the work starts
    if args.param2:
        scan = scan_2d(problem, args.param, grid, args.param2, grid2, data=ds)
    else:
        scan = scan_1d(problem, args.param, grid, data=ds)
    # The scan and its figure appear together, or neither does.
    with contextlib.ExitStack() as stack:
        write_scan(scan, stack.enter_context(atomic_path(args.output)))
        if args.plot:
            plot_scan(scan, stack.enter_context(atomic_path(args.plot)), log=args.log)
    say(f"wrote {args.output}")
    if args.plot:
        say(f"wrote {args.plot}")
    minima, best = scan_minima(scan)
    if best:
        say("minimum: " + ", ".join(f"{k} = {v:.6g}" for k, v in best.items()))
    say(f"local minima: {len(minima)}")
    for m in minima:
        say("  " + ", ".join(f"{k} = {v:.6g}" for k, v in m.items()))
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
    from vbi_bayes.identify.fit import fit

    preflight.input_file(args.data)
    free = free_names(args.free)
    bounds = {}
    for name, text in name_values(args.bounds, "--bounds").items():
        lo, _, hi = text.partition(":")
        what = f"--bounds {name}={text}"
        bounds[name] = (parse_float(lo, what), parse_float(hi, what))
        if not 0 <= bounds[name][0] < bounds[name][1]:
            raise VBIError(f"{what}: expected 0 <= LO < HI")
    x0 = {k: parse_multiplier(v, f"--x0 {k}") for k, v in name_values(args.x0, "--x0").items()}
    _, _, problem = inverse_problem(args, free)
    res = fit(problem, free, method=args.method, bounds=bounds or None, x0=x0 or None,
              seed=args.fit_seed)  # fmt: skip
    if args.json:
        out = res.to_dict()
        out.pop("history", None)
        print_json(out)
    else:
        est = ", ".join(f"{k} = {v:.8g}" for k, v in res.as_mapping().items())
        say(f"{res.method}: {est}")
        say(f"J = {res.objective:.6g}, evaluations: {res.evaluations}, "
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
    arg("--direction", type=int, choices=(1, -1), metavar="1|-1",
        help="travel towards +x (1, default) or -x (-1) (an x_front column says it itself)"),
    arg("--lane", type=int, default=1, metavar="N",
        help="lane the pass drove in (default 1; the cross-pass term joins passes of one lane)"),
)  # fmt: skip
def _import_csv(args: argparse.Namespace) -> int:
    """Validate a CSV measurement (NaN, inf, time order, channels) and write it as NetCDF."""
    check_output(args.output, "dataset")
    preflight.input_file(args.csv, "CSV file")
    from vbi_bayes.config import load_model, model_to_toml
    from vbi_bayes.io import is_lane, read_csv_measurement, write_dataset
    from vbi_bayes.physics.vehicle import build_vehicle

    if not is_lane(args.lane):
        raise ConfigError(f"--lane {args.lane}: must be an integer >= 1")
    model = load_model(args.model)
    ds = read_csv_measurement(args.csv, build_vehicle(model.vehicle).dof_names, args.speed,
                              args.x0, args.direction)  # fmt: skip
    ds.attrs["model_toml"] = model_to_toml(model)
    ds.attrs["lane"] = args.lane
    write_dataset(ds, args.output)
    say(f"wrote {args.output} ({ds.sizes['time']} samples)")
    return 0
