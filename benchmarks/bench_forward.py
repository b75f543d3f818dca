"""Forward simulation of the paper scenario (8 s at dt = 1 ms), both couplings.

Times `simulate(model)` for the preset paper2021: the first call of the process ("cold":
numba compiles the kernels or loads them from its cache, plus NumPy warm-up), then the median
of 5 timed runs per coupling after a warm-up run. Prints a table, then as the last line one
JSON object (seconds).

    python benchmarks/bench_forward.py [--repeat N]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import time

from vbi_bayes.config import load_model
from vbi_bayes.simulation import simulate


def with_coupling(model, coupling):
    return dataclasses.replace(
        model, scenario=dataclasses.replace(model.scenario, coupling=coupling)
    )


def timed(model) -> tuple[float, object]:
    t0 = time.perf_counter()
    sim = simulate(model, warn=False)
    return time.perf_counter() - t0, sim


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="timed runs per coupling")
    args = parser.parse_args()

    base = load_model("paper2021")
    cold_s, _ = timed(with_coupling(base, "monolithic"))  # first call in this process
    cold_it_s, _ = timed(with_coupling(base, "iterative"))
    result: dict[str, object] = {
        "cold_s": round(cold_s, 4),
        "cold_iterative_s": round(cold_it_s, 4),
    }
    rows = []
    for coupling in ("monolithic", "iterative"):
        model = with_coupling(base, coupling)
        timed(model)  # warm-up
        runs = [timed(model) for _ in range(args.repeat)]
        times = [t for t, _ in runs]
        sim = runs[-1][1]
        median = statistics.median(times)
        result[f"{coupling}_s"] = round(median, 4)
        iters = sim.response.iterations
        if coupling == "iterative":
            result["iterations_mean"] = round(float(iters.mean()), 4)
            result["iterations_max"] = int(iters.max())
        result["steps"] = int(sim.time.size)
        rows.append((coupling, median, min(times), max(times), float(iters.mean())))

    print(
        f"paper2021: {result['steps']} steps of {base.scenario.dt:g} s, "
        f"{base.bridge.n_elements} beam elements, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs"
    )
    print(f"{'coupling':<12}{'median s':>10}{'min s':>10}{'max s':>10}{'iter/step':>11}")
    for coupling, median, lo, hi, it in rows:
        print(f"{coupling:<12}{median:>10.4f}{lo:>10.4f}{hi:>10.4f}{it:>11.2f}")
    print(
        f"cold first call (compile or cache load): monolithic {cold_s:.3f} s, "
        f"iterative {cold_it_s:.3f} s"
    )
    print(f"goal: monolithic < 1 s: {'met' if result['monolithic_s'] < 1.0 else 'NOT met'}")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
