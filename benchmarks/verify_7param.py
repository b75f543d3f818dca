"""Cross-check of two posterior engines beyond a grid (issue 7, point 6).

The 7-parameter posterior of the paper problem: EI_1..EI_6 (uniform 0.5..1.5) and rhoA
(uniform 0.5..3, wide enough to hold the secondary rhoA modes), 0.1 % uniform sensor noise,
whitened likelihood (sigma marginalised). Engines pt (parallel tempering, started from the
prior) and dynesty (nested sampling) run independently; the script prints, per engine, the
5/50/95 % quantiles with their Monte Carlo standard errors, the mass outside the main rhoA mode
and dynesty's log Z, and whether the engines agree: quantiles within 4 combined MC standard
errors, the outside mass within 3 (or 1.5 percentage points). Last line: one JSON object.

Main rhoA mode: rhoA between the midpoints to the neighbouring local maxima of the
log-likelihood along rhoA, the EI at those of the best point either engine found.
MC errors: for pt the effective sample size of arviz (per quantile, across the cold walkers),
for dynesty Kish's ESS of the weights; a quantile's error is half the spread of the quantiles
at q -+ sqrt(q (1 - q) / ESS).

    python benchmarks/verify_7param.py [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time

import arviz_stats as azs
import numpy as np

import vbi_bayes.samplers.dynesty  # noqa: F401  (registers the engine)
import vbi_bayes.samplers.pt  # noqa: F401
from vbi_bayes.config import load_model
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.samplers import SAMPLERS, SamplerResult, Target
from vbi_bayes.simulation import simulate

FREE = ("EI_1", "EI_2", "EI_3", "EI_4", "EI_5", "EI_6", "rhoA")
PROBS = (0.05, 0.5, 0.95)
# Tuned to converge well inside 10 minutes per engine on 2 cores (issue 7, point 8).
PT_OPTIONS = {"nwalkers": 16, "ntemps": 8, "min_steps": 2000, "max_steps": 5000,
              "check_interval": 250}  # fmt: skip
DYNESTY_OPTIONS = {"nlive": 500, "dlogz": 0.1}
QUICK = {"pt": {"nwalkers": 16, "ntemps": 8, "min_steps": 400, "max_steps": 400},
         "dynesty": {"nlive": 100, "dlogz": 1.0}}  # fmt: skip


def paper_target(noise_percent: float, free: tuple[str, ...] = FREE) -> Target:
    """Simulated paper2021 crossing at `noise_percent` uniform noise, whitened likelihood,
    rhoA uniform 0.5..3 and the default priors (uniform 0.5..1.5) for the others."""
    model = load_model("paper2021")
    measurement = dataclasses.replace(model.measurement, noise_percent=noise_percent)
    ds = simulate(model, warn=False).to_dataset(measurement)
    settings = InferenceSettings(free=free, priors={"rhoA": "uniform:0.5:3"})
    post = build_posterior(ds, model, settings)
    fingerprint = {"data": f"paper2021 noise {noise_percent} %", "free": list(free)}
    return Target(post.likelihood, post.priors, fingerprint)


def weighted_quantiles(values: np.ndarray, weights: np.ndarray, probs) -> np.ndarray:
    order = np.argsort(values)
    cdf = np.cumsum(weights[order])
    cdf /= cdf[-1]
    return np.interp(probs, cdf - 0.5 * weights[order] / weights.sum(), values[order])


@dataclasses.dataclass
class Summary:
    quantiles: dict[str, list[float]]
    quantile_se: dict[str, list[float]]
    outside: float
    outside_se: float


def _points(result: SamplerResult, names) -> tuple[np.ndarray, np.ndarray]:
    """(values (n, ndim), weights (n,)): the weighted originals if any, else the draws."""
    if result.weighted is not None:
        w = result.weighted
        return np.column_stack([w[n].values for n in names]), w["weight"].values
    flat = result.draws.reshape(-1, result.draws.shape[-1])
    return flat, np.full(len(flat), 1.0 / len(flat))


def summarise(result: SamplerResult, names, main: tuple[float, float]) -> Summary:
    values, weights = _points(result, names)
    kish = 1.0 / np.sum(np.square(weights / weights.sum()))
    j = names.index("rhoA")
    quantiles, ses = {}, {}
    for i, name in enumerate(names):
        qs, se = [], []
        for q in PROBS:
            if result.weighted is not None:
                ess = kish
            else:
                ess = float(azs.ess(result.draws[..., i], method="quantile", prob=q))
            d = math.sqrt(q * (1 - q) / ess)
            lo, mid, hi = weighted_quantiles(
                values[:, i], weights, [max(q - d, 0), q, min(q + d, 1)]
            )
            qs.append(float(mid))
            se.append(float(0.5 * (hi - lo)))
        quantiles[name], ses[name] = qs, se
    outside = (values[:, j] < main[0]) | (values[:, j] > main[1])
    p = float(np.sum(weights[outside]) / weights.sum())
    if result.weighted is not None:
        ess = kish
    else:
        flag = ((result.draws[..., j] < main[0]) | (result.draws[..., j] > main[1])).astype(float)
        ess = float(azs.ess(flag, method="mean")) if 0 < flag.mean() < 1 else flag.size
    return Summary(quantiles, ses, p, math.sqrt(p * (1 - p) / ess))


def main_mode(target: Target, results: list[SamplerResult]) -> tuple[float, float, float]:
    """(lower, upper, peak) rhoA of the main mode: midpoints to the neighbouring local maxima
    of the log-likelihood along rhoA, the other parameters at the best point found."""
    best = max(
        ((r.draws[np.unravel_index(np.argmax(r.log_likelihood), r.log_likelihood.shape)],
          r.log_likelihood.max()) for r in results),
        key=lambda pair: pair[1],
    )[0]  # fmt: skip
    j = target.names.index("rhoA")
    lo, hi = target.priors["rhoA"].support
    grid = np.linspace(lo, hi, 1001)
    theta = np.repeat(best[None], len(grid), axis=0)
    theta[:, j] = grid
    ll = target.log_likelihood(theta)
    peaks = [i for i in range(1, len(grid) - 1) if ll[i] >= ll[i - 1] and ll[i] >= ll[i + 1]]
    top = max(peaks, key=lambda i: ll[i])
    left = [p for p in peaks if p < top]
    right = [p for p in peaks if p > top]
    lower = 0.5 * (grid[left[-1]] + grid[top]) if left else lo
    upper = 0.5 * (grid[right[0]] + grid[top]) if right else hi
    return float(lower), float(upper), float(grid[top])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny settings (a smoke test)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    t0 = time.perf_counter()
    target = paper_target(0.1)
    build_s = time.perf_counter() - t0
    results = {}
    for name, options in (("pt", PT_OPTIONS), ("dynesty", DYNESTY_OPTIONS)):
        engine = SAMPLERS[name]
        settings = engine.settings(QUICK[name] if args.quick else options)
        results[name] = engine.run(target, settings, seed=args.seed, progress=False)
        r = results[name]
        print(f"{name}: {r.wall_s:.0f} s, {r.evaluations} evaluations, converged {r.converged} "
              f"{r.checks}")  # fmt: skip
        for line in r.warnings:
            print(f"  warning: {line}")
    lower, upper, peak = main_mode(target, list(results.values()))
    print(f"main rhoA mode: [{lower:.4f}, {upper:.4f}], peak {peak:.4f}")
    summaries = {name: summarise(r, target.names, (lower, upper)) for name, r in results.items()}
    pt, dy = summaries["pt"], summaries["dynesty"]
    print(f"{'parameter':>9} {'q':>5} {'pt':>19} {'dynesty':>19} {'z':>6}")
    worst_z = 0.0
    for name in target.names:
        for k, q in enumerate(PROBS):
            a, sa = pt.quantiles[name][k], pt.quantile_se[name][k]
            b, sb = dy.quantiles[name][k], dy.quantile_se[name][k]
            z = abs(a - b) / math.hypot(sa, sb)
            worst_z = max(worst_z, z)
            print(f"{name:>9} {q:5.2f} {a:10.5f}+-{sa:.5f} {b:10.5f}+-{sb:.5f} {z:6.2f}")
    quantiles_agree = worst_z < 4.0
    diff = abs(pt.outside - dy.outside)
    mass_agree = diff <= max(3 * math.hypot(pt.outside_se, dy.outside_se), 0.015)
    print(f"mass outside the main rhoA mode: pt {pt.outside:.4f}+-{pt.outside_se:.4f}, "
          f"dynesty {dy.outside:.4f}+-{dy.outside_se:.4f}: agree {mass_agree}")  # fmt: skip
    facts = results["dynesty"].facts
    print(f"dynesty log Z = {facts['log_z']:.2f} +- {facts['log_z_err']:.2f}")
    print(f"quantiles agree within 4 MC standard errors: {quantiles_agree} "
          f"(largest z {worst_z:.2f})")  # fmt: skip
    out = {
        "noise_percent": 0.1,
        "build_s": round(build_s, 1),
        "main_mode": [round(lower, 4), round(upper, 4)],
        "quantiles_agree": quantiles_agree,
        "largest_quantile_z": round(worst_z, 2),
        "outside_mass": {"pt": round(pt.outside, 4), "dynesty": round(dy.outside, 4)},
        "outside_mass_agree": mass_agree,
        "log_z": round(facts["log_z"], 3),
        "log_z_err": round(facts["log_z_err"], 3),
        **{
            f"{name}_{key}": value
            for name, r in results.items()
            for key, value in (
                ("wall_s", round(r.wall_s, 1)),
                ("evaluations", r.evaluations),
                ("converged", r.converged),
            )
        },
        "pt_swap_acceptance_min": round(results["pt"].facts["swap_acceptance_min"], 3),
        "pt_chain_over_tau": results["pt"].facts["chain_over_tau"],
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
