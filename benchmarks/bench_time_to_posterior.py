"""Time to a trustworthy posterior (issue 22): today's default, the new default and plain
emcee on the same likelihood, side by side, in one process tree.

Cases (0.01 % uniform noise, whitened likelihood, sigma marginalised):

* ``2``: the paper scenario, EI and rhoA free (uniform 0.5..1.5);
* ``7``: the paper scenario, EI_1..EI_6 and rhoA free;
* ``damage``: 5 passes (8..14 m/s) over the 16-element paper bridge with 20 % of EI lost
  over 6.5..8.5 m, EI_1..EI_16 free with the damage prior ``damage:0.1:0.01:0.5:1.2``
  (`benchmarks/verify_damage.py`'s headline case).

Configurations, each run in a child process of this one (its wall and CPU time are the
child's, end to end: imports, reading the data, the MAP fit and scan, sampling, writing the
posterior file):

* ``today``: the defaults before issue 22, pinned: the scan-informed emcee (sampler ``mcmc``,
  what auto was) with the tau stop rule (``stop = "tau"``: 50 tau, tau settled, checks every
  100 steps, min_steps 500) on one thread (``threads = 1``). The rest of the code is today's
  (its MAP fit and likelihood scan included, which climb fewer starts than before);
* ``new``: the new defaults (sampler auto, the precision stop rule, every core);
* ``emcee``: plain emcee on the same log posterior: 32 walkers in a ball around the same MAP,
  its default stretch move, run by the emcee documentation's recipe (checks every 100 steps,
  stop once the chain is longer than 50 tau and tau changed by less than 1 %), 2 tau burnt;
* ``grid`` (case 2 only): the exact grid posterior, the reference of the quantiles.

Printed per run: wall and CPU time (and their ratio; "sampling": CPU / wall while the MAP
fit, the scan and the sampler run, without the imports and the data), likelihood evaluations
(all of them: MAP fit, scan and sampler), the smallest bulk ESS (the importance sampler's ESS;
"exact" for the grid) and ESS per second of wall time, the sampler that ran, the verdict, and
for case 2 the largest difference of the 5/50/95 % quantiles from the exact grid's in
posterior sds and in Monte Carlo errors. Then the goals. The machine's load average is
printed with every run (timings on a shared machine are noisy). Last line: JSON of everything.

    python benchmarks/bench_time_to_posterior.py            # every case (the damage case's
                                                            # 'today' and 'emcee': many minutes)
    python benchmarks/bench_time_to_posterior.py --quick    # cases 2 and 7, emcee capped
    python benchmarks/bench_time_to_posterior.py --cases 2 --configs new,today
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

CASES = ("2", "7", "damage")
CONFIGS = ("today", "new", "emcee")
FREE = {
    "2": ("EI", "rhoA"),
    "7": ("EI_1", "EI_2", "EI_3", "EI_4", "EI_5", "EI_6", "rhoA"),
    "damage": tuple(f"EI_{j}" for j in range(1, 17)),
}
DAMAGE_PRIOR = "damage:0.1:0.01:0.5:1.2"
#: The goals of issue 22 on 2 cores: wall seconds end to end, and evaluations (case 2).
GOALS = {"2": 10.0, "7": 30.0, "damage": 180.0}
GOAL_EVALUATIONS_2 = 20_000
QUANTILES = (0.05, 0.5, 0.95)


# ----------------------------------------------------------------------------- children


def _prepare(folder: Path) -> None:
    """Write the cases' data files and models into `folder` (child process)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from verify_damage import bridge_models, campaign

    from vbi_bayes.config import load_model, model_to_toml
    from vbi_bayes.io import write_dataset
    from vbi_bayes.simulation import simulate

    model = load_model("paper2021")
    noisy = dataclasses.replace(model.measurement, noise_percent=0.01)
    write_dataset(simulate(model, warn=False).to_dataset(noisy), folder / "paper.nc")
    (folder / "paper.toml").write_text(model_to_toml(model), encoding="utf-8")
    truth, nominal = bridge_models(16)
    for k, ds in enumerate(campaign(truth, 5, [0.01], seed=5)[0.01], 1):
        write_dataset(ds, folder / f"damage_{k}.nc")
    (folder / "damage.toml").write_text(model_to_toml(nominal), encoding="utf-8")


class _Counted:
    """The likelihood, counting the parameter sets it evaluates (on any thread)."""

    def __init__(self, likelihood) -> None:
        self.likelihood = likelihood
        self.n = 0
        self._lock = threading.Lock()

    def __call__(self, theta):
        import numpy as np

        with self._lock:
            self.n += int(np.atleast_2d(theta).shape[0])
        return self.likelihood(theta)

    def __getattr__(self, name):
        if name == "likelihood":
            raise AttributeError(name)
        return getattr(self.likelihood, name)


