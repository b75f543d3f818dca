"""Verification of the noise study at reduced scale (issue 9, point 4), too slow for the suite.

The headline study of docs/study (paper scenario, full record; EI and rhoA free, uniform
priors 0.5..1.5; levels 0 to 1 %; exact grid posteriors (coarse grid 100 x 100) of the
whitened and iid likelihoods; the J minimum by differential evolution), at least its first
20 replicates per level, run or resumed with

    vbi-bayes study paper2021 -o docs/study/STUDY.nc --levels 0.001,0.01,0.03,0.1,0.3,1,0 \\
        --replicates 20 --free EI,rhoA --likelihood whitened,iid --engine grid --grid-points 100

(`python benchmarks/verify_study.py [STUDY.nc]` runs it when the file is missing or short).
Checks: at 0.01 % the whitened 90 % intervals cover the truth in a number of replicates inside
the binomial 95 % band of Binomial(n, 0.9), the iid ones fall below it for at least one
parameter; the paper estimate's median absolute error grows from 0.001 to 0.01 to 0.1 %.
Last line: one JSON object.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import scipy.stats

from vbi_bayes.cli import main as cli

ROOT = Path(__file__).resolve().parents[1]
COMMAND = ["study", "paper2021", "--levels", "0.001,0.01,0.03,0.1,0.3,1,0", "--replicates", "20",
           "--free", "EI,rhoA", "--likelihood", "whitened,iid", "--sampler", "grid",
           "--grid-points", "100"]  # fmt: skip


def main() -> int:
    from vbi_bayes.study.store import read_study

    path = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "study" / "STUDY.nc"
    if not path.exists() or int(read_study(path)["done"].sum()) < 140:
        if cli([*COMMAND, "-o", str(path)]) != 0:
            return 1
    ds = read_study(path)
    at = ds.sel(level=0.01)
    n = int(at["done"].sum())
    lo, hi = (int(v) for v in scipy.stats.binom.ppf([0.025, 0.975], n, 0.9))
    hits = at["posterior_covers_90"].sum("replicate")  # (likelihood, parameter)
    params = [str(p) for p in ds["parameter"].values]
    result: dict = {"replicates_at_0.01": n, "band_90": [lo, hi]}
    for lik in ("whitened", "iid"):
        h = [int(v) for v in hits.sel(likelihood=lik).values]
        result[f"{lik}_covers_90"] = dict(zip(params, h, strict=True))
        print(f"{lik:>9}: 90 % intervals cover the truth in {h} of {n} ({', '.join(params)}); "
              f"calibrated band {lo}..{hi}")  # fmt: skip
    whitened_ok = all(lo <= v <= hi for v in result["whitened_covers_90"].values())
    iid_ok = any(v < lo for v in result["iid_covers_90"].values())
    span = ds.sel(level=[0.001, 0.01, 0.1])  # the range the issue asks about
    mae = np.abs(span["point_estimate"] - 1.0).where(span["done"] == 1).median("replicate")
    growth_ok = bool(np.all(np.diff(mae.values, axis=0) > 0))
    for lv, row in zip(span["level"].values, mae.values, strict=True):
        print(f"J minimum, {lv:g} %: median |error| {row.round(5).tolist()} ({', '.join(params)})")
    result |= {
        "point_mae": {f"{lv:g}": r.tolist() for lv, r in zip(span["level"].values, mae.values,
                                                            strict=True)},
        "whitened_within_band": whitened_ok, "iid_below_band": iid_ok,
        "point_mae_grows": growth_ok,
    }  # fmt: skip
    print(json.dumps(result))
    return 0 if whitened_ok and iid_ok and growth_ok else 1


if __name__ == "__main__":
    sys.exit(main())
