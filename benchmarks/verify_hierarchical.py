"""Passes from vehicles that differ (issue 20): the bridge from a campaign whose vehicles'
k_s1 and m_s differ by up to +-10 %, with the vehicle free per pass and tied by a population
prior (`priors.hierarchical`), against a model that shares the nominal vehicle.

Per seed r (`--seeds`): `--passes` passes of the paper scenario at speeds spread over
8..14 m/s, each pass's vehicle its own (`set = ["vehicle.k_s1=...", "vehicle.m_s=..."]`,
multipliers drawn uniformly in 0.9..1.1 by a generator seeded 100 + r), the paper's uniform
noise at `--noise` % (noise seeds spawned from the root 100 + r), one road. Inference
against the nominal (paper) vehicle, whitened likelihood, each pass's sigma marginalised,
EI and rhoA uniform 0.5..1.5:

* ``shared``: EI, rhoA free, every pass with the nominal vehicle (the model a campaign of
  one vehicle type would use);
* ``independent``: also k_s1@k, m_s@k free per pass, each flat on 0.5..1.5;
* ``hierarchical``: k_s1@k, m_s@k tied by a log-normal population each, its median
  (uniform 0.7..1.3) and spread (log-uniform 0.005..0.5) free (`population_prior`).

Each posterior is its Laplace approximation (the MAP by `laplace.ascend`, the Hessian
re-measured along its principal axes; the per-pass models start from each pass's own MAP of
EI, rhoA, k_s1, m_s by differential evolution, the bridge at their mean); with `--emcee` the
hierarchical one is also sampled by the package's emcee sampler (2 ensembles, started from
the Laplace fit) for the first seed. Printed per seed and model: EI and rhoA mean, sd,
z = (mean - 1) / sd, whether the 90 % interval covers the truth, and the vehicles'
recovery; the last line is
one JSON object (`--json FILE` writes it too).

    python benchmarks/verify_hierarchical.py --seeds 1 2 3 \\
        --json docs/campaign/verify_hierarchical.json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from vbi_bayes.campaign import PassSpec, parse_speeds, plan_campaign
from vbi_bayes.config import load_model
from vbi_bayes.likelihood.multipass import (
    HyperColumns,
    MultiPassLikelihood,
    problems_from_datasets,
)
from vbi_bayes.priors.hierarchical import population_prior
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.samplers.laplace import laplace_fit
from vbi_bayes.simulation import simulate

VEHICLE = ("k_s1", "m_s")
BRIDGE = {"EI": "uniform:0.5:1.5", "rhoA": "uniform:0.5:1.5"}
Z90 = 1.6448536269514722


def campaign(seed: int, passes: int, noise: float):
    """The datasets and each pass's true vehicle multipliers (passes, 2)."""
    model = load_model("paper2021", [f"measurement.noise_percent={noise}"])
    rng = np.random.default_rng(100 + seed)
    truth = rng.uniform(0.9, 1.1, (passes, len(VEHICLE)))
    v = model.vehicle
    specs = [
        PassSpec(
            speed=s,
            overrides=(
                f"vehicle.k_s1={float(v.k_s1 * t[0])!r}",
                f"vehicle.m_s={float(v.m_s * t[1])!r}",
            ),
        )
        for s, t in zip(parse_speeds("8:14", passes), truth, strict=True)
    ]
    plan = plan_campaign(model, specs, seed=100 + seed)
    return [simulate(p.model, warn=False).to_dataset() for p in plan], truth, model


def laplace(names, log_prior, loglike, start, box):
    def log_post(theta):
        theta = np.atleast_2d(theta)
        lp = log_prior(theta)
        out = np.full(theta.shape[0], -np.inf)
        ok = np.isfinite(lp)
        if ok.any():
            out[ok] = lp[ok] + loglike(theta[ok])
        return out

    t0 = time.perf_counter()
    fit = laplace_fit(log_post, np.asarray(start, float), box)
    if fit is None:
        return None, log_post
    sd = np.sqrt(np.diag(fit.covariance))
    out = {
        "wall_s": time.perf_counter() - t0,
        "mean": dict(zip(names, fit.location.tolist(), strict=True)),
        "sd": dict(zip(names, sd.tolist(), strict=True)),
    }
    out["fit"] = fit
    return out, log_post


