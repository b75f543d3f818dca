"""Campaigns of 1 to 200 passes at an accelerometer's noise (issue 20): the cost of the
multi-pass log-likelihood and of a converged posterior against the number of passes, and how
the posterior sd of EI falls with them (with and without the cross-pass road term).

The campaign: the paper scenario (`paper2021`), `--passes-max` passes (default 200) at speeds
drawn uniformly in 8..14 m/s (`campaign.parse_speeds("random:8:14")`, seeded by `--seed`),
every pass its own noise seed (spawned from `--seed`), one road, one lane. The noise is
Gaussian, white, with the sd of a sensor of noise density `--density` (default ADXL355's
22.5 ug/sqrt(Hz) = 2.2e-4 m/s^2/sqrt(Hz); at the 1 ms step sd = density x sqrt(500) =
4.9e-3 m/s^2), given to the simulator as the equivalent noise level of each pass
(`simulation.noise_percent_for_density`, 0.6-0.8 % Gaussian here) until the model file takes
the density itself. The smaller campaigns are the first N passes of the largest one.

For each N of `--passes` (default 1 10 50 100 200), EI and rhoA free (uniform 0.5..1.5),
whitened likelihood, each pass's sigma marginalised:

* the time per evaluation: `MultiPassLikelihood` on batches of `--sets` sets (emcee's half
  ensemble), median of `--repeat` calls: CPU time on one thread (the cost, which a loaded
  machine leaves alone), wall time on one thread (the passes one after the other, as before
  issue 20) and on every core (the passes side by side); per set and per set and pass;
  the resident memory after the N passes' likelihoods are built;
* the posterior sd of EI and rhoA from the Laplace fit of the log posterior at its maximum
  (`laplace.laplace_fit`: Newton steps, the Hessian along its principal axes; a few hundred
  evaluations), and with `--cross-pass N ...` the same with the cross-pass road term for
  those N (its filter's set-up time and its evaluations' cost printed);
* with `--sample N ...` the posterior to convergence for those N: `vbi_bayes.sample` with
  its defaults (sampler auto), wall and CPU time end to end (MAP fit, scan, sampler), the
  sampler it chose, its verdict, evaluations, EI and rhoA mean and sd. For the other N the
  time is estimated as (the largest sampled N's evaluations) x (that N's time per
  evaluation), labelled as an estimate.

`--plot FIG.png` draws the posterior sd of EI against N (log-log) beside the 1/sqrt(N) line
through the largest N's point. `--cache DIR` keeps the simulated passes (pass_001.nc ...) for
reruns. Prints a table; the last line is one JSON object (`--json FILE` writes it too).

    python benchmarks/bench_campaign.py --sample 1 10 --cross-pass 2 5 10 \\
        --cache /tmp/campaign200 --json docs/campaign/bench_campaign.json \\
        --plot docs/figures/campaign_sd_EI.png
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

from vbi_bayes.campaign import parse_speeds, plan_campaign, uniform_passes
from vbi_bayes.config import load_model
from vbi_bayes.simulation import (
    ADXL355_NOISE_DENSITY,
    noise_amplitude,
    noise_percent_for_density,
    simulate,
)
from vbi_bayes.threads import threads, using_threads

FREE = ["EI", "rhoA"]


def rss_mb() -> float:
    """The resident memory of this process now (MB)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def campaign(n: int, density: float, seed: int, cache: Path | None) -> list:
    """n passes of the paper scenario at random speeds in 8..14 m/s, each with Gaussian
    noise of the sd the density gives at its dt (its own clean peak sets its percent)."""
    from vbi_bayes.io import read_dataset, write_dataset

    model = load_model("paper2021")
    plan = plan_campaign(model, uniform_passes(n, parse_speeds("random:8:14", n, seed=seed)),
                         seed=seed)  # fmt: skip
    out = []
    for p in plan:
        path = None if cache is None else cache / f"pass_{p.index:03d}.nc"
        if path is not None and path.exists():
            out.append(read_dataset(path))
            continue
        sim = simulate(p.model, warn=False)
        peak = noise_amplitude(sim.acceleration_clean, sim.vehicle, 100.0)
        percent = noise_percent_for_density(density, p.model.scenario.dt, peak, "gaussian")
        m = dataclasses.replace(p.model.measurement, noise_percent=percent,
                                noise_kind="gaussian")  # fmt: skip
        ds = dataclasses.replace(sim, model=dataclasses.replace(p.model, measurement=m))
        ds = ds.to_dataset()
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_dataset(ds, path)
        out.append(ds)
    return out


