"""Cost of the multi-pass log-likelihood against the sum of its passes, and beside J.

For each mesh (`--elements`, default 16 and 32) and number of passes (`--passes`, default 1,
5, 10; speeds spread over 8..14 m/s, 0.01 % noise, the paper scenario), with the per-element
EI multipliers EI_1..EI_n free, it times on batches of `--sets` parameter sets (median of
`--repeat` calls after a warm-up):

- `MultiPassLikelihood` (whitened, sigma marginalised per pass) over all passes;
- the baseline: each pass's own `Likelihood` called alone, the times summed;
- J of the first pass (`InverseProblem.objective`), for scale;
- with `--cross-pass` (from 2 passes): the cross-pass road term over the same passes (each
  pass's white plug-in sd; time-sampled, so pass k's road is interpolated at pass 1's
  positions), its set-up (the multi-rate filter's gains) and its call.

Prints a table and, as the last line, one JSON object. Shared machine: rerun quietly for
figures.

    python benchmarks/bench_multipass.py [--elements 16 32] [--passes 1 5 10] [--sets 64]
                                         [--cross-pass]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable

import numpy as np

from vbi_bayes.campaign import parse_speeds, plan_campaign, uniform_passes
from vbi_bayes.config import load_model
from vbi_bayes.likelihood.base import white_noise_sd
from vbi_bayes.likelihood.cross_pass import CrossPassTerm
from vbi_bayes.likelihood.multipass import MultiPassLikelihood, problems_from_datasets
from vbi_bayes.simulation import simulate


def median_time(fn: Callable[[], object], repeat: int) -> float:
    fn()  # warm-up (numba compilation or cache load, first-call set-up)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--elements", type=int, nargs="+", default=[16, 32])
    parser.add_argument("--passes", type=int, nargs="+", default=[1, 5, 10])
    parser.add_argument("--sets", type=int, default=64)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--cross-pass", action="store_true", help="time the cross-pass term")
    args = parser.parse_args()
    rows = []
    most = max(args.passes)
    for n in args.elements:
        model = load_model(
            "paper2021", [f"bridge.n_elements={n}", "measurement.noise_percent=0.01"]
        )
        plan = plan_campaign(model, uniform_passes(most, parse_speeds("8:14", most)), seed=1)
        data = [simulate(p.model, warn=False).to_dataset() for p in plan]
        free = [f"EI_{i}" for i in range(1, n + 1)]
        problems = problems_from_datasets(data, free)
        theta = np.random.default_rng(0).uniform(0.9, 1.1, (args.sets, n))
        t_J = median_time(lambda: problems[0].objective(theta), args.repeat)  # noqa: B023
        for k in args.passes:
            joint = MultiPassLikelihood.from_problems(problems[:k])
            t_joint = median_time(lambda: joint(theta), args.repeat)  # noqa: B023
            t_alone = sum(
                median_time(lambda lik=lik: lik(theta), args.repeat)  # noqa: B023
                for lik in joint.passes
            )
            rows.append({"elements": n, "passes": k, "sets": args.sets, "multipass_s": t_joint,
                         "sum_of_passes_s": t_alone, "ratio": t_joint / t_alone,
                         "J_one_pass_s": t_J})  # fmt: skip
            r = rows[-1]
            cross = ""
            if args.cross_pass and k > 1:
                t0 = time.perf_counter()
                sds = [white_noise_sd(lik) for lik in joint.passes]
                term = CrossPassTerm(problems[:k], sds)
                r["cross_pass_setup_s"] = time.perf_counter() - t0
                r["cross_pass_s"] = median_time(lambda: term([theta] * k), args.repeat)  # noqa: B023
                cross = (f"; cross-pass term {r['cross_pass_s'] * 1e3:8.1f} ms "
                         f"(set-up {r['cross_pass_setup_s']:.1f} s)")  # fmt: skip
            print(f"{n:3d} elements, {k:2d} passes: multi-pass {t_joint * 1e3:8.1f} ms, "
                  f"sum of passes {t_alone * 1e3:8.1f} ms (ratio {r['ratio']:.2f}), "
                  f"J of one pass {t_J * 1e3:7.1f} ms, per {args.sets} sets{cross}")  # fmt: skip
    print(json.dumps({"bench_multipass": rows}))


if __name__ == "__main__":
    main()
