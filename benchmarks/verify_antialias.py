"""Noise before the anti-aliasing filter (docs/sensors.md, "The anti-aliasing filter"): the
posterior of (EI, rhoA) from records whose density's noise entered before the filter, under
the noise model that knows the filter ("sensor_filtered") and the white one ("sensor").

paper2021 without the engine's harmonic (the inverse map's own error on a 200 Hz record with
it is 100 times the signal of EI x 1.01; docs/sensors.md), simulated at --dt, recorded at each
of --rates Hz with ``noise_stage = "before_filter"``: Gaussian noise of density --density
(default 2.2e-5 m/s^2/sqrt(Hz), an ADXL355's 2.2e-4 x 0.1), offsets [2, -1, 3, -2]e-3 m/s^2,
a drift of 2e-5 m/s^2/sqrt(s); --duration 6 s (both axles off the bridge at 5.5 s; the
filter-aware model costs 25 times "sensor" per evaluation, `bench_antialias.py`); road and
noise seeds 100 + i and i. Exact grid posteriors by `vb.sample(..., sampler="grid")`
(default priors) under both models on the same record: posterior mean, sd, 90 % interval,
z = (mean - 1) / sd. The noise hyper-parameters are the API's plug-in (--plugin search: the
maximum-likelihood search, 600 single-set evaluations, minutes per record for
"sensor_filtered" on a shared machine) or held at the record's own values (--plugin truth:
sigma = D sqrt(rate / 2), walk = drift x sqrt(dt), the same for both models, the search
skipped by replacing `noise_hyper.estimate_noise`; the filter, the grid and the priors are
the API's). The last line is one JSON object (--out writes it too, and after every record);
--table FILE ... prints docs/sensors.md's table of result files. The inverse map's own bias
on these records: --density 2.2e-6 --models sensor (10 times less noise).

    python benchmarks/verify_antialias.py --seeds 5 --rates 200,500 --plugin truth \
        --out docs/sensors/verify_antialias_truth.json
    python benchmarks/verify_antialias.py --seeds 5 --rates 200 \
        --out docs/sensors/verify_antialias_200.json
    python benchmarks/verify_antialias.py --seeds 5 --rates 500 \
        --out docs/sensors/verify_antialias_500.json
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import numpy as np

import vbi_bayes as vb
import vbi_bayes.likelihood.noise_hyper as noise_hyper
from vbi_bayes.outputs import atomic_path
from vbi_bayes.simulation import simulate

OFFSET = "[2e-3, -1e-3, 3e-3, -2e-3]"
DRIFT = 2e-5  # m/s^2/sqrt(s)
MODELS = ("sensor_filtered", "sensor")


def interval(tree, name: str) -> dict:
    x = np.asarray(tree["posterior"][name]).ravel()
    lo, hi = np.quantile(x, [0.05, 0.95])
    mean, sd = float(x.mean()), float(x.std())
    return {"mean": mean, "sd": sd, "q05": float(lo), "q95": float(hi),
            "covered": bool(lo <= 1.0 <= hi), "z": (mean - 1.0) / sd}  # fmt: skip


def write(path: str, out: dict) -> None:
    """The JSON to `path` (atomically; nothing without a path)."""
    if path:
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(out) + "\n")


def hold_truth(ds) -> None:
    """The plug-in at the record's own hyper-parameters (`noise_hyper.true_sensor_parameters`)."""

    def truth(likelihood, theta, start_sd, **_):
        channels = [str(c) for c in ds["channel"].values]
        values = noise_hyper.true_sensor_parameters(ds.attrs, channels, likelihood)
        return np.array([values[name] for name in likelihood.noise_names])

    noise_hyper.estimate_noise = truth