def _posterior(case: str, folder: Path, sampler: str | None):
    from vbi_bayes.config import load_model
    from vbi_bayes.io import read_dataset
    from vbi_bayes.posterior.build import build_posterior
    from vbi_bayes.posterior.settings import InferenceSettings

    free = FREE[case]
    chosen = {"sampler": sampler} if sampler else {}
    if case == "damage":
        files = sorted(folder.glob("damage_*.nc"))
        model = load_model(str(folder / "damage.toml"))
        data = [read_dataset(f) for f in files]
        priors = {n: DAMAGE_PRIOR for n in free}
        st = InferenceSettings(free=free, priors=priors, **chosen)
        post = build_posterior(data, [model] * len(data), st, source=[str(f) for f in files])
    else:
        model = load_model(str(folder / "paper.toml"))
        data = read_dataset(folder / "paper.nc")
        priors = {n: "uniform:0.5:1.5" for n in free}
        st = InferenceSettings(free=free, priors=priors, **chosen)
        post = build_posterior(data, model, st, source=str(folder / "paper.nc"))
    return post, model, st


def _summary(tree, names) -> dict:
    import numpy as np

    from vbi_bayes.posterior.diagnostics import summarize

    x = np.stack([tree["posterior"][n].values.ravel() for n in names], -1)
    out = {"quantiles": {n: np.quantile(x[:, i], QUANTILES).tolist() for i, n in enumerate(names)},
           "sd": {n: float(x[:, i].std()) for i, n in enumerate(names)}}  # fmt: skip
    a = tree.attrs
    sampler = str(a["sampler"])
    if sampler == "grid":
        out["ess"] = None
    elif sampler == "importance":
        out["ess"] = float(a["importance_ess"])
        errors = json.loads(a["precision"])["quantile_mcse_sd"]
        out["quantile_mcse_sd"] = {n: errors[n] for n in names}
    else:
        s = summarize(tree)
        out["ess"] = float(s["ess_bulk"].min())
        out["quantile_mcse_sd"] = _mcmc_quantile_errors(tree, names)
    return out


