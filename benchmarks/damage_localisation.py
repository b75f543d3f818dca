"""Feasibility of damage localisation from one pass or many: MAP and Laplace approximation.

The bridge of `damage_example` (20 % of EI lost over 6.5..8.5 m, 10 % over 14.5..15.5 m) on
`--elements` elements (the simulator gives the cut elements their flexibility-weighted EI),
passes at speeds spread over 8..14 m/s with 0.01 % noise, identified with per-element EI
multipliers EI_1..EI_n against the *intact* nominal model, whitened likelihood, sigma
marginalised per pass, flat prior. For 1 and for `--passes` passes it finds the MAP
(L-BFGS-B, central-difference gradients, batched) and the Laplace covariance (inverse of the
finite-difference Hessian of -log L at the MAP), and prints per element the true reduction,
the estimated one +- sd and the Gaussian P(reduction > 5 %). Shared machine; one run.

This is not a calibrated posterior (the engines of the sampler are the place for that); it
shows how far a Gaussian picture of the per-element posterior is from the issue's target.

    python benchmarks/damage_localisation.py [--elements 16] [--passes 5] [--noise 0.01]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import scipy.optimize
import scipy.stats

from vbi_bayes.campaign import parse_speeds, plan_campaign, uniform_passes
from vbi_bayes.config import load_model
from vbi_bayes.likelihood.multipass import MultiPassLikelihood, problems_from_datasets
from vbi_bayes.posterior.damage_map import true_reductions
from vbi_bayes.simulation import simulate


def laplace(loglike: MultiPassLikelihood, n: int, step: float = 1e-3):
    """MAP and Laplace covariance of a flat-prior posterior over n multipliers."""

    def neg_and_grad(x):
        sets = np.vstack([x, x + step * np.eye(n), x - step * np.eye(n)])
        values = -loglike(sets)
        return values[0], (values[1 : n + 1] - values[n + 1 :]) / (2 * step)

    res = scipy.optimize.minimize(neg_and_grad, np.ones(n), jac=True, method="L-BFGS-B",
                                  bounds=[(0.3, 1.7)] * n)  # fmt: skip
    x = res.x
    # Hessian by central differences, all sets of one pass in one batch.
    e = step * np.eye(n)
    sets = [x]
    for i in range(n):
        for j in range(i, n):
            sets += [x + e[i] + e[j], x + e[i] - e[j], x - e[i] + e[j], x - e[i] - e[j]]
    values = -loglike(np.array(sets))
    H = np.zeros((n, n))
    k = 1
    for i in range(n):
        for j in range(i, n):
            pp, pm, mp, mm = values[k : k + 4]
            H[i, j] = H[j, i] = (pp - pm - mp + mm) / (4 * step**2)
            k += 4
    cov = np.linalg.inv(H)
    return x, cov, res


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--elements", type=int, default=16)
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("--noise", type=float, default=0.01)
    args = parser.parse_args()
    n = args.elements
    truth_model = load_model(
        "damage_example",
        [f"bridge.n_elements={n}", f"measurement.noise_percent={args.noise!r}"],
    )
    nominal = load_model("paper2021", [f"bridge.n_elements={n}"])  # intact: no damage
    plan = plan_campaign(truth_model, uniform_passes(args.passes,
                         parse_speeds("8:14", args.passes)), seed=5)  # fmt: skip
    data = [simulate(p.model, warn=False).to_dataset() for p in plan]
    free = [f"EI_{i}" for i in range(1, n + 1)]
    problems = problems_from_datasets(data, free, model=nominal)
    delta = true_reductions(truth_model.bridge)
    results = {}
    truth = 1.0 - delta
    for k in sorted({1, args.passes}):
        t0 = time.perf_counter()
        loglike = MultiPassLikelihood.from_problems(problems[:k])
        x, cov, res = laplace(loglike, n)
        # How Gaussian is it? The log-likelihood drop from the MAP to the truth, actual and as
        # the Laplace quadratic predicts it (equal for a Gaussian posterior).
        drop = float(loglike(x[None])[0] - loglike(truth[None])[0])
        quadratic = float(0.5 * (truth - x) @ np.linalg.solve(cov, truth - x))
        sd = np.sqrt(np.clip(np.diag(cov), 0, None))
        est = 1 - x
        p_damaged = scipy.stats.norm.cdf((est - 0.05) / np.where(sd > 0, sd, np.inf))
        elapsed = time.perf_counter() - t0
        print(f"\n{k} pass(es), {n} elements, {args.noise} % noise: MAP in {res.nit} iterations,"
              f" {elapsed:.1f} s; log L(MAP) - log L(truth) = {drop:.1f}, Laplace quadratic "
              f"{quadratic:.1f}")  # fmt: skip
        print(f"{'element':>7} {'x (m)':>7} {'true red.':>9} {'est. red.':>9} {'sd':>8} "
              f"{'P(>5%)':>7}")  # fmt: skip
        h = truth_model.bridge.element_length
        for j in range(n):
            print(f"{j + 1:7d} {(j + 0.5) * h:7.2f} {delta[j]:9.3f} {est[j]:9.3f} {sd[j]:8.3f} "
                  f"{p_damaged[j]:7.2f}")  # fmt: skip
        results[k] = {
            "estimated_reduction": est.tolist(),
            "sd": sd.tolist(),
            "p_damaged_gaussian": p_damaged.tolist(),
            "seconds": elapsed,
            "loglike_drop_map_to_truth": drop,
            "laplace_quadratic_drop": quadratic,
        }
    print(json.dumps({"damage_localisation": {"elements": n, "noise_percent": args.noise,
                                              "true_reduction": delta.tolist(),
                                              "passes": results}}))  # fmt: skip


if __name__ == "__main__":
    main()
