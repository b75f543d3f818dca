"""Commands simulate (one pass or a campaign), plot-sim and demo."""

from __future__ import annotations

import argparse
from pathlib import Path

import vbi_bayes.cli.preflight as preflight
from vbi_bayes.cli.base import (
    MEASUREMENT_ARGS,
    MODEL_ARGS,
    arg,
    check_output,
    command,
    command_parser,
    model_from_args,
    printed_warnings,
    say,
    warn,
)
from vbi_bayes.cli.sample import run_plan, sampling_plan
from vbi_bayes.errors import VBIError
from vbi_bayes.resources import check_cost


def _simulate_dataset(model):
    """Simulate a model, print its summary and warnings; return the dataset."""
    from vbi_bayes.simulation import simulate

    with printed_warnings():
        sim = simulate(model)
    ds = sim.to_dataset()
    sc = model.scenario
    lost = sim.loss_of_contact
    for i, axle in enumerate(sim.vehicle.axle_names):
        if lost[:, i].any():
            k = int(lost[:, i].argmax())
            warn(
                f"the {axle} wheel loses contact (contact force < 0) in "
                f"{int(lost[:, i].sum())} steps, first at t = {sim.time[k]:.4g} s"
            )
    iters = sim.response.iterations
    m = model.measurement
    say(f"model: {model.source} ({sim.vehicle.kind}, {sc.coupling} coupling)")
    say(f"steps: {sim.time.size} of dt = {sc.dt:g} s ({sc.n_steps * sc.dt:g} s)")
    say(f"max coupling iterations: {int(iters.max())} (mean {float(iters.mean()):.3g})")
    say(f"loss-of-contact steps: {int(lost.any(axis=1).sum())}")
    say(f"bridge midspan min: {1e3 * float(sim.midspan_displacement.min()):.4g} mm")
    say(
        f"noise: {m.noise_kind} {m.noise_percent:g} % "
        f"(A = {ds.attrs['noise_amplitude']:.3g} m/s^2, seed {m.seed})"
    )
    if "output_rate" in ds.attrs:  # a sensor in physical units (docs/sensors.md)
        say(
            f"sensor: {ds.attrs['output_rate']:g} Hz ({ds.sizes['time']} samples), density "
            f"{ds.attrs['noise_density']} m/s^2/sqrt(Hz), offset {ds.attrs['offset']} m/s^2, "
            f"drift {ds.attrs['drift']} m/s^2/sqrt(s), LSB {ds.attrs['quantisation']:g} m/s^2"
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
    arg("--speeds", metavar="V0:V1|random:V0:V1|V1,V2,...",
        help="speeds of the passes (m/s): V0:V1 spread uniformly, random:V0:V1 drawn "
        "uniformly (seeded by the campaign's root seed), or one per pass (default: the "
        "model's)"),
    arg("--campaign", type=Path, metavar="CAMPAIGN.toml",
        help="the passes from a campaign file ([[campaign.pass]] speed, set, seed)"),
    arg("--dx", type=float, metavar="M",
        help="with --passes or --campaign: sample every pass every M metres (dt = M / speed), "
        "so that all passes sample the road at the same positions (as distance-triggered "
        "logging does)"),
)  # fmt: skip
def _simulate(args: argparse.Namespace) -> int:
    """Simulate the crossing of MODEL and write the measured accelerations, the true
    responses and the model to DATA.nc (schema in the README). With --passes or --campaign,
    simulate a campaign of passes over one bridge and road, one dataset per pass."""
    if args.passes is not None or args.campaign is not None:
        return _simulate_campaign(args)
    if args.speeds is not None or args.dx is not None:
        from vbi_bayes.errors import ConfigError

        flag = f"--speeds {args.speeds}" if args.speeds is not None else f"--dx {args.dx:g}"
        raise ConfigError(f"{flag}: needs --passes N (or a --campaign file)")
    check_output(args.output, "dataset")
    model = model_from_args(args)
    check_cost(model, warn=False)  # refused before the simulator is imported (it warns itself)
    from vbi_bayes.io import write_dataset

    ds = _simulate_dataset(model)
    write_dataset(ds, args.output)
    say(f"wrote {args.output}")
    return 0


