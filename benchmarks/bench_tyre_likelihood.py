"""The whitened log-likelihood through a damped tyre: evaluations per second, c_u = 0 vs 1000.

The paper2021 scenario with 0.01 % noise, simulated and identified with c_u1 = c_u2 = c_u; 64
random sets per batch (EI, rhoA uniform in 0.98..1.02), median of `--repeat` batches after a
warm-up, CPU time of this process on one core (the machine may be shared). Rows:

- EI, rhoA free: the objective J, and the whitened log-likelihood: with c_u = 0 the banded
  recursion on the bridge stretch (conditioned), with c_u = 1000 the time-varying Kalman
  filter of `noise.varying` over the whole residual (docs/model.md section 9: the tyre's IIR
  filter has no finite support);
- EI, rhoA, c_u1, c_u2 free (c_u = 1000 only), fresh sets every batch (a new noise factor
  each: the sampler's case): the default, each set banded through its own tyre filters
  (`noise.tyre_banded`), against the time-varying Kalman filter per vehicle
  (``exact_vehicle_noise=True``, the path before it), with the largest difference of log L
  between the sets (the two differ by the few grid points the banded density leaves out).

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
from vbi_bayes.likelihood.whitened import WhitenedLikelihood  # noqa: E402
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
    banded = make_likelihood("whitened", p)  # each set banded through its filters
    kalman = WhitenedLikelihood(p, exact_vehicle_noise=True)  # a Kalman filter per vehicle
    same = np.c_[rng.uniform(0.98, 1.02, (n, 2)), rng.uniform(0.9, 1.1, (n, 2))]
    a, b = banded(same), kalman(same)
    gap = float(np.max(np.abs((a - a[0]) - (b - b[0]))) / np.ptp(b))
    for label, lik, repeat in (
        ("banded per set (noise.tyre_banded)", banded, args.repeat),
        ("Kalman filter per vehicle", kalman, max(2, args.repeat // 5)),
    ):

        def fresh(lik=lik):  # new sets every batch: a new filter each (the sampler's case)
            return lik(np.c_[rng.uniform(0.98, 1.02, (n, 2)), rng.uniform(0.9, 1.1, (n, 2))])

        rows.append(("c_u = 1000", "EI, rhoA, c_u1, c_u2", f"whitened, {label}",
                     rate(fresh, n, repeat)))  # fmt: skip
    print(f"log L differences between the sets, banded against Kalman: {gap:.1e} of their range")
    print("| tyre | free | evaluation | evaluations/s |\n|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:,.0f} |")
    print(json.dumps({f"{a}; {b}; {c}": round(v, 1) for a, b, c, v in rows}))


if __name__ == "__main__":
    main()
