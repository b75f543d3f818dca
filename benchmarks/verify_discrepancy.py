"""The model-discrepancy term on the model-error cases: posteriors with and without it.

The cases, records and noise are those of `verify_model_checks.py` (our simulator with
something the identification model does not have, VBI-2D's independent records, and the
correct model), uniform noise at the given level with seeds 1..N. For each,
`vb.sample(..., free=EI,rhoA, sampler="grid", discrepancy=D)` with D = "none" (the whitened
likelihood as it is), the discrepancy kernel, and the kernel or none as the evidence chooses
("matern32+none"). Printed per case and D: the largest |z| of
EI and rhoA (posterior mean minus truth over posterior sd), how often the truth is inside the
90 % intervals of both, the median posterior sds and the seconds; then one JSON line.

    python benchmarks/verify_discrepancy.py [--seeds 3] [--noise 0.01]
        [--discrepancy none matern32 matern32+none] [--cases SUBSTRING ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from verify_model_checks import CASES, add_noise  # noqa: E402

import vbi_bayes as vb  # noqa: E402
from vbi_bayes.config import load_model  # noqa: E402


def run(ds, model, discrepancy: str) -> dict:
    """One posterior: z, 90 % coverage and sd of EI and rhoA, and the likelihood's line."""
    t = time.perf_counter()
    tree = vb.sample(ds, model, free=["EI", "rhoA"], sampler="grid", progress=False,
                     discrepancy=discrepancy)  # fmt: skip
    row: dict = {"seconds": time.perf_counter() - t}
    for p in ("EI", "rhoA"):
        x = tree["posterior"][p].values.ravel()
        lo, hi = np.quantile(x, [0.05, 0.95])
        row[f"z_{p}"] = float((x.mean() - 1.0) / x.std())
        row[f"sd_{p}"] = float(x.std())
        row[f"covered_{p}"] = bool(lo <= 1.0 <= hi)
    row["likelihood"] = str(tree.attrs.get("likelihood", ""))
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--noise", type=float, default=0.01, help="percent (default 0.01)")
    parser.add_argument(
        "--discrepancy",
        nargs="+",
        default=["none", "matern32", "matern32+none"],
        help="the likelihoods compared (default: none matern32 matern32+none)",
    )
    parser.add_argument("--cases", nargs="*", default=None, help="substrings of case names")
    args = parser.parse_args()
    table: dict = {}
    print(f"{'case':46s} {'discrepancy':>13s} {'max|z|':>14s} {'covered':>8s} "
          f"{'sd EI':>9s} {'sd rhoA':>9s} {'s':>5s}", flush=True)  # fmt: skip
    for name, make in CASES.items():
        if args.cases and not any(c in name for c in args.cases):
            continue
        clean = make()
        table[name] = {}
        for disc in args.discrepancy:
            rows = []
            for seed in range(1, args.seeds + 1):
                ds, sensor_sd = add_noise(clean, args.noise, 1000 + seed)
                model = load_model(
                    "paper2021",
                    [f"measurement.noise_sd={float(sensor_sd)!r}",
                     *(["engine.amplitude=0"] if "VBI" in name else [])],
                )  # fmt: skip
                rows.append(run(ds, model, disc))
            table[name][disc] = rows
            zmax = [max(abs(r["z_EI"]), abs(r["z_rhoA"])) for r in rows]
            cov = sum(r["covered_EI"] and r["covered_rhoA"] for r in rows)
            print(
                f"{name:46s} {disc:>13s} {min(zmax):6.2f}..{max(zmax):6.2f} "
                f"{cov:>4d}/{len(rows):<3d} {np.median([r['sd_EI'] for r in rows]):9.3g} "
                f"{np.median([r['sd_rhoA'] for r in rows]):9.3g} "
                f"{sum(r['seconds'] for r in rows):5.0f}",
                flush=True,
            )
    print(json.dumps({"noise_percent": args.noise, "seeds": args.seeds,
                      "discrepancy": args.discrepancy, "cases": table}))  # fmt: skip


if __name__ == "__main__":
    main()
