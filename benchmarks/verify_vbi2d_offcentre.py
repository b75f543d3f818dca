"""Calibration on data our simulator did not make, with the truth away from the prior's centre.

VBI-2D's class A record (`case1_cu0`: 60 elements, no tyre damping; truth EI = rhoA = 1 of
the nominal paper2021 values) with noise seeds 1..N, identified with the nominal model, EI
and rhoA free under priors whose centres are not the truth (EI uniform 0.8..1.6, centre 1.2;
rhoA uniform 0.7..1.9, centre 1.3), the exact grid posterior of the whitened likelihood. Two
noise models: the paper's 0.01 % uniform noise, and an ADXL355-class sensor (Gaussian,
2.2e-4 m/s^2/sqrt(Hz) at 1 kHz: sd 4.9e-3 m/s^2). Printed per case: (mean - truth) / sd of
both parameters per seed, how many 90 % intervals cover the truth, and the median posterior
sd; last line JSON (also written to docs/vbi2d/verify_vbi2d_offcentre.json).

    python benchmarks/verify_vbi2d_offcentre.py [--seeds 5]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from verify_model_checks import _vbi2d  # noqa: E402  (the VBI-2D import of that script)

import vbi_bayes as vb  # noqa: E402
from vbi_bayes.config import load_model  # noqa: E402
from vbi_bayes.sensors import density_to_sd  # noqa: E402

PRIORS = {"EI": "uniform:0.8:1.6", "rhoA": "uniform:0.7:1.9"}
ADXL355 = 2.2e-4  # m/s^2/sqrt(Hz)


def noisy(ds, case: str, seed: int):
    acc = ds["acceleration"].values
    rng = np.random.default_rng(seed)
    if case == "0.01 % uniform":
        channels = list(ds["channel"].values)
        peak = np.max(np.abs(acc[:, [channels.index(c) for c in ("z_u1", "z_u2")]]))
        A = 1e-4 * peak
        noise, sd = rng.uniform(-A, A, acc.shape), A / np.sqrt(3.0)
    else:
        sd = float(density_to_sd(ADXL355, 1.0 / float(ds.attrs["dt"])))
        noise = rng.normal(0.0, sd, acc.shape)
    out = ds.copy()
    out["acceleration"] = (ds["acceleration"].dims, acc + noise)
    return out, sd


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    clean = _vbi2d("case1_cu0.csv.gz")()
    result = {}
    for case in ("0.01 % uniform", "ADXL355 Gaussian"):
        rows = []
        for seed in range(1, args.seeds + 1):
            ds, sd = noisy(clean, case, 2000 + seed)
            model = load_model("paper2021", ["engine.amplitude=0",
                                             f"measurement.noise_sd={float(sd)!r}"])  # fmt: skip
            tree = vb.sample(ds, model, free=["EI", "rhoA"], priors=PRIORS, sampler="grid",
                             progress=False)  # fmt: skip
            row = {}
            for p in ("EI", "rhoA"):
                x = tree["posterior"][p].values.ravel()
                lo, hi = np.quantile(x, [0.05, 0.95])
                row[p] = {"z": float((x.mean() - 1.0) / x.std()), "sd": float(x.std()),
                          "covers_90": bool(lo <= 1.0 <= hi)}  # fmt: skip
            rows.append(row)
            print(case, seed, {p: round(row[p]["z"], 2) for p in row}, flush=True)
        summary = {
            p: {
                "covers_90": sum(r[p]["covers_90"] for r in rows),
                "median_sd": float(np.median([r[p]["sd"] for r in rows])),
                "z": [round(r[p]["z"], 2) for r in rows],
            }
            for p in ("EI", "rhoA")
        }
        result[case] = {"seeds": args.seeds, **summary}
        print(case, json.dumps(summary))
    out = Path(__file__).resolve().parents[1] / "docs" / "vbi2d" / "verify_vbi2d_offcentre.json"
    out.write_text(json.dumps({"priors": PRIORS, **result}, indent=1) + "\n")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