def _simulate_campaign(args: argparse.Namespace) -> int:
    """Plan and check every pass and output first, then simulate all, then write all."""
    from vbi_bayes.campaign import (
        campaign_attrs,
        output_paths,
        parse_speeds,
        plan_campaign,
        read_campaign,
        uniform_passes,
        write_all,
    )
    from vbi_bayes.errors import ConfigError

    if args.passes is not None and args.passes < 1:
        raise ConfigError(f"--passes {args.passes}: must be >= 1")
    seed = None
    model = model_from_args(args)
    if args.campaign is not None:
        if args.speeds is not None:
            raise ConfigError("--speeds and --campaign: give the speeds in one place")
        seed, specs = read_campaign(args.campaign)
        if args.passes is not None and args.passes != len(specs):
            raise ConfigError(f"--passes {args.passes}: {args.campaign} has {len(specs)} passes")
    else:
        root = model.measurement.seed  # --seed is the model's seed, the campaign's root
        speeds = None if args.speeds is None else parse_speeds(args.speeds, args.passes,
                                                               seed=root)  # fmt: skip
        specs = uniform_passes(args.passes, speeds)
    if seed is not None and args.seed is not None:
        raise ConfigError(f"--seed {args.seed}: {args.campaign} sets the campaign's seed itself")
    paths = output_paths(args.output, len(specs))
    for path in paths:
        check_output(path, "dataset")
    try:
        plan = plan_campaign(model, specs, seed, dx=args.dx)
    except ConfigError as exc:  # a pass of a campaign file: name the file
        if args.campaign is None or str(exc).startswith(str(args.campaign)):
            raise
        raise ConfigError(f"{args.campaign}: {exc}") from None
    datasets = []
    for p in plan:
        sc = p.model.scenario
        changes = "".join(f" --set {o}" for o in p.overrides)
        say(f"pass {p.index}/{len(plan)}: speed {sc.speed:g} m/s, duration {sc.duration:.4g} s,"
             f" dt {sc.dt:.4g} s, noise seed {p.noise_seed}{changes}")  # fmt: skip
        ds = _simulate_dataset(p.model)
        ds.attrs.update(campaign_attrs(p, len(plan)))
        datasets.append(ds)
    write_all(datasets, paths)
    for path in paths:
        say(f"wrote {path}")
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
    check_output(args.output, "figure", figure=True)
    preflight.input_file(args.data)
    from vbi_bayes.io import read_dataset
    from vbi_bayes.reporting.simulation_plots import plot_simulation

    plot_simulation(read_dataset(args.data), args.output)
    say(f"wrote {args.output}")
    return 0


DEMO_MODEL = "paper2021"
DEMO_NOISE_PERCENT = 0.01
#: The sampler's fewest steps (its default); a demo with fewer --steps runs exactly --steps.
DEMO_MIN_STEPS = 500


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
    arg(
        "--steps",
        type=int,
        default=3000,
        help="most sampler steps (default 3000; under 500 the sampler runs exactly that many)",
    ),
    arg("--walkers", type=int, default=16, help="walkers, >= 4 (default 16)"),
    arg("--no-progress", action="store_true", help="no progress bar"),
)
def _demo(args: argparse.Namespace) -> int:
    """Simulate the paper scenario (preset paper2021) with 0.01 % uniform noise, sample the
    posterior of EI and rhoA with the whitened likelihood, and write DIR/data.nc,
    DIR/simulation.png, DIR/posterior.nc and the report DIR/report/index.html."""
    from vbi_bayes.config import load_model
    from vbi_bayes.io import atomic_path, check_output_folder, write_dataset
    from vbi_bayes.reporting.posterior_report import check_report_folder, write_report
    from vbi_bayes.reporting.simulation_plots import plot_simulation

    out: Path = args.output
    check_output_folder(out, "demo folder")
    model = load_model(DEMO_MODEL, [f"measurement.noise_percent={DEMO_NOISE_PERCENT!r}"])
    data, figure, posterior = out / "data.nc", out / "simulation.png", out / "posterior.nc"
    sample_args = command_parser("sample").parse_args(
        [str(data), "-o", str(posterior), "--free", "EI,rhoA",
         "--walkers", str(args.walkers), "--steps", str(args.steps),
         "--min-steps", str(max(1, min(args.steps, DEMO_MIN_STEPS))),
         "--prior", "EI=uniform:0.5:1.5", "--prior", "rhoA=uniform:0.5:1.5"]
        + (["--no-progress"] if args.no_progress else [])
    )  # fmt: skip
    # Everything is checked before the first file is written.
    plan = sampling_plan(sample_args, model)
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
    say(f"wrote {data} (dataset)")
    say(f"wrote {figure} (simulation figure)")
    run_plan(plan, ds, model, posterior, str(data))
    index = write_report(posterior, out / "report")
    say(f"wrote {index} (report)")
    return 0
