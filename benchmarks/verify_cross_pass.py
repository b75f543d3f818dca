"""What the cross-pass road term adds to a two-pass posterior, and what it costs (issue 11).

Two passes of the paper vehicle over the paper bridge at 10 and 12.5 m/s, both sampled every
1 cm (`simulate --dx 0.01`: dt 1 ms and 0.8 ms), 0.01 % uniform noise (each pass its own
level), EI and rhoA free. The posterior of the summed per-pass likelihoods and that with the
cross-pass term (`[inference] cross_pass = true`), both by the grid engine (exact on its grid),
side by side: means, sds and their ratio; then the cost of each log-likelihood per set
(batches of 64, one process). Last line: JSON.

    python benchmarks/verify_cross_pass.py
"""

from __future__ import annotations

import json
import time

import numpy as np

import vbi_bayes as vb
from vbi_bayes.campaign import plan_campaign, uniform_passes
from vbi_bayes.inference.posterior import InferenceSettings, build_posterior

FREE = ("EI", "rhoA")


def rate(likelihood, rng: np.random.Generator) -> float:
    """Log-likelihood evaluations per second, batches of 64 near the truth."""
    likelihood(np.ones((64, 2)))  # warm
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < 5.0:
        likelihood(1.0 + 0.002 * rng.standard_normal((64, 2)))
        n += 64
    return n / (time.perf_counter() - t0)


def main() -> None:
    model = vb.load_model("paper2021", ["measurement.noise_percent=0.01"])
    plan = plan_campaign(model, uniform_passes(2, (10.0, 12.5)), seed=11, dx=0.01)
    datasets = [vb.simulate(p.model) for p in plan]
    out: dict = {}
    for label, cross in (("per-pass sum", False), ("with the cross-pass term", True)):
        t0 = time.perf_counter()
        tree = vb.sample(datasets, free=list(FREE), engine="grid", cross_pass=cross,
                         progress=False)  # fmt: skip
        wall = time.perf_counter() - t0
        post = tree["posterior"]
        row = {n: (float(post[n].mean()), float(post[n].std())) for n in FREE}
        post_problem = build_posterior(datasets, [p.model for p in plan],
                                       InferenceSettings(free=FREE, cross_pass=cross))  # fmt: skip
        row["evals_per_s"] = rate(post_problem.likelihood, np.random.default_rng(0))
        row["wall_s"] = wall
        out[label] = row
        print(f"{label}: " + ", ".join(f"{n} {row[n][0]:.5f} +- {row[n][1]:.6f}" for n in FREE)
              + f"; {row['evals_per_s']:.0f} evaluations/s, grid run {wall:.0f} s")  # fmt: skip
    a, b = out["per-pass sum"], out["with the cross-pass term"]
    ratio = {n: b[n][1] / a[n][1] for n in FREE}
    print("sd ratio (with / without): " + ", ".join(f"{n} {r:.3f}" for n, r in ratio.items()))
    print(json.dumps({**out, "sd_ratio": ratio}))


if __name__ == "__main__":
    main()