def pass_map(lik) -> np.ndarray:
    """One pass's MAP of (EI, rhoA, k_s1, m_s), flat priors on 0.5..1.5: differential
    evolution (batched), then Newton steps."""
    import scipy.optimize

    from vbi_bayes.samplers.laplace import ascend

    def neg(x: np.ndarray) -> np.ndarray:
        v = -lik(np.atleast_2d(x.T) if x.ndim > 1 else x[None, :])
        return np.where(np.isfinite(v), v, 1e300)

    box = [(0.5, 1.5)] * 4
    res = scipy.optimize.differential_evolution(
        neg,
        box,
        seed=0,
        maxiter=60,
        polish=False,
        vectorized=True,
        updating="deferred",
        tol=1e-10,
        popsize=16,
    )
    lo, hi = np.full(4, 0.5), np.full(4, 1.5)
    return ascend(lambda t: -neg(np.atleast_2d(t).T), res.x, (lo, hi))


def summary(result: dict | None, truth: np.ndarray | None) -> dict:
    if result is None:  # no regular interior maximum (a bound, a plateau): Laplace refuses
        return {"failed": True}
    row = {}
    for name in BRIDGE:
        m, s = result["mean"][name], result["sd"][name]
        row[name] = {"mean": m, "sd": s, "z": (m - 1.0) / s, "covers": bool(abs(m - 1) <= Z90 * s)}
    if truth is not None:
        err, z = [], []
        for k, t in enumerate(truth, 1):
            for j, name in enumerate(VEHICLE):
                col = f"{name}@{k}"
                err.append(result["mean"][col] - t[j])
                z.append(err[-1] / result["sd"][col])
        row["vehicle_max_abs_error"] = float(np.max(np.abs(err)))
        row["vehicle_max_abs_z"] = float(np.max(np.abs(z)))
        row["vehicle_cover_90"] = float(np.mean(np.abs(z) <= Z90))
    for name in VEHICLE:
        for suffix in ("median", "spread"):
            col = f"{name}.{suffix}"
            if col in result["mean"]:
                row[col] = {"mean": result["mean"][col], "sd": result["sd"][col]}
    return row


def show(seed: int, label: str, row: dict) -> None:
    if row.get("failed"):
        print(f"seed {seed} {label:12s}: no regular maximum (Laplace fit refused)", flush=True)
        return
    text = "; ".join(
        f"{n} {row[n]['mean']:.5f} +- {row[n]['sd']:.5f} (z {row[n]['z']:+.1f}"
        f"{', covers' if row[n]['covers'] else ', MISSES'})"
        for n in BRIDGE
    )
    if "vehicle_max_abs_error" in row:
        text += (
            f"; vehicles: max |error| {row['vehicle_max_abs_error']:.4f}, max |z| "
            f"{row['vehicle_max_abs_z']:.1f}, 90 % cover {row['vehicle_cover_90']:.2f}"
        )
    for name in VEHICLE:
        if f"{name}.spread" in row:
            text += (
                f"; {name} median {row[f'{name}.median']['mean']:.3f}, spread "
                f"{row[f'{name}.spread']['mean']:.3f}"
            )
    print(f"seed {seed} {label:12s}: {text}", flush=True)


