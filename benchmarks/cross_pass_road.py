"""What does cross-pass road consistency add? A measurement, not a likelihood term.

Every pass drives over the same road, so the road that the inverse map back-calculates under
the front axle of pass A must match the one of pass B at the same positions. This script
measures how strongly that mismatch depends on EI, beside the within-pass objective J (front
vs rear axle of one pass), for two passes of the paper scenario at 8 and 14 m/s.

For EI multipliers h around the truth it prints, per noise level:

- J_A(h), J_B(h): the within-pass objectives (sum of (R_1 - R_2)^2, m^2), relative to J at h=1;
- C(h) = sum over the common grid of (R_1^A(x) - R_1^B(x))^2 (pass B's road linearly
  interpolated onto pass A's grid), over the whole common window and over the bridge
  (0 <= x <= L) alone, relative to C at h = 1;
- the floor: C(1) itself and, for scale, the sum of R_1^A(x)^2.

A term that rises sharply away from h = 1 relative to its own floor could sharpen the
posterior; one whose floor (the noise drift of each pass's double integration, and the
interpolation of the road between the passes' samples) swamps its EI dependence adds nothing.

    python benchmarks/cross_pass_road.py [--noise 0 0.01]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from vbi_bayes.campaign import plan_campaign, uniform_passes
from vbi_bayes.config import load_model
from vbi_bayes.likelihood.multipass import problems_from_datasets
from vbi_bayes.simulation import simulate

MULTIPLIERS = (0.9, 0.95, 0.99, 0.999, 1.0, 1.001, 1.01, 1.05, 1.1)


def measure(noise: float) -> dict:
    base = load_model("paper2021", [f"measurement.noise_percent={noise!r}"])
    plan = plan_campaign(base, uniform_passes(2, (8.0, 14.0)), seed=3)
    data = [simulate(p.model, warn=False).to_dataset() for p in plan]
    a, b = problems_from_datasets(data, ["EI"])
    theta = np.array(MULTIPLIERS)[:, None]
    ra, rb = a.roads(theta), b.roads(theta)
    lo, hi = max(ra.x[0], rb.x[0]), min(ra.x[-1], rb.x[-1])
    common = (ra.x >= lo) & (ra.x <= hi)
    on_bridge = common & (ra.x >= 0.0) & (ra.x <= base.bridge.length)
    x = ra.x[common]
    front_a = ra.road[:, 0, :]
    front_b = np.stack([np.interp(ra.x, rb.x, rb.road[s, 0]) for s in range(len(theta))])
    diff = front_a - front_b
    C_all = np.sum(diff[:, common] ** 2, axis=1)
    C_bridge = np.sum(diff[:, on_bridge] ** 2, axis=1)
    i1 = MULTIPLIERS.index(1.0)
    out = {
        "noise_percent": noise,
        "multipliers": list(MULTIPLIERS),
        "J_A_rel": (ra.objective / ra.objective[i1]).tolist(),
        "J_B_rel": (rb.objective / rb.objective[i1]).tolist(),
        "C_all_rel": (C_all / C_all[i1]).tolist(),
        "C_bridge_rel": (C_bridge / C_bridge[i1]).tolist(),
        "J_A_truth": float(ra.objective[i1]),
        "C_all_truth": float(C_all[i1]),
        "C_bridge_truth": float(C_bridge[i1]),
        "road_power": float(np.sum(front_a[i1, common] ** 2)),
        "common_window_m": [float(x[0]), float(x[-1])],
    }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.01])
    args = parser.parse_args()
    results = [measure(p) for p in args.noise]
    for r in results:
        floor = f"C(1) = {r['C_all_truth']:.3g} m^2 (bridge {r['C_bridge_truth']:.3g})"
        print(f"\nnoise {r['noise_percent']} %: common window {r['common_window_m']} m; "
              f"J_A(1) = {r['J_A_truth']:.3g} m^2, {floor}, "
              f"sum R^2 = {r['road_power']:.3g} m^2")  # fmt: skip
        print(
            f"{'EI':>7} {'J_A/J_A(1)':>12} {'J_B/J_B(1)':>12} {'C/C(1)':>12} {'C_br/C_br(1)':>13}"
        )
        for i, h in enumerate(r["multipliers"]):
            print(f"{h:7.3f} {r['J_A_rel'][i]:12.4g} {r['J_B_rel'][i]:12.4g} "
                  f"{r['C_all_rel'][i]:12.4g} {r['C_bridge_rel'][i]:13.4g}")  # fmt: skip
    print(json.dumps({"cross_pass_road": results}))


if __name__ == "__main__":
    main()
