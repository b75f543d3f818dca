"""The whitened log-likelihood against J, evaluations per second on one core, batches of 64.

The paper2021 scenario with 0.01 % noise; EI and rhoA free (bridge only), 64 random sets
uniform in 0.98..1.02 per batch. Times, median (and best) of `--repeat` batches after a
warm-up: the objective J, the whitened log-likelihood (sigma marginalised), and as the
baseline in the same run the previous implementation of the log-likelihood (the full
residual, then a Kalman filter set by set over the 13 integrator states,
`kalman_reference.KalmanNoiseModel`). Prints a table and the largest difference between the
two log-likelihoods, then as the last line one JSON object.

    python benchmarks/bench_likelihood.py [--batch 64] [--repeat 50]
"""

from __future__ import annotations

import os

# One core: set before NumPy / numba are imported.
for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from vbi_bayes.config import load_model, model_to_dict, parse_model  # noqa: E402
from vbi_bayes.identify.inverse import InverseProblem, Measurement  # noqa: E402
from vbi_bayes.inference.kalman_reference import KalmanNoiseModel  # noqa: E402
from vbi_bayes.inference.likelihood import make_likelihood  # noqa: E402
from vbi_bayes.simulate import simulate  # noqa: E402


def rate(fn, n: int, repeat: int) -> tuple[float, float]:
    """(median, best) evaluations per second of fn over `repeat` calls of n sets."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return n / statistics.median(times), n / min(times)


class PreviousWhitened:
    """The log-likelihood as computed before the banded filter (the baseline)."""

    def __init__(self, problem: InverseProblem):
        self.problem = problem
        self.model = KalmanNoiseModel(problem, problem.vehicle)
        pts = problem.bridge_points
        fixed = problem.residual(problem.space.nominal()[None, :])[0]
        self.model.condition_on(fixed, int(pts[0]), int(pts[-1]) + 1)

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        e = self.problem.residual(theta)
        Q = self.model.mahalanobis(np.nan_to_num(e, nan=0.0))
        Q[~np.all(np.isfinite(e), axis=1)] = np.inf
        n = self.model.n
        out = -0.5 * n * np.log(Q) - 0.5 * self.model.logdet - 0.5 * n * np.log(2 * np.pi)
        return np.where(np.isfinite(out), out, -np.inf)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--repeat", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    d = model_to_dict(load_model("paper2021"))
    d["measurement"]["noise_percent"] = 0.01
    model = parse_model(d)
    sim = simulate(model, warn=False)
    meas = Measurement.from_dataset(sim.to_dataset(), list(sim.vehicle.dof_names))
    problem = InverseProblem(meas, model, ["EI", "rhoA"])
    rng = np.random.default_rng(args.seed)
    theta = rng.uniform(0.98, 1.02, size=(args.batch, 2))
    loglike = make_likelihood("whitened", problem)
    previous = PreviousWhitened(problem)
    for fn in (problem.objective, loglike, previous):  # warm-up: compilation or cache load
        fn(theta)
    new, old = loglike(theta), previous(theta)
    diff = float(np.max(np.abs(new - old)))
    n = args.batch
    rows = {
        "J (objective)": rate(lambda: problem.objective(theta), n, args.repeat),
        "whitened log-likelihood": rate(lambda: loglike(theta), n, args.repeat),
        "previous whitened (baseline)": rate(lambda: previous(theta), n, max(args.repeat // 5, 3)),
    }
    print(f"paper2021, 0.01 % noise, EI and rhoA free, batch {n}; {meas.n_steps} samples, "
          f"{problem.x.size} grid points, {problem.bridge_points.size} on the bridge")  # fmt: skip
    print(f"one core; {platform.processor() or '?'}; python {platform.python_version()}")
    print(f"{'':<32}{'median evals/s':>16}{'best evals/s':>14}")
    for label, (med, best) in rows.items():
        print(f"{label:<32}{med:>16.0f}{best:>14.0f}")
    print(
        f"log-likelihood, new vs previous: max |difference| {diff:.2e} (values about "
        f"{np.median(new):.6g}); relative {diff / np.abs(np.median(new)):.1e}"
    )
    med = {k: v[0] for k, v in rows.items()}
    print(json.dumps({
        "batch": n,
        "objective_evals_per_s": round(med["J (objective)"], 1),
        "whitened_evals_per_s": round(med["whitened log-likelihood"], 1),
        "previous_whitened_evals_per_s": round(med["previous whitened (baseline)"], 1),
        "speedup": round(med["whitened log-likelihood"] / med["previous whitened (baseline)"], 2),
        "whitened_vs_objective_cost": round(med["J (objective)"]
                                            / med["whitened log-likelihood"], 3),
        "max_abs_loglike_difference": diff,
    }))  # fmt: skip


if __name__ == "__main__":
    main()