def run_emcee(names, priors, loglike, fit, seed: int, steps: int) -> dict:
    from vbi_bayes.posterior.sampling import SamplerSettings
    from vbi_bayes.posterior.tree import build_tree
    from vbi_bayes.samplers import SAMPLERS
    from vbi_bayes.samplers.base import Target

    walkers = 2 * len(names) + 4
    rng = np.random.default_rng(seed)
    start = rng.multivariate_normal(fit.location, 0.25 * fit.covariance, 2 * walkers)
    lo, hi = priors.support
    start = np.clip(start, lo + 1e-9, hi - 1e-9)
    settings = SamplerSettings(
        nwalkers=walkers,
        n_ensembles=2,
        max_steps=steps,
        min_steps=min(1000, steps),
        check_interval=250,
        stop="tau",
        progress=False,
        seed=seed,
    )
    t0 = time.perf_counter()
    result = SAMPLERS["emcee"].run(
        Target(loglike, priors), settings, seed=seed, progress=False, start=start
    )
    tree = build_tree(result, priors, seed=seed)
    post = tree["posterior"]
    out = {
        "wall_s": time.perf_counter() - t0,
        "mean": {},
        "sd": {},
        "evaluations": int(tree.attrs["evaluations"]),
        "converged": int(tree.attrs["converged"]),
        "tau": str(tree.attrs.get("tau")),
    }
    for name in names:
        x = post[name].values.ravel()
        out["mean"][name], out["sd"][name] = float(x.mean()), float(x.std())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--passes", type=int, default=6)
    parser.add_argument("--noise", type=float, default=0.01)
    parser.add_argument("--emcee", type=int, default=0, help="emcee steps (0: none)")
    parser.add_argument("--json")
    args = parser.parse_args()
    rows = []
    for seed in args.seeds:
        t0 = time.perf_counter()
        data, truth, nominal = campaign(seed, args.passes, args.noise)
        row = {"seed": seed, "truth": truth.tolist(), "simulate_s": time.perf_counter() - t0}
        print(
            f"seed {seed}: true k_s1 {np.round(truth[:, 0], 3).tolist()}, m_s "
            f"{np.round(truth[:, 1], 3).tolist()}",
            flush=True,
        )
        # shared: the nominal vehicle in every pass
        shared = MultiPassLikelihood.from_problems(
            problems_from_datasets(data, list(BRIDGE), model=nominal)
        )
        ps = PriorSet(BRIDGE)
        res, _ = laplace(shared.names, ps.logpdf, shared, [1.0, 1.0], ps.support)
        row["shared"] = summary(res, None)
        show(seed, "shared", row["shared"])
        # per-pass vehicles
        free = [*BRIDGE, *VEHICLE]
        per_pass = MultiPassLikelihood.from_problems(
            problems_from_datasets(data, free, model=nominal)
        )
        flat = PriorSet({n: BRIDGE.get(n, "uniform:0.5:1.5") for n in per_pass.names})
        t0 = time.perf_counter()
        own = np.array([pass_map(lik) for lik in per_pass.passes])  # (passes, 4)
        row["pass_maps_s"] = time.perf_counter() - t0
        start = np.r_[own[:, :2].mean(axis=0), own[:, 2:].ravel()]
        res, _ = laplace(per_pass.names, flat.logpdf, per_pass, start, flat.support)
        row["independent"] = summary(res, truth)
        show(seed, "independent", row["independent"])
        hier = population_prior(per_pass.names, VEHICLE, BRIDGE)
        loglike = HyperColumns(per_pass, hier.names[per_pass.ndim :])
        first = start if res is None else res["fit"].location
        start = np.r_[first, [1.0, 0.05] * len(VEHICLE)]
        res, _ = laplace(hier.names, hier.logpdf, loglike, start, hier.support)
        row["hierarchical"] = summary(res, truth)
        if res is not None:
            row["hierarchical"]["laplace_s"] = res["wall_s"]
        show(seed, "hierarchical", row["hierarchical"])
        if args.emcee and seed == args.seeds[0] and res is not None:
            em = run_emcee(hier.names, hier, loglike, res["fit"], seed, args.emcee)
            row["hierarchical_emcee"] = {
                **summary(em, truth),
                "wall_s": em["wall_s"],
                "evaluations": em["evaluations"],
                "converged": em["converged"],
                "tau": em["tau"],
            }
            show(seed, "hier. emcee", row["hierarchical_emcee"])
        rows.append(row)
    text = json.dumps(
        {"verify_hierarchical": {"passes": args.passes, "noise": args.noise, "rows": rows}}
    )
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
