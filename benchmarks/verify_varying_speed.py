"""Varying speed verification: the inverse map and the whitened likelihood on axle positions
x_i(t) when the speed falls from 12 to 8 m/s at -0.5 m/s^2 (+-20 % about 10 m/s).

1. Clean data: J(truth) / J(10 % off) for EI and rhoA, over the whole grid and over the road
   past its start ramp (x >= -14 m; the ramp's jump in curvature is an interpolation error at
   any degree).
2. Calibration: 20 replicates (new road and noise each) at 0.01 % noise, exact 2-D grid
   posterior of (EI, rhoA) with the whitened likelihood (time-varying Kalman filter), how
   often the 90 % intervals cover the truth.

Prints a table, then as the last line one JSON object. About 10 minutes on one core.

    python benchmarks/verify_varying_speed.py [--replicates 20]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from vbi_bayes.config import load_model
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.posterior.calibration import coverage_study
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.simulation import simulate

SLOWING = ["scenario.speed=12", "scenario.acceleration=-0.5"]
PAST_RAMP = (-14.0, 50.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replicates", type=int, default=20)
    args = parser.parse_args()

    model = load_model("paper2021", SLOWING)
    ds = simulate(model, warn=False).to_dataset()
    meas = Measurement.from_dataset(ds, list(ds["channel"].values))
    ratios = {}
    for label, window in (("whole grid", None), ("past the ramp", PAST_RAMP)):
        p = InverseProblem(meas, model, ["EI", "rhoA"], window=window)
        J = p(np.array([[1.0, 1.0], [1.1, 1.0], [1.0, 1.1]]))
        ratios[label] = {"J_truth": float(J[0]), "EI": float(J[0] / J[1]),
                         "rhoA": float(J[0] / J[2])}  # fmt: skip
        print(f"{label:>14}: J(truth) = {J[0]:.2e}, J(truth)/J(EI +10 %) = {J[0] / J[1]:.1e}, "
              f"J(truth)/J(rhoA +10 %) = {J[0] / J[2]:.1e}")  # fmt: skip

    settings = InferenceSettings(
        free=("EI", "rhoA"), priors={"EI": "uniform:0.5:1.5", "rhoA": "uniform:0.5:1.5"}
    )
    hits, _ = coverage_study(model, settings, n_replicates=args.replicates)
    print(f"speed 12 -> 8 m/s, 0.01 % noise, {args.replicates} replicates: 90 % intervals "
          f"cover the truth in {hits.tolist()} (EI, rhoA)")  # fmt: skip
    print(json.dumps({"J_ratio": ratios, "replicates": args.replicates,
                      "coverage_90": hits.tolist()}))  # fmt: skip


if __name__ == "__main__":
    main()