def _mcmc_quantile_errors(tree, names) -> dict:
    """The larger 5/95 % quantile MC error over the sd, per parameter (ensembles pooled as
    the stop rule pools them)."""
    import arviz_stats as azs

    from vbi_bayes.samplers.convergence import pooled_chains

    k = int(tree.attrs["n_ensembles"])
    out = {}
    for n in names:
        v = tree["posterior"][n].values
        along = pooled_chains(v, k, v.shape[0] // k, interleave=False)
        err = max(float(azs.mcse(along, method="quantile", prob=p)) for p in (0.05, 0.95))
        out[n] = err / float(v.std())
    return out


def _child(case: str, config: str, folder: Path, quick: bool) -> dict:
    """One configuration on one case, as `sample` runs it; returns its figures."""
    t0 = time.perf_counter()
    from vbi_bayes.posterior.files import save_posterior
    from vbi_bayes.posterior.run import sample_posterior
    from vbi_bayes.posterior.settings import sampler_settings

    if config == "emcee":
        return _plain_emcee(case, folder, quick, t0)
    if config == "threads":
        return _threads(case, folder)
    sampler = {"today": "mcmc", "grid": "grid"}.get(config)
    post, model, st = _posterior(case, folder, sampler)
    counted = _Counted(post.likelihood)
    post.likelihood = counted
    pinned = {"today": dict(stop="tau", min_steps=500, check_interval=100, threads=1)}
    run = sampler_settings(st, progress=False, **pinned.get(config, {}))
    cpu, wall = time.process_time(), time.perf_counter()
    tree = sample_posterior(post, run, model=model)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    save_posterior(tree, folder / f"posterior_{case}_{config}.nc")
    a = tree.attrs
    return {
        "wall_in_child_s": time.perf_counter() - t0,
        "sampling_wall_s": wall,
        "sampling_cpu_s": cpu,
        "evaluations": counted.n,
        "sampler_evaluations": int(a["evaluations"]),
        "sampler": str(a["sampler"]),
        "auto_choice": a.get("auto_choice"),
        "auto_reason": a.get("auto_reason"),
        "stopped_by": a.get("stopped_by"),
        "converged": int(a["converged"]),
        "steps": json.loads(a["steps"])[0] if "steps" in a else None,
        **_summary(tree, post.names),
    }


def _threads(case: str, folder: Path) -> dict:
    """The scan-informed emcee for a fixed 300 steps on 1 thread and on every core: the
    sampler's CPU / wall on each, and whether the draws are the same bit for bit."""
    import numpy as np

    from vbi_bayes.posterior.run import prelude as _prelude
    from vbi_bayes.samplers import SAMPLERS
    from vbi_bayes.samplers.base import Target
    from vbi_bayes.samplers.emcee.sampler import SamplerSettings
    from vbi_bayes.threads import available_cores, threaded

    post, _, _ = _posterior(case, folder, None)
    scan = _prelude(post, 0, None, False, None)
    mcmc = SAMPLERS["mcmc"]
    out, draws = {}, []
    for n in (1, available_cores()):
        s = SamplerSettings(max_steps=300, min_steps=300, stop="tau", progress=False, threads=n)
        s, start = mcmc.prepare(s, scan, post.priors, "fit", 0)
        target = Target(threaded(post.likelihood), post.priors)
        cpu, wall = time.process_time(), time.perf_counter()
        result = mcmc.run(target, s, seed=0, progress=False, start=start)
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
        out[f"threads_{n}"] = {"wall_s": wall, "cpu_s": cpu, "cpu_over_wall": cpu / wall,
                               "evaluations": result.evaluations}  # fmt: skip
        draws.append(result.draws)
    return {"threads": out, "identical": bool(np.array_equal(draws[0], draws[-1]))}


def _plain_emcee(case: str, folder: Path, quick: bool, t0: float) -> dict:
    """emcee's documented recipe on the package's log posterior, from the same MAP."""
    import arviz_stats as azs
    import emcee
    import numpy as np

    post, _, _ = _posterior(case, folder, None)
    counted = _Counted(post.likelihood)
    post.likelihood = counted
    cpu, wall = time.process_time(), time.perf_counter()
    center = post.fit(seed=0)
    nwalkers, d = 32, center.size
    rng = np.random.default_rng(0)
    start = center * (1 + 1e-3 * rng.standard_normal((nwalkers, d)))
    sampler = emcee.EnsembleSampler(nwalkers, d, post.log_posterior, vectorize=True)
    sampler.random_state = np.random.RandomState(0).get_state()
    max_steps = 3000 if quick else 20_000
    old_tau, state, converged = np.inf, start, False
    while sampler.iteration < max_steps:
        state = sampler.run_mcmc(state, 100, progress=False)
        tau = sampler.get_autocorr_time(tol=0)
        converged = bool(np.all(tau * 50 < sampler.iteration)
                         and np.all(np.abs(old_tau - tau) / tau < 0.01))  # fmt: skip
        if converged:
            break
        old_tau = tau
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    burn = int(math.ceil(2 * np.nanmax(tau)))
    chain = sampler.get_chain(discard=burn)  # (step, walker, d)
    names = post.names
    x = chain.reshape(-1, d)
    ess = min(float(azs.ess(chain[:, :, i].T, method="bulk")) for i in range(d))
    return {
        "wall_in_child_s": time.perf_counter() - t0,
        "sampling_wall_s": wall,
        "sampling_cpu_s": cpu,
        "evaluations": counted.n,
        "sampler": "plain emcee (stretch)",
        "converged": int(converged),
        "steps": int(sampler.iteration),
        "stopped_by": "50 tau, tau settled (1 %)" if converged else f"max steps {max_steps}",
        "quantiles": {n: np.quantile(x[:, i], QUANTILES).tolist() for i, n in enumerate(names)},
        "sd": {n: float(x[:, i].std()) for i, n in enumerate(names)},
        "ess": ess,
    }


# ----------------------------------------------------------------------------- parent


def _run_child(args: list[str]) -> tuple[dict, float, float]:
    """(the child's JSON, wall s, CPU s of the child)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if done.returncode != 0:
        raise SystemExit(f"child {args} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1]), wall, cpu


def _agreement(run: dict, grid: dict) -> dict:
    """Largest |q - q_grid| over the 5/50/95 % quantiles and parameters, in grid sds and in
    the run's quantile MC errors (where it reports them)."""
    worst_sd, worst_mcse = 0.0, 0.0
    for n, qs in grid["quantiles"].items():
        sd = grid["sd"][n]
        for j, (a, b) in enumerate(zip(run["quantiles"][n], qs, strict=True)):
            worst_sd = max(worst_sd, abs(a - b) / sd)
            err = (run.get("quantile_mcse_sd") or {}).get(n)
            if err and j != 1:
                worst_mcse = max(worst_mcse, abs(a - b) / (err * run["sd"][n]))
    return {"max_dq_sd": worst_sd, "max_dq_mcse": worst_mcse or None}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help="cases 2 and 7 only, plain emcee capped at 3000 steps")  # fmt: skip
    parser.add_argument("--cases", help=f"comma-separated, of {', '.join(CASES)}")
    parser.add_argument("--configs", help=f"comma-separated, of {', '.join(CONFIGS)}")
    parser.add_argument("--keep", metavar="DIR", type=Path,
                        help="write the data and the posterior files there (default: a "
                        "temporary folder, removed)")  # fmt: skip
    parser.add_argument("--child", nargs=3, metavar=("CASE", "CONFIG", "FOLDER"),
                        help=argparse.SUPPRESS)  # fmt: skip
    parser.add_argument("--prepare", metavar="FOLDER", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.prepare:
        _prepare(Path(args.prepare))
        print("{}")
        return
    if args.child:
        case, config, folder = args.child
        print(json.dumps(_child(case, config, Path(folder), args.quick)))
        return
    cases = args.cases.split(",") if args.cases else (["2", "7"] if args.quick else list(CASES))
    configs = args.configs.split(",") if args.configs else list(CONFIGS)
    cores = len(os.sched_getaffinity(0))
    print(f"{cores} cores; load average {os.getloadavg()[0]:.2f} at the start")
    results: dict = {"cores": cores, "quick": args.quick, "runs": []}
    with tempfile.TemporaryDirectory(prefix="bench-ttp-") as tmp:
        if args.keep is not None:
            args.keep.mkdir(parents=True, exist_ok=True)
            tmp = str(args.keep)
        folder = Path(tmp)
        _, prep_wall, _ = _run_child(["--prepare", tmp])
        print(f"data prepared in {prep_wall:.1f} s (not timed below)")
        grid = None
        if "2" in cases:
            grid, wall, cpu = _run_child(["--child", "2", "grid", tmp])
            print(f"exact grid, case 2: {wall:.1f} s wall, {grid['evaluations']:,} evaluations")
        header = (
            f"{'case':>6} {'config':>6} {'wall s':>7} {'CPU s':>7} {'CPU/wall':>8} "
            f"{'sampling':>8} {'evaluations':>11} {'ESS':>7} {'ESS/s':>7} {'load':>5}  "
            "sampler, verdict"
        )
        print(header)
        for case in cases:
            for config in configs:
                extra = ["--quick"] if args.quick else []
                load0 = os.getloadavg()[0]
                run, wall, cpu = _run_child(["--child", case, config, tmp, *extra])
                load = max(load0, os.getloadavg()[0])
                run.update(case=case, config=config, wall_s=wall, cpu_s=cpu, load=load)
                if grid is not None and case == "2":
                    run["vs_grid"] = _agreement(run, grid)
                results["runs"].append(run)
                ess = run.get("ess")
                ess_text = "exact" if ess is None else f"{ess:7.0f}"
                rate = "-" if ess is None else f"{ess / wall:7.0f}"
                verdict = f"{run['sampler']}, converged {run['converged']}"
                if "vs_grid" in run:
                    v = run["vs_grid"]
                    verdict += f", quantiles vs grid: {v['max_dq_sd']:.3f} sd"
                    if v["max_dq_mcse"]:
                        verdict += f" ({v['max_dq_mcse']:.1f} MC errors)"
                ratio = run["sampling_cpu_s"] / run["sampling_wall_s"]
                print(f"{case:>6} {config:>6} {wall:7.1f} {cpu:7.1f} {cpu / wall:8.2f} "
                      f"{ratio:8.2f} {run['evaluations']:11,} {ess_text:>7} {rate:>7} "
                      f"{load:5.2f}  {verdict}", flush=True)  # fmt: skip
        if "7" in cases:
            load0 = os.getloadavg()[0]
            run, _, _ = _run_child(["--child", "7", "threads", str(folder)])
            results["threads"] = run
            print(f"threads, case 7, the scan-informed emcee, 300 steps (load {load0:.2f}):")
            for key, r in run["threads"].items():
                print(
                    f"  {key}: {r['wall_s']:.2f} s wall, CPU / wall {r['cpu_over_wall']:.2f}, "
                    f"{r['evaluations']:,} evaluations"
                )
            one, many = run["threads"]["threads_1"], list(run["threads"].values())[-1]
            speedup = one["wall_s"] / many["wall_s"]
            print(f"  speed-up {speedup:.2f}; draws identical: {run['identical']}")
    print("goals (2 cores):")
    for run in results["runs"]:
        if run["config"] != "new":
            continue
        goal = GOALS[run["case"]]
        line = f"  case {run['case']}: {run['wall_s']:.1f} s wall (goal < {goal:g} s)"
        if run["case"] == "2":
            line += (f", {run['evaluations']:,} evaluations to a converged posterior "
                     f"(goal <= {GOAL_EVALUATIONS_2:,})")  # fmt: skip
        print(line + f": {'met' if run['wall_s'] < goal else 'NOT met'}")
    print(json.dumps(results))


if __name__ == "__main__":
    main()
