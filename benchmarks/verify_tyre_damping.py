"""Tyre damping on records of an independent simulator: VBI-2D's case2 (c_T = 1000 N s/m per
tyre, /work/shared/data/vbi2d, its README), identified at 0.01 % noise with our own seeds.

Per seed (uniform noise, A = 0.01 % of the largest unsprung acceleration, as add_noise.py):

1. EI, rhoA free, the whitened likelihood, exact grid posterior (`grid_intervals`, 41^2 points
   on the principal axes): the spring-only model (c_u = 0, today's) against the damped one
   (c_u1 = c_u2 = 1000 N s/m held); mean, sd and z = (mean - 1) / sd of each, and whether the
   90 % interval covers the truth EI = rhoA = 1.
2. EI, rhoA, c_u1, c_u2 free (the model's c_u = 0: the dampings in their own unit, prior
   uniform 0..5000 N s/m): the MAP (`laplace.ascend` from c_u = 900 N s/m), then emcee
   (`--walkers` walkers from a small ball about the MAP, `--steps` steps, the second half
   kept): posterior mean and sd of EI and of c_u1, c_u2.

The identification model: paper2021 with engine.amplitude = 0 (VBI-2D has no engine force) and
bridge.n_elements = 30 (the record's beam has 60; the fast solver took up to 32 then). Prints a
table, then as the last line one JSON object. About 5 minutes per seed with --free-seeds.

    python benchmarks/verify_tyre_damping.py [--seeds 1,2,3,4,5] [--free-seeds 1] [--steps 300]
"""

from __future__ import annotations

import argparse
import gzip
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from vbi_bayes.config import load_model
from vbi_bayes.io import read_csv_measurement
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.calibration import grid_intervals
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.samplers.laplace import ascend

RECORD = Path("/work/shared/data/vbi2d/case2_cu1000.csv.gz")
CHANNELS = ["z_s1", "z_s2", "z_u1", "z_u2"]
PRIORS = {"EI": "uniform:0.5:1.5", "rhoA": "uniform:0.5:1.5"}


def read_record(path: Path = RECORD, speed: float = 10.0):
    """The clean record as a dataset (x0 = -20 m), through `import-csv`'s reader."""
    with tempfile.TemporaryDirectory() as tmp:
        csv = Path(tmp) / path.name.removesuffix(".gz")
        with gzip.open(path, "rb") as src, open(csv, "wb") as dst:
            shutil.copyfileobj(src, dst)
        return read_csv_measurement(csv, CHANNELS, speed=speed, x0=-20.0)


def with_noise(clean, seed: int, percent: float = 0.01):
    """add_noise.py's uniform noise: A = percent/100 x the largest |unsprung acceleration|."""
    ds = clean.copy(deep=True)
    acc = ds["acceleration"].values
    amp = percent / 100.0 * np.max(np.abs(acc[:, 2:]))
    ds["acceleration"].values[:] = acc + np.random.default_rng(seed).uniform(-amp, amp, acc.shape)
    return ds


def identification_model(cu: float):
    return load_model("paper2021", ["engine.amplitude=0", "bridge.n_elements=30",
                                    f"vehicle.c_u1={cu}", f"vehicle.c_u2={cu}"])  # fmt: skip


def grid_posterior(ds, cu: float, seed: int) -> dict:
    """Mean, sd, z and 90 % coverage of EI and rhoA (exact grid posterior)."""
    post = build_posterior(ds, identification_model(cu), InferenceSettings(
        free=("EI", "rhoA"), priors=PRIORS))  # fmt: skip
    g = grid_intervals(post, post.fit(seed=seed, maxiter=30), n=41)
    w = g.density.ravel() / g.density.sum()
    mean = np.array([np.sum(w * x.ravel()) for x in g.grids])
    sd = np.sqrt([np.sum(w * (x.ravel() - m) ** 2) for x, m in zip(g.grids, mean, strict=True)])
    return {"mean": mean.tolist(), "sd": sd.tolist(), "z": ((mean - 1.0) / sd).tolist(),
            "covers": g.covers([1.0, 1.0]).tolist()}  # fmt: skip


