"""The whitened log-likelihood against J, evaluations per second on one core, batches of 64.

The paper2021 scenario with 0.01 % noise, 64 random sets uniform in 0.98..1.02 per batch,
median (and best) of `--repeat` batches after a warm-up, CPU time of this process (the
machine may be shared). Two problems side by side:

- bridge only (EI, rhoA free): the objective J, the whitened log-likelihood (sigma
  marginalised), and as the baseline the previous implementation (the full residual, then a
  Kalman filter set by set over the 13 integrator states, `kalman_reference`);
- vehicle parameters free (EI, rhoA, k_s1, m_u2): J, the whitened log-likelihood (banded
  factor per set, frozen in its steady state), and the exact per-vehicle Kalman filter of
  the previous implementation (`exact_vehicle_noise=True`) as the baseline; and the
  log-likelihood `build_posterior` gives there (k_s1 enters the body: with the body
  equation's residual, `likelihood.body_equation`);
- a record that starts mid-drive (`[scenario] record_start = -5`, bridge only): the whitened
  log-likelihood with the 6 unknown initial states marginalised (docs/model.md section 9a),
  against the bridge-only log L of the record from rest above (its baseline).
- the whitened log-likelihood with the discrepancy term (`likelihood.discrepancy`, Matern 3/2
  alone and with no discrepancy in the mixture), bridge only, against the whitened one of the
  same run (goal: at least half its evaluations/s); its nodes on the noise's banded factor in
  one pass (the default) and, as the baseline, the 15-state Kalman filter per node
  (`node_filter="kalman"`, the previous implementation), at the same kept nodes.

Prints a table and the largest differences against the baselines, then as the last line one
JSON object.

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
from vbi_bayes.likelihood import WhitenedLikelihood, make_likelihood  # noqa: E402
from vbi_bayes.likelihood.body_equation import WithBodyEquation  # noqa: E402
from vbi_bayes.likelihood.discrepancy import DiscrepancyLikelihood  # noqa: E402
from vbi_bayes.noise.kalman import KalmanNoiseModel  # noqa: E402
from vbi_bayes.simulation import simulate  # noqa: E402


def rate(fn, n: int, repeat: int) -> tuple[float, float]:
    """(median, best) evaluations per second of fn over `repeat` calls of n sets."""
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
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
    vehicle = InverseProblem(meas, model, ["EI", "rhoA", "k_s1", "m_u2"])
    rng = np.random.default_rng(args.seed)
    theta = rng.uniform(0.98, 1.02, size=(args.batch, 2))
    theta_v = rng.uniform(0.98, 1.02, size=(args.batch, 4))
    loglike = make_likelihood("whitened", problem)
    previous = PreviousWhitened(problem)
    loglike_v = WhitenedLikelihood(vehicle)
    exact_v = WhitenedLikelihood(vehicle, exact_vehicle_noise=True)
    # What `build_posterior` gives with k_s1 free: the body equation's residual added.
    body_v = WithBodyEquation(loglike_v, vehicle)
    d["scenario"]["record_start"] = -5.0
    mid_model = parse_model(d)
    mid_ds = simulate(mid_model, warn=False).to_dataset()
    mid = InverseProblem(Measurement.from_dataset(mid_ds, list(sim.vehicle.dof_names)),
                         mid_model, ["EI", "rhoA"])  # fmt: skip
    loglike_mid = make_likelihood("whitened", mid)
    # The discrepancy term (likelihood.discrepancy), its hyper-parameters marginalised over
    # the nodes kept at the mixture's maximum (their number printed below).
    disc = {k: DiscrepancyLikelihood(problem, None, k) for k in ("matern32", "matern32+none")}
    disc_kalman = {k: DiscrepancyLikelihood(problem, None, k, node_filter="kalman",
                                            reference=d.reference)
                   for k, d in disc.items()}  # fmt: skip
    for fn, th in ((problem.objective, theta), (loglike, theta), (previous, theta),
                   (loglike_mid, theta),
                   (vehicle.objective, theta_v), (loglike_v, theta_v),
                   (body_v, theta_v), *((d, theta) for d in disc.values()),
                   *((d, theta) for d in disc_kalman.values())):  # fmt: skip
        fn(th)  # warm-up: compilation or cache load
    diff = float(np.max(np.abs(loglike(theta) - previous(theta))))
    diff_v = float(np.max(np.abs(loglike_v(theta_v) - exact_v(theta_v))))
    diff_disc = {k: float(np.max(np.abs(d(theta) / disc_kalman[k](theta) - 1.0)))
                 for k, d in disc.items()}  # fmt: skip
    n, rep = args.batch, args.repeat

    def fresh() -> np.ndarray:
        return rng.uniform(0.98, 1.02, size=(n, 4))

    rows = {
        "J, bridge only": rate(lambda: problem.objective(theta), n, rep),
        "log L, bridge only": rate(lambda: loglike(theta), n, rep),
        "previous log L (baseline)": rate(lambda: previous(theta), n, max(rep // 5, 3)),
        # New vehicles in every batch, as a sampler's: no cache helps.
        "J, vehicle free": rate(lambda: vehicle.objective(fresh()), n, rep),
        "log L, vehicle free": rate(lambda: loglike_v(fresh()), n, max(rep // 2, 3)),
        "log L, vehicle free, body equation": rate(lambda: body_v(fresh()), n, max(rep // 2, 3)),
        "exact per-vehicle log L (baseline)": rate(lambda: exact_v(fresh()), n, 2),
        "log L, mid-drive (record_start -5)": rate(lambda: loglike_mid(theta), n, max(rep // 5, 3)),
        **{
            f"log L + discrepancy {k}, bridge only": rate(lambda d=d: d(theta), n, rep)
            for k, d in disc.items()
        },
        **{
            f"  the same, Kalman per node (baseline) {k}": rate(
                lambda d=d: d(theta), n, max(rep // 2, 3)
            )
            for k, d in disc_kalman.items()
        },
    }
    print(f"paper2021, 0.01 % noise, batch {n}; {meas.n_steps} samples, {problem.x.size} grid "
          f"points, {problem.bridge_points.size} on the bridge")  # fmt: skip
    print(f"one core, CPU time; {platform.processor() or '?'}; python {platform.python_version()}")
    print(f"{'':<52}{'median evals/s':>16}{'best evals/s':>14}")
    for label, (med, best) in rows.items():
        print(f"{label:<52}{med:>16.0f}{best:>14.0f}")
    print(f"bridge only: log L new vs previous, max |difference| {diff:.1e}; vehicle free: "
          f"banded vs exact Kalman per vehicle {diff_v:.1e} (log L about "
          f"{np.median(loglike(theta)):.6g})")  # fmt: skip
    for k, d in disc.items():
        print(f"discrepancy {k}: {d.kept.size} of {len(d.nodes)} nodes kept; {d.describe()}; "
              f"log L vs the Kalman per node: max rel. difference {diff_disc[k]:.1e}")  # fmt: skip
    med = {k: v[0] for k, v in rows.items()}
    print(json.dumps({
        "batch": n,
        "objective_evals_per_s": round(med["J, bridge only"], 1),
        "whitened_evals_per_s": round(med["log L, bridge only"], 1),
        "previous_whitened_evals_per_s": round(med["previous log L (baseline)"], 1),
        "speedup": round(med["log L, bridge only"] / med["previous log L (baseline)"], 2),
        "objective_vehicle_free_evals_per_s": round(med["J, vehicle free"], 1),
        "whitened_vehicle_free_evals_per_s": round(med["log L, vehicle free"], 1),
        "whitened_vehicle_free_body_evals_per_s": round(
            med["log L, vehicle free, body equation"], 1
        ),
        "exact_vehicle_free_evals_per_s": round(med["exact per-vehicle log L (baseline)"], 1),
        "vehicle_free_cost_vs_bridge_only": round(med["log L, bridge only"]
                                                  / med["log L, vehicle free"], 2),
        "whitened_mid_drive_evals_per_s": round(med["log L, mid-drive (record_start -5)"], 1),
        "mid_drive_cost_vs_bridge_only": round(med["log L, bridge only"]
                                               / med["log L, mid-drive (record_start -5)"], 2),
        "max_abs_loglike_difference": diff,
        "max_abs_loglike_difference_vehicle_free": diff_v,
        **{f"discrepancy_{k}_evals_per_s": round(med[f"log L + discrepancy {k}, bridge only"], 1)
           for k in disc},
        **{f"discrepancy_{k}_vs_whitened": round(med[f"log L + discrepancy {k}, bridge only"]
                                                 / med["log L, bridge only"], 3)
           for k in disc},
        **{f"discrepancy_{k}_kalman_evals_per_s": round(
            med[f"  the same, Kalman per node (baseline) {k}"], 1) for k in disc},
        **{f"discrepancy_{k}_kalman_vs_whitened": round(
            med[f"  the same, Kalman per node (baseline) {k}"] / med["log L, bridge only"], 3)
           for k in disc},
        **{f"discrepancy_{k}_nodes_kept": int(d.kept.size) for k, d in disc.items()},
        "discrepancy_max_rel_loglike_difference_vs_kalman": max(diff_disc.values()),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
