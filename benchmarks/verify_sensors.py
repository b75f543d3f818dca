"""Sensors in physical units (docs/sensors.md): the anti-aliasing filter's effect on the noise,
the inverse map on decimated records, and the posterior on data with offset and drift.

Three parts, each printing its figures; the last line is one JSON object.

1. filter: white noise made at the simulation rate, low-passed by the chain's anti-aliasing
   filter and decimated (what a sensor whose noise enters before its filter records), for
   output rates of 1/2, 1/5, 1/10 of the simulation's: its sd against density x sqrt(rate/2)
   and its correlation at lags 1..3 (the noise model takes it as white).
2. map: the paper scenario (1 ms, engine on and off; 0.5 ms, engine on) recorded without
   noise at 1000, 500, 200 and 100 Hz: rms of the inverse map's residual R_1 - R_2 at the
   truth (the map's own error on the record's step) against its change for EI x 1.01.
3. coverage (--seeds N): paper2021 with a sensor of 1 ug/sqrt(Hz) (9.81e-6 m/s^2/sqrt(Hz),
   sd 2.19e-4 m/s^2 at 1 kHz), Gaussian, quantisation 3.83e-5 m/s^2 (an ADXL355's LSB at
   +-2 g), road and noise seeds 100 + i and i; exact grid posteriors of (EI, rhoA) by
   `vb.sample(..., sampler="grid")` (its default priors): "plain" the record without offset
   and drift under the white model, "sensor" the same noise plus offsets [2, -1, 3, -2]e-3
   m/s^2 and a drift of 2e-5 m/s^2/sqrt(s) under the default noise model, which such a model
   gets ("sensor", plug-in), and for the first --white seeds the latter data under the white
   model. --rate R records at R Hz from a simulation at --dt (default: 1 kHz from 1 ms).

    python benchmarks/verify_sensors.py --seeds 5 --white 1
    python benchmarks/verify_sensors.py --parts coverage --seeds 5 --first 5 --white 0
    python benchmarks/verify_sensors.py --parts coverage --seeds 3 --dt 0.0005 --rate 1000
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
import warnings

import numpy as np

import vbi_bayes as vb
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.sensors import SensorChain, anti_alias, decimate
from vbi_bayes.simulation import simulate

DENSITY = 9.81e-6  # 1 ug/sqrt(Hz)
LSB = 3.83e-5  # 3.9 ug
OFFSET = "[2e-3, -1e-3, 3e-3, -2e-3]"
DRIFT = 2e-5


def filter_part() -> dict:
    rng = np.random.default_rng(5)
    out = {}
    for factor in (2, 5, 10):
        dt_sim, rate = 1e-3, 1000.0 / factor
        chain = SensorChain(factor, factor * dt_sim, np.ones(1), np.zeros(1), np.zeros(1), 0.0)
        fine = rng.standard_normal((400_000, 1)) * np.sqrt(0.5 / dt_sim)  # unit density
        rec = decimate(anti_alias(fine, chain, rng), chain, rng)[100:-100, 0]
        sd_ratio = float(np.std(rec) / np.sqrt(0.5 * rate))
        rho = [float(np.corrcoef(rec[k:], rec[:-k])[0, 1]) for k in (1, 2, 3)]
        out[f"{rate:g} Hz"] = {"sd_over_density_sd": sd_ratio, "rho_1_3": rho}
        print(f"filter {rate:6g} Hz: sd / (D sqrt(rate/2)) = {sd_ratio:.3f}, "
              f"correlation at lags 1-3 = {', '.join(f'{r:+.3f}' for r in rho)}")  # fmt: skip
    return out


def map_part() -> dict:
    out = {}
    for engine, dt, rates in ((1000.0, 1e-3, (1000.0, 500.0, 200.0, 100.0)),
                              (0.0, 1e-3, (1000.0, 500.0, 200.0, 100.0)),
                              (1000.0, 5e-4, (1000.0, 500.0))):  # fmt: skip
        m = vb.load_model("paper2021", ["measurement.noise_percent=0", f"scenario.dt={dt}",
                                        f"engine.amplitude={engine}"])  # fmt: skip
        sim = simulate(m, warn=False)
        for rate in rates:
            ds = sim.to_dataset(dataclasses.replace(m.measurement, output_rate=rate))
            ds["acceleration"] = ds["acceleration_clean"]
            p = InverseProblem(Measurement.from_dataset(ds, list(ds["channel"].values)), m,
                               ["EI", "rhoA"])  # fmt: skip
            e = p.residual(np.array([[1.0, 1.0], [1.01, 1.0]]))
            rms_truth = float(np.sqrt(np.mean(e[0] ** 2)))
            rms_signal = float(np.sqrt(np.mean((e[1] - e[0]) ** 2)))
            out[f"engine {engine:g} N, dt {dt:g} s, {rate:g} Hz"] = [rms_truth, rms_signal]
            print(f"map engine {engine:6g} N, dt {dt:g} s, {rate:6g} Hz: rms e(truth) = "
                  f"{rms_truth:.3g} m, "
                  f"rms change for EI x 1.01 = {rms_signal:.3g} m")  # fmt: skip
    return out


def interval(tree, name: str) -> tuple[float, float, float, float]:
    x = np.asarray(tree["posterior"][name]).ravel()
    lo, hi = np.quantile(x, [0.05, 0.95])
    return float(x.mean()), float(x.std()), float(lo), float(hi)


def coverage_part(seeds: int, white: int, dt: float, rate: float, first: int = 0) -> dict:
    rows = []
    for i in range(first, first + seeds):
        base = [
            f"scenario.dt={dt}", f"road.seed={100 + i}", f"measurement.seed={i}",
            "measurement.noise_percent=0", "measurement.noise_kind='gaussian'",
            f"measurement.noise_density={DENSITY}", f"measurement.quantisation={LSB}",
            f"measurement.output_rate={rate}",
        ]  # fmt: skip
        cases = [("plain", base, "white"), ("sensor", [*base, f"measurement.offset={OFFSET}",
                 f"measurement.drift={DRIFT}"], None)]  # fmt: skip
        if i < first + white:
            cases.append(("white on offsets", cases[1][1], "white"))
        for label, keys, noise_model in cases:
            t0 = time.time()
            m = vb.load_model("paper2021", keys)
            ds = simulate(m, warn=False).to_dataset()
            tree = vb.sample(ds, free=["EI", "rhoA"], sampler="grid", noise_model=noise_model,
                             progress=False)  # fmt: skip
            row = {"seed": i, "case": label, "seconds": round(time.time() - t0, 1)}
            for name in ("EI", "rhoA"):
                mean, sd, lo, hi = interval(tree, name)
                row[name] = {"mean": mean, "sd": sd, "q05": lo, "q95": hi,
                             "covered": bool(lo <= 1.0 <= hi), "z": (mean - 1.0) / sd}  # fmt: skip
            rows.append(row)
            print(f"seed {i} {label:17s} " + "  ".join(
                f"{n} {row[n]['mean']:.4f} +- {row[n]['sd']:.4f} (z {row[n]['z']:+.2f}, "
                f"{'in' if row[n]['covered'] else 'OUT'})" for n in ("EI", "rhoA")
            ) + f"  [{row['seconds']} s]")  # fmt: skip
    summary = {}
    for label in sorted({r["case"] for r in rows}):
        sel = [r for r in rows if r["case"] == label]
        summary[label] = {n: f"{sum(r[n]['covered'] for r in sel)}/{len(sel)}"
                          for n in ("EI", "rhoA")}  # fmt: skip
        summary[label]["sd_EI_mean"] = float(np.mean([r["EI"]["sd"] for r in sel]))
        print(f"coverage {label}: EI {summary[label]['EI']}, rhoA {summary[label]['rhoA']}, "
              f"mean sd(EI) {summary[label]['sd_EI_mean']:.4f}")  # fmt: skip
    return {"rows": rows, "summary": summary, "dt": dt, "rate": rate}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="filter,map,coverage")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--white", type=int, default=1)
    ap.add_argument("--first", type=int, default=0, help="the first seed i")
    ap.add_argument("--dt", type=float, default=0.001)
    ap.add_argument("--rate", type=float, default=1000.0)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    parts = args.parts.split(",")
    out: dict = {}
    if "filter" in parts:
        out["filter"] = filter_part()
    if "map" in parts:
        out["map"] = map_part()
    if "coverage" in parts:
        out["coverage"] = coverage_part(args.seeds, args.white, args.dt, args.rate, args.first)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