def median_time(fn, repeat: int, clock=time.perf_counter) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return statistics.median(times)


def posterior(data: list, cross_pass: bool) -> dict:
    import vbi_bayes as vb

    t0, c0 = time.perf_counter(), time.process_time()
    tree = vb.sample(data, free=FREE, cross_pass=cross_pass, progress=False, seed=0)
    row = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
           "sampler": str(tree.attrs.get("auto_choice", tree.attrs["sampler"])),
           "converged": int(tree.attrs.get("converged", 0)),
           "evaluations": int(tree.attrs.get("evaluations", 0))}  # fmt: skip
    weights = None
    if "weights" in tree.posterior:  # not in the built-in samplers' equal-weight draws
        weights = np.asarray(tree.posterior["weights"]).ravel()
    for name in FREE:
        x = np.asarray(tree.posterior[name]).ravel()
        mean = float(np.average(x, weights=weights))
        sd = float(np.sqrt(np.average((x - mean) ** 2, weights=weights)))
        row[f"{name}_mean"], row[f"{name}_sd"] = mean, sd
    return row


def laplace_sd(lik) -> dict:
    """EI and rhoA mean and sd of the Laplace fit of the log posterior (flat priors on
    0.5..1.5), and its cost."""
    from vbi_bayes.samplers.laplace import laplace_fit

    calls = [0]
    box = (np.full(2, 0.5), np.full(2, 1.5))

    def log_post(theta):
        theta = np.atleast_2d(theta)
        calls[0] += theta.shape[0]
        inside = np.all((theta >= 0.5) & (theta <= 1.5), axis=1)
        out = np.full(theta.shape[0], -np.inf)
        if inside.any():
            out[inside] = lik(theta[inside])
        return out

    t0, c0 = time.perf_counter(), time.process_time()
    fit = laplace_fit(log_post, np.ones(2), box)
    row = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
           "evaluations": calls[0]}  # fmt: skip
    if fit is None:
        return {**row, "failed": True}
    sd = np.sqrt(np.diag(fit.covariance))
    for i, name in enumerate(FREE):
        row[f"{name}_mean"], row[f"{name}_sd"] = float(fit.location[i]), float(sd[i])
    return row