def free_posterior(ds, seed: int, walkers: int, steps: int) -> dict:
    """EI, rhoA, c_u1, c_u2 free: MAP, then emcee about it."""
    import emcee

    post = build_posterior(ds, identification_model(0.0), InferenceSettings(
        free=("EI", "rhoA", "c_u1", "c_u2"), priors=PRIORS))  # fmt: skip
    assert post.likelihood.problem.space.own_unit == (False, False, True, True)
    mode = ascend(post.log_posterior, np.array([1.0, 1.0, 900.0, 900.0]))
    rng = np.random.default_rng(seed)
    common = rng.normal(size=(walkers, 1))
    start = mode + np.c_[1e-3 * rng.normal(size=(walkers, 2)),
                         0.5 * common + 1e-3 * rng.normal(size=(walkers, 2))]  # fmt: skip
    sampler = emcee.EnsembleSampler(walkers, 4, lambda x: post.log_posterior(x), vectorize=True)
    sampler.random_state = np.random.RandomState(seed).get_state()
    sampler.run_mcmc(start, steps, progress=False)
    draws = sampler.get_chain(discard=steps // 2, flat=True)
    mean, sd = draws.mean(axis=0), draws.std(axis=0)
    truth = np.array([1.0, 1.0, 1000.0, 1000.0])
    return {"map": mode.tolist(), "mean": mean.tolist(), "sd": sd.tolist(),
            "z": ((mean - truth) / sd).tolist(),
            "acceptance": float(np.mean(sampler.acceptance_fraction))}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="1,2,3,4,5")
    parser.add_argument("--free-seeds", default="1")
    parser.add_argument("--walkers", type=int, default=16)
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    clean = read_record()
    out = {"held": {}, "free": {}}
    print("| seed | tyre model | EI (sd) | z_EI | rhoA (sd) | z_rhoA | 90 % covers |")
    print("|---|---|---|---|---|---|---|")
    for seed in map(int, args.seeds.split(",")):
        ds = with_noise(clean, seed)
        for cu in (0.0, 1000.0):
            r = grid_posterior(ds, cu, seed)
            out["held"][f"{seed}/{cu:g}"] = r
            (ei, rh), (se, sr), (ze, zr) = r["mean"], r["sd"], r["z"]
            print(f"| {seed} | c_u = {cu:g} | {ei:.4f} ({se:.4f}) | {ze:+.1f} | {rh:.4f} "
                  f"({sr:.4f}) | {zr:+.1f} | {r['covers']} |", flush=True)  # fmt: skip
    ok = sum(all(abs(z) < 3 for z in r["z"]) for k, r in out["held"].items() if k.endswith("/1000"))
    print(f"\nc_u = 1000: |z| < 3 for EI and rhoA in {ok} of {len(args.seeds.split(','))} seeds")
    if args.free_seeds:
        print("\n| seed | free | MAP c_u1, c_u2 | c_u1 (sd) | c_u2 (sd) | EI (sd) | z_EI | "
              "acceptance | time |\n|---|---|---|---|---|---|---|---|---|")  # fmt: skip
    for seed in map(int, filter(None, args.free_seeds.split(","))):
        t0 = time.process_time()
        r = free_posterior(with_noise(clean, seed), seed, args.walkers, args.steps)
        out["free"][str(seed)] = r
        m, s = r["mean"], r["sd"]
        print(f"| {seed} | EI, rhoA, c_u1, c_u2 | {r['map'][2]:.1f}, {r['map'][3]:.1f} | "
              f"{m[2]:.1f} ({s[2]:.2f}) | {m[3]:.1f} ({s[3]:.2f}) | {m[0]:.4f} ({s[0]:.4f}) | "
              f"{r['z'][0]:+.1f} | {r['acceptance']:.2f} | {time.process_time() - t0:.0f} s |",
              flush=True)  # fmt: skip
    print(json.dumps(out))


if __name__ == "__main__":
    main()
