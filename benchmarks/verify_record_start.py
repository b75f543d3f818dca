"""Records that start mid-drive: calibration of the 90 % intervals of EI and rhoA when the
record starts at `[scenario] record_start = -5` m (the vehicle drove from x0 = -20 m, on a
class A road), against the same drives recorded from rest, and what today's map (the
integrals from rest) makes of such a record.

Per replicate r (road seed 2021 + 1000 + r, noise seed 2000 + r, 0.01 % noise as in
`posterior.calibration.replicate_model`): the exact 2-D grid posterior of (EI, rhoA),
priors uniform 0.5..1.5, whitened likelihood, sigma marginalised, for

- "from rest": paper2021 as it is, the record from x0 (today);
- "mid-drive": record_start = -5, the initial states marginalised (the default);
- "mid-drive, ignored": the same record with its attribute initial_state set to "rest", so
  that the map integrates from rest (today's map on such a record).

Prints a table per replicate and case (mode, 90 % interval, covered), the coverage, the
median interval widths and Q / n at the truth (the whitened misfit), then as the last line one
JSON object. About 2 minutes per replicate on one core.

    python benchmarks/verify_record_start.py [--replicates 5]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from vbi_bayes.config import load_model
from vbi_bayes.errors import ConvergenceError
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.calibration import grid_intervals, replicate_model
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.simulation import noise_amplitude, simulate

CASES = ("from rest", "mid-drive", "mid-drive, ignored")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replicates", type=int, default=5)
    parser.add_argument("--record-start", type=float, default=-5.0)
    args = parser.parse_args()

    settings = InferenceSettings(
        free=("EI", "rhoA"), priors={"EI": "uniform:0.5:1.5", "rhoA": "uniform:0.5:1.5"}
    )
    models = {
        "from rest": load_model("paper2021"),
        "mid-drive": load_model("paper2021", [f"scenario.record_start={args.record_start!r}"]),
    }
    out: dict[str, list[dict]] = {c: [] for c in CASES}
    for r in range(args.replicates):
        for case in CASES:
            base = models["from rest" if case == "from rest" else "mid-drive"]
            m = replicate_model(base, r, 0.01)
            sim = simulate(m, warn=False)
            ds = sim.to_dataset()
            if case == "mid-drive, ignored":
                ds.attrs["initial_state"] = "rest"
            post = build_posterior(ds, m, settings)
            sd = noise_amplitude(sim.acceleration_clean, sim.vehicle, 0.01)
            Q, _, n = post.likelihood.terms(np.ones((1, 2)))
            row = {"replicate": r, "n": int(n), "Q_over_n_sd2": float(Q[0] / n / sd**2)}
            start = post.fit(seed=r, maxiter=30)
            row["map"] = np.asarray(start, float).tolist()
            try:
                g = grid_intervals(post, start, prob=0.9, n=41)
                row.update(mode=g.mode.tolist(), lower=g.lower.tolist(), upper=g.upper.tolist(),
                           covers=g.covers(np.ones(2)).tolist())  # fmt: skip
            except ConvergenceError as exc:  # no interior maximum: the MAP sits on the prior box
                row.update(error=str(exc), covers=[False, False])
            out[case].append(row)
            iv = (" ".join(f"{lo:.4f}..{hi:.4f}" for lo, hi in zip(row["lower"], row["upper"],
                                                               strict=True))
                  if "lower" in row else f"none (MAP {row['map'][0]:.4f}, {row['map'][1]:.4f} "
                  "on the prior's edge)")  # fmt: skip
            print(f"r={r} {case:<19} Q/(n sd^2) at truth {row['Q_over_n_sd2']:10.4g}  "
                  f"EI, rhoA 90 %: {iv}  covers {row['covers']}", flush=True)  # fmt: skip
    summary = {}
    for case, rows in out.items():
        hits = np.sum([row["covers"] for row in rows], axis=0).tolist()
        widths = [np.subtract(row["upper"], row["lower"]).tolist() for row in rows
                  if "upper" in row]  # fmt: skip
        med = np.median(widths, axis=0).tolist() if widths else None
        modes = [row["map"] for row in rows]
        summary[case] = {"coverage_90": hits, "replicates": len(rows),
                         "median_width": med,
                         "median_map_error": (np.median(np.abs(np.subtract(modes, 1.0)),
                                                         axis=0).tolist() if modes else None),
                         "median_Q_over_n_sd2": float(np.median([row["Q_over_n_sd2"]
                                                                 for row in rows]))}  # fmt: skip
        print(f"{case:<19}: 90 % intervals cover EI, rhoA in {hits} of {len(rows)}; median "
              f"widths {med}; median |MAP - 1| {summary[case]['median_map_error']}; median "
              f"Q/(n sd^2) at the truth {summary[case]['median_Q_over_n_sd2']:.4g}")  # fmt: skip
    print(json.dumps({"record_start": args.record_start, "summary": summary, "rows": out}))


if __name__ == "__main__":
    main()
