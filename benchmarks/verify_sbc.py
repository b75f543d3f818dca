"""Simulation-based calibration of the committed SBC study (docs/study/sbc), too slow for the suite.

The study: paper scenario, EI and rhoA free, uniform priors 0.5..1.5, every replicate's truth
drawn from them (`--truth prior`), exact grid posteriors (coarse grid 100 x 100) of the
whitened likelihood, 50 replicates at 0.1 % and 1 %; made (or resumed) with the command of
docs/studies.md, "Simulation-based calibration". This script only reads the file
(`python benchmarks/verify_sbc.py [STUDY.nc]`) and prints, per level and parameter, the rank
histogram (the report's bins), its chi-square p-value against uniform ranks, the 90 %
intervals' coverage of the drawn truths against the binomial 95 % band, and the sd of z =
(mean - truth) / sd. Check: at 0.1 % the ranks of both parameters are uniform at the 1 %
level (chi-square p > 0.01) and the coverage is inside the band. Last line: one JSON object.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import scipy.stats

ROOT = Path(__file__).resolve().parents[1]
CHECKED_LEVEL = 0.1


def main() -> int:
    from vbi_bayes.study.report import normalised_ranks, rank_bins, rank_uniformity
    from vbi_bayes.study.store import read_study

    path = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "study" / "sbc" / "STUDY.nc"
    if not path.exists():
        print(f"{path}: missing; run the command of docs/studies.md (Simulation-based calibration)")
        return 1
    ds = read_study(path)
    if ds.attrs.get("truth") != "prior":
        print(f"{path}: its truths are not drawn from the prior (study --truth prior)")
        return 1
    u_all = normalised_ranks(ds)
    done = ds["done"] == 1
    result: dict = {"file": str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path)}
    ok = True
    for lik in ds["likelihood"].values:
        for level in ds["level"].values:
            for p in ds["parameter"].values:
                one = {"likelihood": lik, "level": level, "parameter": p}
                u = u_all.sel(one).values
                u = u[np.isfinite(u)]
                bins = rank_bins(u.size, int(ds["posterior_rank_draws"].max()))
                counts = np.histogram(u, bins=bins, range=(0.0, 1.0))[0]
                p_value = rank_uniformity(u, bins)
                n = int(done.sel(level=level).sum())
                hits = int(ds["posterior_covers_90"].sel(one).where(done.sel(level=level)).sum())
                lo, hi = (int(v) for v in scipy.stats.binom.ppf([0.025, 0.975], n, 0.9))
                sel = ds.sel(one)
                z = ((sel["posterior_mean"] - ds["truth"].sel(level=level, parameter=p))
                     / sel["posterior_sd"]).where(done.sel(level=level)).values  # fmt: skip
                z_sd = float(np.nanstd(z))
                print(f"{lik} {level:g} % {p}: ranks {counts.tolist()} (chi2 p {p_value:.3g}); "
                      f"90 % covers {hits} of {n} ({lo}..{hi}); sd of z {z_sd:.2f}")  # fmt: skip
                result[f"{lik}/{level:g}/{p}"] = {
                    "n": n, "rank_counts": counts.tolist(), "chi2_p": p_value,
                    "covers_90": hits, "band_90": [lo, hi], "z_sd": z_sd,
                }  # fmt: skip
                if np.isclose(level, CHECKED_LEVEL):
                    ok &= p_value > 0.01 and lo <= hits <= hi
    result["calibrated_at_0.1"] = bool(ok)
    print(json.dumps(result))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
