"""Sensor errors and support springs recovered as free parameters (issue 19 item 1).

Four true models, each the paper scenario with one error: a gain of 1.02 on the body channel
z_s1, the true speed 10.1 m/s against the recorded 10.0 (speed_scale 1.01), the body channels
5 ms late (delay_body), rotational springs of 1e9 N m/rad at both supports. Each simulated
with 0.01 % uniform noise for noise seeds 1..5 and identified under the nominal model with the
matching parameter(s) free, the rest at the truth: the exact grid posterior of the whitened
likelihood (sigma the noise's sd, A / sqrt(3)) under the default prior, on a fine grid about
its maximum. Prints and writes (docs/model_checks/verify_sensor_errors.json) the posterior
mean, sd, 90 % interval and z = (mean - truth) / sd per seed, and the coverage.

    PYTHONPATH=. python benchmarks/verify_sensor_errors.py [--seeds 5] [--out PATH]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from vbi_bayes.config import load_model
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood.whitened import WhitenedLikelihood
from vbi_bayes.outputs import atomic_path
from vbi_bayes.posterior.settings import default_prior
from vbi_bayes.simulation import simulate

NOISE_PERCENT = 0.01


def cases(base):
    def meas(**kw):
        return dataclasses.replace(base, measurement=dataclasses.replace(base.measurement, **kw))

    springs = dataclasses.replace(base, bridge=dataclasses.replace(base.bridge, k_rot1=1e9,
                                                                   k_rot2=1e9))  # fmt: skip
    return {
        "gain_z_s1": (meas(gain_z_s1=1.02), ["gain_z_s1"], [1.02]),
        "speed_scale": (meas(speed_scale=1.01), ["speed_scale"], [1.01]),
        "delay_body": (meas(delay_body=0.005), ["delay_body"], [0.005]),
        "k_rot": (springs, ["k_rot1", "k_rot2"], [1e9, 1e9]),
    }


def grid_posterior(lik, names, lo, hi, n_coarse=41, n_fine=61):
    """Marginal mean, sd, 5 % and 95 % quantiles per parameter of the exact grid posterior
    (uniform prior on [lo, hi]), refined about the coarse grid's maximum."""
    d = len(names)
    axes = [np.linspace(a, b, n_coarse if d == 1 else 25) for a, b in zip(lo, hi, strict=True)]
    for _ in range(8):  # zoom: each pass spans +-6 sd of the last one (within the prior)
        mesh = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, d)
        logp = lik(mesh).reshape([a.size for a in axes])
        w = np.exp(logp - logp.max())
        w /= w.sum()
        new = []
        for j, a in enumerate(axes):
            marg = w.sum(axis=tuple(k for k in range(d) if k != j))
            mean = np.sum(marg * a)
            sd = np.sqrt(np.sum(marg * (a - mean) ** 2))
            step = a[1] - a[0]
            half = max(6 * sd, 2 * step)
            new.append(np.linspace(max(lo[j], mean - half), min(hi[j], mean + half),
                                   n_fine if d == 1 else 31))  # fmt: skip
        resolved = all(np.sqrt(np.sum(w.sum(axis=tuple(k for k in range(d) if k != j)) * (
            a - np.sum(w.sum(axis=tuple(k for k in range(d) if k != j)) * a)) ** 2))
            > 3 * (a[1] - a[0]) for j, a in enumerate(axes))  # fmt: skip
        if resolved and all(b.size == (n_fine if d == 1 else 31) for b in axes):
            break
        axes = new
    out = {}
    for j, (name, a) in enumerate(zip(names, axes, strict=True)):
        marg = w.sum(axis=tuple(k for k in range(d) if k != j))
        mean = float(np.sum(marg * a))
        sd = float(np.sqrt(np.sum(marg * (a - mean) ** 2)))
        cdf = np.cumsum(marg)
        q05, q95 = (float(np.interp(q, cdf, a)) for q in (0.05, 0.95))
        out[name] = {"mean": mean, "sd": sd, "q05": q05, "q95": q95}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--cases", default="gain_z_s1,speed_scale,delay_body,k_rot")
    ap.add_argument("--out", default="docs/model_checks/verify_sensor_errors.json")
    args = ap.parse_args()
    base = load_model("paper2021")
    results = {}
    t0 = time.time()
    for label, (true, names, truth) in cases(base).items():
        if label not in args.cases.split(","):
            continue
        rows = []
        for seed in range(1, args.seeds + 1):
            model = dataclasses.replace(true, measurement=dataclasses.replace(
                true.measurement, noise_percent=NOISE_PERCENT, seed=seed))  # fmt: skip
            sim = simulate(model, warn=False)
            ds = sim.to_dataset()
            meas = Measurement.from_dataset(ds, list(sim.vehicle.dof_names))
            sigma = float(ds.attrs["noise_amplitude"]) / np.sqrt(3.0)
            lik = WhitenedLikelihood(InverseProblem(meas, base, names), sigma)
            priors = [default_prior(base, n) for n in names]
            post = grid_posterior(lik, names, [p.lower for p in priors], [p.upper for p in priors])
            for name, value in zip(names, truth, strict=True):
                r = post[name]
                r.update(seed=seed, parameter=name, truth=value,
                         z=(r["mean"] - value) / r["sd"],
                         covered=bool(r["q05"] <= value <= r["q95"]))  # fmt: skip
                rows.append(r)
                print(f"{label:12s} seed {seed} {name:10s} truth {value:.6g} mean {r['mean']:.6g}"
                      f" sd {r['sd']:.3g} 90 % [{r['q05']:.6g}, {r['q95']:.6g}] z {r['z']:+.2f}"
                      f" ({time.time() - t0:.0f} s)", flush=True)  # fmt: skip
        results[label] = {
            "true_model_change": {n: v for n, v in zip(names, truth, strict=True)},
            "free": names,
            "rows": rows,
            "covered": sum(r["covered"] for r in rows),
            "n": len(rows),
            "max_abs_z": max(abs(r["z"]) for r in rows),
        }
        print(
            f"{label}: 90 % intervals cover the truth in {results[label]['covered']}/"
            f"{len(rows)}, max |z| {results[label]['max_abs_z']:.2f}",
            flush=True,
        )
    meta = {"noise_percent": NOISE_PERCENT, "noise_kind": "uniform", "preset": "paper2021",
            "likelihood": "whitened, sigma = noise_amplitude / sqrt(3)",
            "posterior": "exact grid posterior of the free parameter(s), the rest at the truth",
            "command": "PYTHONPATH=. python benchmarks/verify_sensor_errors.py",
            "seconds": round(time.time() - t0)}  # fmt: skip
    with atomic_path(args.out) as tmp:
        tmp.write_text(json.dumps({"meta": meta, "cases": results}, indent=1) + "\n")


if __name__ == "__main__":
    main()
