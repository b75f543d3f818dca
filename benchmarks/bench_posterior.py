"""Time the 7-parameter posterior of the paper problem to convergence (issue 4 benchmark).

EI_1..EI_6 and rhoA free, 0.01 % uniform sensor noise, whitened likelihood (sigma
marginalised), the emcee engine (K = 4 independent ensembles) with the DE / DE-snooker mix,
walkers started around the MAP, stopped once the verdict's checks pass (chain longer than 50
autocorrelation times, R-hat across ensembles < 1.01, no stuck walker). Last line: JSON.
"""

from __future__ import annotations

import dataclasses
import json
import time

from vbi_bayes.config import load_model
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.run import sample_posterior
from vbi_bayes.posterior.settings import InferenceSettings, sampler_settings
from vbi_bayes.simulation import simulate

FREE = ("EI_1", "EI_2", "EI_3", "EI_4", "EI_5", "EI_6", "rhoA")


def main() -> None:
    t0 = time.perf_counter()
    model = load_model("paper2021")
    noisy = dataclasses.replace(model.measurement, noise_percent=0.01)
    ds = simulate(model, warn=False).to_dataset(noisy)
    settings = InferenceSettings(free=FREE, priors={n: "uniform:0.5:1.5" for n in FREE})
    post = build_posterior(ds, model, settings)
    # stop = "tau": the rule this benchmark measures (the default is now the precision rule;
    # benchmarks/bench_time_to_posterior.py times the new defaults)
    sampler = sampler_settings(settings, nwalkers=32, max_steps=20000, min_steps=1000,
                               check_interval=250, progress=False, stop="tau")  # fmt: skip
    # the plain ensemble sampler (K = 4 ensembles by default): this posterior is unimodal
    tree = sample_posterior(post, sampler, model=model, sampler="emcee")
    wall = time.perf_counter() - t0
    tau = json.loads(tree.attrs["tau"])
    steps = json.loads(tree.attrs["steps"])
    print(f"{'parameter':>10} {'tau':>8}")
    for k, v in tau.items():
        print(f"{k:>10} {v:8.1f}")
    result = {
        "wall_s": round(wall, 1),
        "sampler_wall_s": round(float(tree.attrs["wall_s"]), 1),
        "evaluations": int(tree.attrs["evaluations"]),
        "steps": steps[0],
        "walkers": 32,
        "ensembles": int(tree.attrs["n_ensembles"]),
        "max_tau": round(max(tau.values()), 1),
        "chain_over_max_tau": round(steps[0] / max(tau.values()), 1),
        "converged": bool(int(tree.attrs["converged"])),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
