"""Issue 10.1 verification: the whitened likelihood when the wheelbase is not a whole number of
samples (the rear axle's road interpolated with Lagrange taps, modelled in the noise).

1. Speed sweep on clean data: Q(truth)/n of the whitened likelihood against the variance of
   the paper's 0.01 % uniform noise (A^2 / 3), for the default quintic interpolation and for
   linear interpolation (the previous map) side by side.
2. Calibration at v = 9.7 m/s (l / (v dt) = 309.28): 20 replicates (new road and noise each)
   at 0.01 % noise, exact 2-D grid posterior of (EI, rhoA), how often the 90 % intervals cover
   the truth; and the noise sd that the data imply at the truth, sqrt(Q(truth)/n), against
   the true one (A / sqrt(3)).

Prints a table, then as the last line one JSON object. About 5 minutes on one core.

    python benchmarks/verify_fractional_wheelbase.py [--replicates 20] [--speed 9.7]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from vbi_bayes.config import load_model, model_to_dict, parse_model
from vbi_bayes.identify import inverse
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood import make_likelihood
from vbi_bayes.posterior.calibration import coverage_study, replicate_model
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.simulation import simulate

SPEEDS = (5.0, 7.3, 9.7, 12.3, 17.1, 23.9, 29.3, 30.0)


def at_speed(speed: float, duration: float | None = None):
    d = model_to_dict(load_model("paper2021"))
    d["scenario"].update(speed=speed, duration=duration or round(60.0 / speed, 3))
    return parse_model(d)


def noise_sd(ds, percent: float) -> float:
    """Standard deviation of the paper's uniform noise of `percent` on this simulation."""
    acc = ds["acceleration_clean"].sel(channel=["z_u1", "z_u2"]).values
    return percent / 100.0 * float(np.abs(acc).max()) / np.sqrt(3.0)


def q_over_n(ds, model) -> float:
    sim_channels = ["z_s1", "z_s2", "z_u1", "z_u2"]
    problem = InverseProblem(Measurement.from_dataset(ds, sim_channels), model, ["EI", "rhoA"])
    Q, _, n = make_likelihood("whitened", problem).terms(np.ones((1, 2)))
    return float(Q[0] / n)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replicates", type=int, default=20)
    parser.add_argument("--speed", type=float, default=9.7)
    args = parser.parse_args()

    sweep = []
    print("clean data: Q(truth)/n as a fraction of the 0.01 % noise variance")
    print(f"{'v m/s':>7}{'l/(v dt)':>10}{'quintic':>12}{'linear':>12}")
    for v in SPEEDS:
        m = at_speed(v)
        ds = simulate(m, warn=False).to_dataset()
        var = noise_sd(ds, 0.01) ** 2
        ratios = {}
        for label, taps in (("quintic", inverse.INTERPOLATION_TAPS), ("linear", 2)):
            saved, inverse.INTERPOLATION_TAPS = inverse.INTERPOLATION_TAPS, taps
            try:
                ratios[label] = q_over_n(ds, m) / var
            finally:
                inverse.INTERPOLATION_TAPS = saved
        wheelbase = 3.0 / (v * m.scenario.dt)
        print(f"{v:>7.1f}{wheelbase:>10.3f}{ratios['quintic']:>12.1e}{ratios['linear']:>12.1e}")
        sweep.append({"speed": v, "wheelbase_samples": wheelbase, **ratios})

    model = at_speed(args.speed, duration=8.0)
    settings = InferenceSettings(
        free=("EI", "rhoA"), priors={"EI": "uniform:0.5:1.5", "rhoA": "uniform:0.5:1.5"}
    )
    hits, _ = coverage_study(model, settings, n_replicates=args.replicates)
    sigma_ratio = []
    for r in range(args.replicates):
        m = replicate_model(model, r, 0.01)
        ds = simulate(m, warn=False).to_dataset()
        sigma_ratio.append(np.sqrt(q_over_n(ds, m)) / noise_sd(ds, 0.01))
    print(f"v = {args.speed} m/s, 0.01 % noise, {args.replicates} replicates: 90 % intervals "
          f"cover the truth in {hits.tolist()} (EI, rhoA); sqrt(Q(truth)/n) / true noise sd: "
          f"median {np.median(sigma_ratio):.3f} (range {min(sigma_ratio):.3f} .. "
          f"{max(sigma_ratio):.3f})")  # fmt: skip
    print(json.dumps({
        "sweep": sweep, "speed": args.speed, "replicates": args.replicates,
        "coverage_90": hits.tolist(), "sigma_ratio_median": float(np.median(sigma_ratio)),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
