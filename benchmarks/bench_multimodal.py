"""Wall time and likelihood evaluations to a converged posterior, per engine (issue 7, point 8).

Cases: ``1d``, rhoA alone free, 0.3 % uniform noise (the case whose exact posterior puts about
10 % of its mass outside the main rhoA mode); ``7param``, EI_1..EI_6 and rhoA free at 0.1 %
noise (the cross-check of benchmarks/verify_7param.py). rhoA uniform 0.5..3, EI uniform
0.5..1.5, whitened likelihood. Each engine runs with the settings below from the prior (no
start points) and reports whether its own checks passed, and the mass it puts outside the main
rhoA mode (as verify_7param defines it). Engines that are not installed on this branch, and
the grid beyond two parameters, get a marked empty slot. Goal: the 7-parameter posterior in
under 10 minutes on 2 cores. Last line: one JSON object.

    python benchmarks/bench_multimodal.py [--cases 1d 7param] [--engines emcee pt dynesty grid]
"""

from __future__ import annotations

import argparse
import json
import time

from verify_7param import DYNESTY_OPTIONS, FREE, PT_OPTIONS, main_mode, paper_target, summarise

import vbi_bayes.samplers.dynesty  # noqa: F401  (registers the engine)
import vbi_bayes.samplers.pt  # noqa: F401
from vbi_bayes.samplers import SAMPLERS

CASES = {"1d": (0.3, ("rhoA",)), "7param": (0.1, FREE)}
OPTIONS = {
    "1d": {
        "emcee": {},
        "pt": {"nwalkers": 16, "ntemps": 8, "min_steps": 1000, "max_steps": 10000},
        "dynesty": {"nlive": 500, "dlogz": 0.1},
        "grid": {},
    },
    "7param": {"emcee": {}, "pt": PT_OPTIONS, "dynesty": DYNESTY_OPTIONS},
}


def bench(case: str, engine_name: str, seed: int) -> dict:
    noise, free = CASES[case]
    engine = SAMPLERS.get(engine_name)
    if engine is None:
        return {"slot": "engine not available on this branch"}
    if engine_name == "grid" and len(free) > 2:
        return {"slot": "n/a: the grid takes one or two free parameters"}
    target = paper_target(noise, free)
    settings = engine.settings(OPTIONS[case].get(engine_name, {}))
    t0 = time.perf_counter()
    result = engine.run(target, settings, seed=seed, progress=False)
    wall = time.perf_counter() - t0
    lower, upper, _ = main_mode(target, [result])
    outside = summarise(result, target.names, (lower, upper))
    return {
        "wall_s": round(wall, 1),
        "evaluations": result.evaluations,
        "converged": result.converged,
        "checks": result.checks,
        "outside_main_mode": round(outside.outside, 4),
        "outside_se": round(outside.outside_se, 4),
        **({"log_z": round(result.facts["log_z"], 2)} if "log_z" in result.facts else {}),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--engines", nargs="+", default=["emcee", "pt", "dynesty", "grid"])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out: dict[str, dict] = {}
    for case in args.cases:
        out[case] = {}
        for name in args.engines:
            row = bench(case, name, args.seed)
            out[case][name] = row
            if "slot" in row:
                print(f"{case:>7} {name:>8}  -- {row['slot']}")
            else:
                print(f"{case:>7} {name:>8} {row['wall_s']:8.1f} s {row['evaluations']:>9} "
                      f"evaluations  converged {row['converged']}  outside main rhoA mode "
                      f"{row['outside_main_mode']:.4f} +- {row['outside_se']:.4f}")  # fmt: skip
    print(json.dumps(out))


if __name__ == "__main__":
    main()
