"""Records that start mid-drive: calibration of the 90 % intervals of EI and rhoA when the
record starts at `[scenario] record_start = -5` m (the vehicle drove from x0 = -20 m, on a
class A road), against the same drives recorded from rest, and what today's map (the
integrals from rest) makes of such a record.

Per replicate r (road seed 2021 + 1000 + r, noise seed 2000 + r, 0.01 % noise as in
`posterior.calibration.replicate_model`): the exact 2-D grid posterior of (EI, rhoA),
priors uniform 0.5..1.5, whitened likelihood, sigma marginalised, for

- "from rest": paper2021 as it is, the record from x0 (today);
- "mid-drive": record_start = -5, the initial states marginalised (the default);
- "mid-drive, ignored": the same record with its attribute initial_state set to "rest", so
  that the map integrates from rest (today's map on such a record).

Prints a table per replicate and case (mode, 90 % interval, covered), the coverage, the
median interval widths and Q / n at the truth (the whitened misfit), then as the last line one
JSON object. About a minute per replicate (its three cases) on the shared 2-core VM.

With --explain, instead: on one record (noise seed 1, Gaussian 0.01 %) the Laplace sd of EI
and rhoA at the truth with the initial state known, all six marginalised, and with the
suspension states (each axle's deflection z_u - z_s and its rate) known in turn: where the
width goes.

    python benchmarks/verify_record_start.py [--replicates 5] [--explain]
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

from vbi_bayes.config import load_model
from vbi_bayes.errors import ConvergenceError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood import make_likelihood
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.calibration import grid_intervals, replicate_model
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.simulation import noise_amplitude, simulate

CASES = ("from rest", "mid-drive", "mid-drive, ignored")


def laplace_sd(likelihood, h: float = 2e-3) -> np.ndarray:
    """sd of (EI, rhoA) from the Hessian of log L at the truth (central differences)."""

    def f(a: float, b: float) -> float:
        return float(likelihood(np.array([[1.0 + a, 1.0 + b]]))[0])

    H = np.empty((2, 2))
    H[0, 0] = (f(h, 0) - 2 * f(0, 0) + f(-h, 0)) / h**2
    H[1, 1] = (f(0, h) - 2 * f(0, 0) + f(0, -h)) / h**2
    H[0, 1] = H[1, 0] = (f(h, h) - f(h, -h) - f(-h, h) + f(-h, -h)) / (4 * h * h)
    return np.sqrt(np.diag(np.linalg.inv(-H)))


def explain(record_start: float) -> dict[str, list[float]]:
    """Laplace sds with the initial state known, unknown, and partly known (see --explain)."""
    model = load_model("paper2021", [f"scenario.record_start={record_start!r}",
                                     "measurement.noise_percent=0.01",
                                     "measurement.noise_kind=gaussian",
                                     "measurement.seed=1"])  # fmt: skip
    sim = simulate(model, warn=False)
    sd = float(noise_amplitude(sim.acceleration_clean, sim.vehicle, 0.01))
    ds = sim.to_dataset()
    meas = Measurement.from_dataset(ds, list(ds["channel"].values))
    truth = (sim.response.z_dot[0], sim.response.z[0])  # the state at the record's start
    # The problems integrate from the true state: what is left unknown is then zero.
    known = dataclasses.replace(meas, initial_state="rest", initial_motion=truth)
    unknown = dataclasses.replace(meas, initial_motion=truth)
    n = sim.vehicle.n_dof
    T = meas.dt * (meas.n_steps - 1)
    e = np.eye(2 * n)  # (v0; z0) of z_s1, z_s2, z_u1, z_u2
    suspension = {"deflections": [e[n + 2] - e[n], e[n + 3] - e[n + 1]],
                  "deflection rates": [e[2] - e[0], e[3] - e[1]]}  # fmt: skip
    suspension["both"] = suspension["deflections"] + suspension["deflection rates"]
    out = {"known": laplace_sd(make_likelihood("whitened", InverseProblem(
        known, model, ["EI", "rhoA"]), sigma=sd)).tolist()}  # fmt: skip
    for label, fixed in [("all six unknown", [])] + [(f"{k} known", v)
                                                     for k, v in suspension.items()]:  # fmt: skip
        p = InverseProblem(unknown, model, ["EI", "rhoA"])
        if fixed:  # the part of the basis's span that the known directions leave
            scale = np.r_[np.full(n, T), np.ones(n)]  # the basis's own coordinates
            B = p.initial_state_basis * scale[:, None]
            K = np.array(fixed).T * scale[:, None]
            U = np.linalg.svd((np.eye(2 * n) - K @ np.linalg.pinv(K)) @ B)[0]
            # a cached property: set it before the likelihood builds the basis problems
            p.__dict__["initial_state_basis"] = U[:, : B.shape[1] - K.shape[1]] / scale[:, None]
        out[label] = laplace_sd(make_likelihood("whitened", p, sigma=sd)).tolist()
    for label, v in out.items():
        print(f"initial state {label:<26}: Laplace sd EI {v[0]:.4f}, rhoA {v[1]:.4f}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replicates", type=int, default=5)
    parser.add_argument("--record-start", type=float, default=-5.0)
    parser.add_argument("--explain", action="store_true")
    args = parser.parse_args()
    if args.explain:
        print(
            json.dumps(
                {"record_start": args.record_start, "laplace_sd": explain(args.record_start)}
            )
        )
        return

    settings = InferenceSettings(
        free=("EI", "rhoA"), priors={"EI": "uniform:0.5:1.5", "rhoA": "uniform:0.5:1.5"}
    )
    models = {
        "from rest": load_model("paper2021"),
        "mid-drive": load_model("paper2021", [f"scenario.record_start={args.record_start!r}"]),
    }
    out: dict[str, list[dict]] = {c: [] for c in CASES}
    for r in range(args.replicates):
        for case in CASES:
            base = models["from rest" if case == "from rest" else "mid-drive"]
            m = replicate_model(base, r, 0.01)
            sim = simulate(m, warn=False)
            ds = sim.to_dataset()
            if case == "mid-drive, ignored":
                ds.attrs["initial_state"] = "rest"
            post = build_posterior(ds, m, settings)
            sd = noise_amplitude(sim.acceleration_clean, sim.vehicle, 0.01)
            Q, _, n = post.likelihood.terms(np.ones((1, 2)))
            row = {"replicate": r, "n": int(n), "Q_over_n_sd2": float(Q[0] / n / sd**2)}
            start = post.fit(seed=r, maxiter=30)
            row["map"] = np.asarray(start, float).tolist()
            try:
                g = grid_intervals(post, start, prob=0.9, n=41)
                row.update(mode=g.mode.tolist(), lower=g.lower.tolist(), upper=g.upper.tolist(),
                           covers=g.covers(np.ones(2)).tolist())  # fmt: skip
            except ConvergenceError as exc:  # no interior maximum: the MAP sits on the prior box
                row.update(error=str(exc), covers=[False, False])
            out[case].append(row)
            iv = (" ".join(f"{lo:.4f}..{hi:.4f}" for lo, hi in zip(row["lower"], row["upper"],
                                                               strict=True))
                  if "lower" in row else f"none (MAP {row['map'][0]:.4f}, {row['map'][1]:.4f} "
                  "on the prior's edge)")  # fmt: skip
            print(f"r={r} {case:<19} Q/(n sd^2) at truth {row['Q_over_n_sd2']:10.4g}  "
                  f"EI, rhoA 90 %: {iv}  covers {row['covers']}", flush=True)  # fmt: skip
    summary = {}
    for case, rows in out.items():
        hits = np.sum([row["covers"] for row in rows], axis=0).tolist()
        widths = [np.subtract(row["upper"], row["lower"]).tolist() for row in rows
                  if "upper" in row]  # fmt: skip
        med = np.median(widths, axis=0).tolist() if widths else None
        modes = [row["map"] for row in rows]
        summary[case] = {"coverage_90": hits, "replicates": len(rows),
                         "median_width": med,
                         "median_map_error": (np.median(np.abs(np.subtract(modes, 1.0)),
                                                         axis=0).tolist() if modes else None),
                         "median_Q_over_n_sd2": float(np.median([row["Q_over_n_sd2"]
                                                                 for row in rows]))}  # fmt: skip
        print(f"{case:<19}: 90 % intervals cover EI, rhoA in {hits} of {len(rows)}; median "
              f"widths {med}; median |MAP - 1| {summary[case]['median_map_error']}; median "
              f"Q/(n sd^2) at the truth {summary[case]['median_Q_over_n_sd2']:.4g}")  # fmt: skip
    print(json.dumps({"record_start": args.record_start, "summary": summary, "rows": out}))


if __name__ == "__main__":
    main()