def plot(rows: list[dict], path: Path, density: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.2))
    base = [r for r in rows if "laplace" in r and "EI_sd" in r["laplace"]]
    n = np.array([r["passes"] for r in base], float)
    sd = np.array([r["laplace"]["EI_sd"] for r in base])
    ax.loglog(n, sd, "o-", label="posterior sd of EI (Laplace), passes' sum")
    sampled = [r for r in rows if "posterior" in r]
    if sampled:
        ax.loglog([r["passes"] for r in sampled], [r["posterior"]["EI_sd"] for r in sampled],
                  "x", ms=9, color="C3", label="posterior sd of EI (sampled, auto)")  # fmt: skip
    cross = [r for r in rows if "laplace_cross_pass" in r and "EI_sd" in r["laplace_cross_pass"]]
    if cross:
        ax.loglog([r["passes"] for r in cross],
                  [r["laplace_cross_pass"]["EI_sd"] for r in cross], "s--",
                  label="with the cross-pass term (Laplace)")  # fmt: skip
    grid = np.geomspace(1, n.max(), 50)
    ax.loglog(grid, sd[-1] * np.sqrt(n[-1] / grid), "k:", label=r"$\propto 1/\sqrt{N}$")
    ax.axhline(1 / np.sqrt(12), color="0.6", lw=0.8)  # the prior's sd (uniform 0.5..1.5)
    ax.text(1.05, 1 / np.sqrt(12) * 1.07, "prior sd", color="0.4", fontsize=8)
    ax.set_xlabel("passes N (8-14 m/s)")
    ax.set_ylabel("posterior sd of EI (multiplier)")
    ax.set_title(f"paper scenario, noise density {density:.3g} m/s$^2$/$\\sqrt{{Hz}}$",
                 fontsize=9)  # fmt: skip
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def extras(row: dict, n: int, data: list, args, theta: np.ndarray, problems, lik) -> None:
    """The cross-pass Laplace fit and the sampled posterior of the first n passes, as asked."""
    from vbi_bayes.likelihood.multipass import MultiPassLikelihood

    if n in args.cross_pass and n > 1:
        from vbi_bayes.likelihood.base import white_noise_sd
        from vbi_bayes.likelihood.cross_pass import CrossPassTerm

        t0 = time.perf_counter()
        term = CrossPassTerm(problems, [white_noise_sd(p) for p in lik.passes])
        row["cross_pass_setup_s"] = time.perf_counter() - t0
        joint = MultiPassLikelihood(lik.passes, cross_pass=term)
        row["cross_pass_s"] = median_time(lambda: joint(theta), 1)  # noqa: B023
        row["laplace_cross_pass"] = r = laplace_sd(joint)
        print(f"      with the cross-pass term: set-up {row['cross_pass_setup_s']:.1f} s, "
              f"per set {row['cross_pass_s'] / args.sets * 1e3:.2f} ms; Laplace EI "
              f"{r.get('EI_mean', np.nan):.4f} +- {r.get('EI_sd', np.nan):.4f}, rhoA "
              f"{r.get('rhoA_mean', np.nan):.4f} +- {r.get('rhoA_sd', np.nan):.4f} "
              f"({r['wall_s']:.0f} s)", flush=True)  # fmt: skip
    if n in args.sample:
        row["posterior"] = r = posterior(data[:n], False)
        print(f"      posterior: {r['wall_s']:6.0f} s wall, {r['cpu_s']:6.0f} s CPU, "
              f"{r['sampler']}, converged {r['converged']}, {r['evaluations']} "
              f"evaluations; EI {r['EI_mean']:.4f} +- {r['EI_sd']:.4f}, rhoA "
              f"{r['rhoA_mean']:.4f} +- {r['rhoA_sd']:.4f}", flush=True)  # fmt: skip