def run(seeds: int, first: int, rates: list[float], dt: float, density: float, duration: float,
        plugin: str = "search", path: str = "",
        models: tuple[str, ...] = MODELS) -> dict:  # fmt: skip
    rows: list[dict] = []
    setup = {"dt": dt, "density": density, "duration": duration, "drift": DRIFT,
             "plugin": plugin}  # fmt: skip
    for rate in rates:
        for i in range(first, first + seeds):
            keys = [
                f"scenario.dt={dt}", f"scenario.duration={duration}", "engine.amplitude=0",
                f"road.seed={100 + i}", f"measurement.drift={DRIFT}",
                f"measurement.seed={i}", "measurement.noise_percent=0",
                f"measurement.noise_density={density}", f"measurement.output_rate={rate}",
                "measurement.noise_stage='before_filter'", f"measurement.offset={OFFSET}",
            ]  # fmt: skip
            ds = simulate(vb.load_model("paper2021", keys), warn=False).to_dataset()
            if plugin == "truth":
                hold_truth(ds)
            for noise_model in models:
                t0 = time.time()
                tree = vb.sample(ds, free=["EI", "rhoA"], sampler="grid",
                                 noise_model=noise_model, progress=False)  # fmt: skip
                row = {"rate": rate, "seed": i, "model": noise_model,
                       "seconds": round(time.time() - t0, 1)}  # fmt: skip
                row.update({n: interval(tree, n) for n in ("EI", "rhoA")})
                rows.append(row)
                write(path, {"rows": rows, "partial": True, **setup})  # a long run's progress
                print(f"{rate:g} Hz seed {i} {noise_model:15s} " + "  ".join(
                    f"{n} {row[n]['mean']:.4f} +- {row[n]['sd']:.4f} (z {row[n]['z']:+.2f}, "
                    f"{'in' if row[n]['covered'] else 'OUT'})" for n in ("EI", "rhoA")
                ) + f"  [{row['seconds']} s]", flush=True)  # fmt: skip
    summary = {}
    for rate in rates:
        for noise_model in models:
            sel = [r for r in rows if r["rate"] == rate and r["model"] == noise_model]
            s = {}
            for n in ("EI", "rhoA"):
                z = np.array([r[n]["z"] for r in sel])
                s[n] = {"covered": f"{sum(r[n]['covered'] for r in sel)}/{len(sel)}",
                        "rms_z": float(np.sqrt(np.mean(z**2))),
                        "sd_mean": float(np.mean([r[n]["sd"] for r in sel]))}  # fmt: skip
            summary[f"{rate:g} Hz {noise_model}"] = s
            print(f"{rate:g} Hz {noise_model}: " + ", ".join(
                f"{n} {s[n]['covered']} rms z {s[n]['rms_z']:.2f} sd {s[n]['sd_mean']:.4f}"
                for n in ("EI", "rhoA")))  # fmt: skip
    return {"rows": rows, "summary": summary, **setup}


def table(paths: list[str]) -> str:
    """The markdown table of docs/sensors.md from result files: per rate, plug-in and model,
    90 % coverage of EI and rhoA, their z per seed, rms z and the mean posterior sd of EI."""
    lines = ["| rate | plug-in | model | EI | rhoA | z of EI | z of rhoA | rms z (EI, rhoA) | "
             "sd(EI) |", "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for path in paths:
        with open(path) as f:
            out = json.load(f)
        rows = out["rows"]
        for rate in sorted({r["rate"] for r in rows}):
            for model in sorted({r["model"] for r in rows}, key=lambda m: (m != MODELS[0], m)):
                sel = [r for r in rows if r["rate"] == rate and r["model"] == model]
                if not sel:
                    continue
                cov = [f"{sum(r[n]['covered'] for r in sel)}/{len(sel)}" for n in ("EI", "rhoA")]
                zs = [[r[n]["z"] for r in sel] for n in ("EI", "rhoA")]
                rms = ", ".join(f"{np.sqrt(np.mean(np.square(z))):.2f}" for z in zs)
                sd = np.mean([r["EI"]["sd"] for r in sel])
                z_text = [", ".join(f"{v:+.2f}" for v in z) for z in zs]
                lines.append(f"| {rate:g} Hz | {out.get('plugin', 'search')} | {model} | "
                             f"{cov[0]} | {cov[1]} | {z_text[0]} | {z_text[1]} | {rms} | "
                             f"{sd:.4f} |")  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first", type=int, default=0, help="the first seed i")
    ap.add_argument("--rates", default="500,200")
    ap.add_argument("--dt", type=float, default=0.001)
    ap.add_argument("--density", type=float, default=2.2e-5)
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--plugin", choices=("search", "truth"), default="search")
    ap.add_argument("--models", default=",".join(MODELS), help="noise models, in order")
    ap.add_argument("--out", default="")
    ap.add_argument("--table", nargs="*", help="print the table of these result files, only")
    args = ap.parse_args()
    if args.table:
        print(table(args.table))
        return
    warnings.simplefilter("ignore")
    rates = [float(r) for r in args.rates.split(",")]
    out = run(args.seeds, args.first, rates, args.dt, args.density, args.duration, args.plugin,
              args.out, tuple(args.models.split(",")))  # fmt: skip
    write(args.out, out)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
