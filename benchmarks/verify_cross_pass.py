"""What the cross-pass road term adds to a two-pass posterior, and what it costs (issue 11).

Two passes of the paper vehicle over the paper bridge at 10 and 12.5 m/s, 0.01 % uniform
noise (each pass its own level), EI and rhoA free, sampled two ways: both every 1 cm
(`simulate --dx 0.01`: dt 1 ms and 0.8 ms, one spatial grid) and both every 1 ms (1 cm and
1.25 cm: pass 2's road is interpolated at pass 1's positions). For each, the posterior of
the summed per-pass likelihoods and that with the cross-pass term (`[inference] cross_pass =
true`), both by the grid engine (exact on its grid), side by side: means, sds and their
ratio; then the cost of each log-likelihood per set (batches of 64, one process). Last line:
JSON.

    python benchmarks/verify_cross_pass.py
"""

from __future__ import annotations

import json
import time

import numpy as np

import vbi_bayes as vb
from vbi_bayes.campaign import plan_campaign, uniform_passes
from vbi_bayes.config import model_to_dict, parse_model
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.settings import InferenceSettings

FREE = ("EI", "rhoA")


def rate(likelihood, rng: np.random.Generator) -> float:
    """Log-likelihood evaluations per second, batches of 64 near the truth."""
    likelihood(np.ones((64, 2)))  # warm
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < 5.0:
        likelihood(1.0 + 0.002 * rng.standard_normal((64, 2)))
        n += 64
    return n / (time.perf_counter() - t0)


def _noise_free(model):
    d = model_to_dict(model)
    d["measurement"]["noise_percent"] = 0.0
    return parse_model(d)


def compare(model, dx: float | None) -> dict:
    """Both posteriors and costs for passes sampled every dx metres (None: every dt)."""
    plan = plan_campaign(model, uniform_passes(2, (10.0, 12.5)), seed=11, dx=dx)
    datasets = [vb.simulate(p.model) for p in plan]
    out: dict = {}
    for label, cross in (("per-pass sum", False), ("with the cross-pass term", True)):
        t0 = time.perf_counter()
        tree = vb.sample(datasets, free=list(FREE), sampler="grid", cross_pass=cross,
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
    # What the road interpolation and the map's discretisation leave in d at the truth: the
    # contrasts of noise-free passes against those of the noisy ones.
    rms = []
    for noisy in (True, False):
        data = datasets if noisy else [vb.simulate(_noise_free(p.model)) for p in plan]
        settings = InferenceSettings(free=FREE, cross_pass=True)
        term = build_posterior(data, [p.model for p in plan], settings).likelihood.cross_pass
        ((_, d),) = term.contrasts([np.ones((1, 2))] * 2)
        rms.append(float(np.sqrt(np.mean(d[0][0] ** 2))))
    out["d_rms_m"] = {"noisy": rms[0], "noise_free": rms[1]}
    print(f"road contrast d at the truth: rms {rms[0]:.3g} m with noise, {rms[1]:.3g} m without")
    a, b = out["per-pass sum"], out["with the cross-pass term"]
    out["sd_ratio"] = {n: b[n][1] / a[n][1] for n in FREE}
    print("sd ratio (with / without): "
          + ", ".join(f"{n} {r:.3f}" for n, r in out["sd_ratio"].items()))  # fmt: skip
    return out


def main() -> None:
    model = vb.load_model("paper2021", ["measurement.noise_percent=0.01"])
    out = {}
    for label, dx in (("one grid (dx 1 cm)", 0.01), ("time-sampled (dt 1 ms)", None)):
        print(f"-- {label}")
        out[label] = compare(model, dx)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