def finish(rows: list[dict], args, speeds: list[float], partial: bool) -> str:
    """The JSON of the rows so far (written to --json) and the figure (--plot)."""
    rows = sorted(rows, key=lambda r: r["passes"])
    result = {"bench_campaign": {"density": args.density, "seed": args.seed, "sets": args.sets,
                                 "threads": threads(), "speeds": speeds, "partial": partial,
                                 "rows": rows}}  # fmt: skip
    if args.plot is not None and any("EI_sd" in r.get("laplace", {}) for r in rows):
        plot(rows, args.plot, args.density)
    text = json.dumps(result)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--passes", type=int, nargs="+", default=[1, 10, 50, 100, 200])
    parser.add_argument("--density", type=float, default=ADXL355_NOISE_DENSITY)
    parser.add_argument("--seed", type=int, default=20)
    parser.add_argument("--sets", type=int, default=32)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument(
        "--sample",
        type=int,
        nargs="*",
        default=[],
        help="the passes counts to sample to convergence",
    )
    parser.add_argument(
        "--cross-pass",
        type=int,
        nargs="*",
        default=[],
        help="the passes counts to sample with the cross-pass term too",
    )
    parser.add_argument("--cache", type=Path)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--plot", type=Path)
    args = parser.parse_args()
    from vbi_bayes.likelihood.multipass import MultiPassLikelihood, problems_from_datasets

    t0 = time.perf_counter()
    most = max([*args.passes, *args.cross_pass, *args.sample])
    data = campaign(most, args.density, args.seed, args.cache)
    setup = time.perf_counter() - t0
    speeds = [float(d.attrs["speed"]) for d in data]
    print(f"{most} passes simulated or read in {setup:.0f} s (speeds {min(speeds):.2f}.."
          f"{max(speeds):.2f} m/s, noise {min(d.attrs['noise_percent'] for d in data):.3f}.."
          f"{max(d.attrs['noise_percent'] for d in data):.3f} % Gaussian), {threads()} threads, "
          f"load {os.getloadavg()[0]:.2f}")  # fmt: skip
    theta = np.random.default_rng(0).uniform(0.99, 1.01, (args.sets, len(FREE)))
    # Every N's cost and Laplace fit first, then the extras (the cross-pass term, sampled
    # posteriors), the JSON and figure rewritten after each, so that a run stopped early
    # keeps what it measured.
    every = sorted(set(args.passes) | set(args.cross_pass) | set(args.sample))
    steps = [(False, n) for n in every]
    steps += [(True, n) for n in every if n in args.cross_pass or n in args.sample]
    by_n: dict[int, dict] = {}
    for extra, n in steps:
        row: dict = by_n.setdefault(n, {"passes": n})
        problems = problems_from_datasets(data[:n], FREE)
        if extra:
            lik = MultiPassLikelihood.from_problems(problems)
            extras(row, n, data, args, theta, problems, lik)
            finish(list(by_n.values()), args, speeds, partial=True)
            continue
        t0 = time.perf_counter()
        lik = MultiPassLikelihood.from_problems(problems)
        row["build_s"] = time.perf_counter() - t0
        row["rss_mb"] = rss_mb()
        with using_threads(1):
            row["one_thread_s"] = median_time(lambda: lik(theta), args.repeat)  # noqa: B023
            # CPU time on one thread: the cost itself, what a loaded machine leaves alone
            row["one_thread_cpu_s"] = median_time(lambda: lik(theta), args.repeat,  # noqa: B023
                                                  clock=time.process_time)  # fmt: skip
        row["threads_s"] = median_time(lambda: lik(theta), args.repeat)  # noqa: B023
        per = row["threads_s"] / args.sets
        cpu = row["one_thread_cpu_s"] / args.sets
        row["laplace"] = r = laplace_sd(lik)
        print(f"{n:4d} passes: build {row['build_s']:6.1f} s, RSS {row['rss_mb']:6.0f} MB; "
              f"CPU per set {cpu * 1e3:7.3f} ms ({cpu / n * 1e6:5.1f} us per pass); wall per "
              f"set {per * 1e3:7.3f} ms, one thread "
              f"{row['one_thread_s'] / args.sets * 1e3:7.3f} ms "
              f"(x{row['one_thread_s'] / row['threads_s']:.2f}); Laplace EI "
              f"{r.get('EI_mean', np.nan):.4f} +- {r.get('EI_sd', np.nan):.4f}, rhoA "
              f"{r.get('rhoA_mean', np.nan):.4f} +- {r.get('rhoA_sd', np.nan):.4f} "
              f"({r['evaluations']} evaluations, {r['wall_s']:.1f} s), load "
              f"{os.getloadavg()[0]:.1f}", flush=True)  # fmt: skip
        finish(list(by_n.values()), args, speeds, partial=True)
    rows = [by_n[n] for n in sorted(by_n)]
    sampled = [r for r in rows if "posterior" in r]
    if sampled:  # the others' time to a posterior, estimated from the largest sampled N's
        ref = sampled[-1]["posterior"]
        for r in rows:
            if "posterior" not in r:
                r["posterior_estimate_s"] = ref["evaluations"] * r["threads_s"] / args.sets
                print(f"{r['passes']:4d} passes: estimated sampler time "
                      f"{r['posterior_estimate_s']:.0f} s ({ref['evaluations']} evaluations "
                      f"x its time per evaluation; prelude not included)")  # fmt: skip
    print(finish(rows, args, speeds, partial=False))


if __name__ == "__main__":
    main()
