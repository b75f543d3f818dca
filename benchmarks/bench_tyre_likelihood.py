"""The whitened log-likelihood through a damped tyre: evaluations per second, c_u = 0 vs 1000.

The paper2021 scenario with 0.01 % noise, simulated and identified with c_u1 = c_u2 = c_u; 64
random sets per batch (EI, rhoA uniform in 0.98..1.02), median of `--repeat` batches after a
warm-up, CPU time of this process on one core (the machine may be shared). Rows:

- EI, rhoA free: the objective J, and the whitened log-likelihood: with c_u = 0 the banded
  recursion on the bridge stretch (conditioned), with c_u = 1000 the time-varying Kalman
  filter of `noise.varying` over the whole residual (docs/model.md section 9: the tyre's IIR
  filter has no finite support);
- EI, rhoA, c_u1, c_u2 free (c_u = 1000 only): one Kalman filter per vehicle, fresh sets
  every batch (a new filter each: the sampler's worst case) and the same batch again (cached).

    python benchmarks/bench_tyre_likelihood.py [--batch 64] [--repeat 10]
"""

from __future__ import annotations

import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from vbi_bayes.config import load_model, model_to_dict, parse_model  # noqa: E402
from vbi_bayes.identify.inverse import InverseProblem, Measurement  # noqa: E402
from vbi_bayes.likelihood import make_likelihood  # noqa: E402
from vbi_bayes.simulation import simulate  # noqa: E402


def rate(fn, n: int, repeat: int) -> float:
    """Median evaluations per second of fn over `repeat` calls of n sets."""
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return n / statistics.median(times)


def problems(cu: float, free):
    d = model_to_dict(load_model("paper2021"))
    d["vehicle"].update(c_u1=cu, c_u2=cu)
    d["measurement"]["noise_percent"] = 0.01
    m = parse_model(d)
    sim = simulate(m, warn=False)
    meas = Measurement.from_dataset(sim.to_dataset(), sim.vehicle.dof_names)
    return InverseProblem(meas, m, free)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--repeat", type=int, default=10)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    n, rows = args.batch, []
    for cu in (0.0, 1000.0):
        p = problems(cu, ["EI", "rhoA"])
        lik = make_likelihood("whitened", p)
        theta = rng.uniform(0.98, 1.02, (n, 2))
        lik(theta), p.objective(theta)  # warm-up (compilation)
        rows.append((f"c_u = {cu:g}", "EI, rhoA", "J",
                     rate(lambda p=p, t=theta: p.objective(t), n, args.repeat)))  # fmt: skip
        path = "time-varying Kalman" if lik.damped_tyres else "banded, conditioned"
        rows.append((f"c_u = {cu:g}", "EI, rhoA", f"whitened ({path})",
                     rate(lambda f=lik, t=theta: f(t), n, args.repeat)))  # fmt: skip
    p = problems(1000.0, ["EI", "rhoA", "c_u1", "c_u2"])
    lik = make_likelihood("whitened", p)

    def fresh():
        return lik(np.c_[rng.uniform(0.98, 1.02, (n, 2)), rng.uniform(0.9, 1.1, (n, 2))])

    same = np.c_[rng.uniform(0.98, 1.02, (n, 2)), rng.uniform(0.9, 1.1, (n, 2))]
    lik(same)
    rows.append(("c_u = 1000", "EI, rhoA, c_u1, c_u2", "whitened, fresh sets (a filter each)",
                 rate(fresh, n, max(2, args.repeat // 5))))  # fmt: skip
    rows.append(("c_u = 1000", "EI, rhoA, c_u1, c_u2", "whitened, the same sets (cached)",
                 rate(lambda: lik(same), n, args.repeat)))  # fmt: skip
    print("| tyre | free | evaluation | evaluations/s |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:,.0f} |")
    print(json.dumps({f"{a}; {b}; {c}": round(v, 1) for a, b, c, v in rows}))


if __name__ == "__main__":
    main()
