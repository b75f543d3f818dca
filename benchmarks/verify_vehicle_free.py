"""Calibration with the vehicle parameters free (issue 10, point 4).

The paper2021 crossing at 0.01 % uniform sensor noise, `--replicates` replicates (road and
noise seeds of `calibration.replicate_model`). In each, the true vehicle is drawn from the
prior: k_s1, k_s2, c_s1, c_s2, k_u1, k_u2, m_u1, m_u2 each its nominal value times
1 + 0.1 z, z ~ N(0, 1) (as from a data sheet with a 10 % sd); the bridge is the nominal one.
The posterior: EI, rhoA (uniform 0.5..1.5) and those eight (normal, mean 1, sd 0.1), whitened
likelihood with sigma marginalised, the vehicle-free banded filter.

Sampler (per replicate): the MAP by L-BFGS-B from the prior mean and three prior draws
(central-difference gradients, one batch each; the best kept), climbed again from the best
maxima of slices through it along rhoA and EI while that helps (`--scan`), polished twice in the
coordinates whitened by the Laplace covariance (a central-difference Hessian, one batch of
201 sets), then emcee (DE / DE-snooker moves) with `--ensembles` independent ensembles of
`--walkers` walkers drawn from the Laplace Gaussian at the MAP (inflated 1.5x), at least
`--min-steps` and at most `--max-steps` steps, stopping when every ensemble is longer than
`--tau-factor` autocorrelation times with tau settled (and, with several ensembles, R-hat
across them < 1.01): the engine's verdict, without R-hat for one ensemble; a replicate that
stops at max_steps unconverged is counted and its failed checks shown.

Prints per parameter: the 90 % coverage (central interval of the draws covering the truth),
the mean and sd over replicates of the standardised error z = (posterior median - truth) /
posterior sd (a bias shows as a mean z away from 0: its standard error is about
1 / sqrt(replicates)), and the median posterior sd; then the sampler figures. Last line: one
JSON object.

    python benchmarks/verify_vehicle_free.py [--replicates 20] [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

# One core per process (the machine is shared).
for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import scipy.optimize  # noqa: E402

from vbi_bayes.config import load_model, model_to_dict, parse_model  # noqa: E402
from vbi_bayes.posterior.build import build_posterior  # noqa: E402
from vbi_bayes.posterior.calibration import replicate_model  # noqa: E402
from vbi_bayes.posterior.settings import InferenceSettings  # noqa: E402
from vbi_bayes.samplers import SAMPLERS, Target  # noqa: E402
from vbi_bayes.samplers.emcee.sampler import SamplerSettings  # noqa: E402
from vbi_bayes.simulation import simulate  # noqa: E402

VEHICLE = ("k_s1", "k_s2", "c_s1", "c_s2", "k_u1", "k_u2", "m_u1", "m_u2")
FREE = ("EI", "rhoA") + VEHICLE
PRIOR_SD = 0.1
PROB = 0.9


def replicate(r: int, noise_percent: float, body_equation: str = "auto"):
    """(posterior problem, true multipliers) of replicate r: the vehicle drawn from the prior."""
    nominal = replicate_model(load_model("paper2021"), r, noise_percent)
    factors = 1.0 + PRIOR_SD * np.random.default_rng(10_000 + r).standard_normal(len(VEHICLE))
    d = model_to_dict(nominal)
    for name, f in zip(VEHICLE, factors, strict=True):
        d["vehicle"][name] *= float(f)
    ds = simulate(parse_model(d), warn=False).to_dataset()
    priors = {name: f"normal:1:{PRIOR_SD}" for name in VEHICLE}
    settings = InferenceSettings(free=FREE, priors=priors, body_equation=body_equation)
    post = build_posterior(ds, nominal, settings)
    return post, np.concatenate([[1.0, 1.0], factors])


def ascend(log_post, x0: np.ndarray, L: np.ndarray, h: float) -> np.ndarray:
    """A local maximum of log_post by L-BFGS-B in the coordinates u, x = x0 + L u, the
    gradient by central differences at step h in u (one batch of 2 d + 1 sets each)."""
    d = x0.size
    E = np.vstack([np.zeros(d), h * np.eye(d), -h * np.eye(d)])

    def neg(u: np.ndarray):
        f = log_post(x0 + (u + E) @ L.T)
        if not np.isfinite(f[0]):
            return 1e300, np.zeros(d)
        g = (f[1 : 1 + d] - f[1 + d :]) / (2 * h)
        return -f[0], -np.where(np.isfinite(g), g, 0.0)

    options = {"maxiter": 500, "ftol": 1e-15, "gtol": 1e-8}
    res = scipy.optimize.minimize(neg, np.zeros(d), jac=True, method="L-BFGS-B", options=options)
    return x0 + L @ res.x


def hessian_cov(log_post, x: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Covariance of the Laplace Gaussian at x: minus the inverse of the central-difference
    Hessian at steps h (one batch of 2 d^2 + 1 sets); non-concave directions clipped."""
    d = x.size
    E = np.diag(h)
    pairs = [(i, j) for i in range(d) for j in range(i + 1, d)]
    pts = [x] + [x + E[i] for i in range(d)] + [x - E[i] for i in range(d)]
    for i, j in pairs:
        pts += [x + E[i] + E[j], x + E[i] - E[j], x - E[i] + E[j], x - E[i] - E[j]]
    f = log_post(np.array(pts))
    f0, fp, fm = f[0], f[1 : 1 + d], f[1 + d : 1 + 2 * d]
    H = np.diag((fp - 2 * f0 + fm) / h**2)
    for k, (i, j) in enumerate(pairs):
        a, b, c, e = f[1 + 2 * d + 4 * k : 5 + 2 * d + 4 * k]
        H[i, j] = H[j, i] = (a - b - c + e) / (4 * h[i] * h[j])
    w, V = np.linalg.eigh(-0.5 * (H + H.T))
    w = np.maximum(w, 1e-6 * w.max())
    return (V / w) @ V.T


def rescan(log_post, x: np.ndarray, scale: np.ndarray, n: int = 201, rounds: int = 3):
    """Climb again from the best local maxima of slices through x along rhoA and EI (n points
    over 0.5..1.5, one batch each) while that raises log_post. rhoA's landscape is multimodal
    (the paper's finding: maxima about 0.03 apart, a main peak about 0.01 wide) and a climb
    from the prior can end thousands of nats below the main mode."""
    grid = np.linspace(0.5, 1.5, n)
    best = float(log_post(x[None])[0])
    for _ in range(rounds):
        starts = []
        for i in (1, 0):
            X = np.tile(x, (n, 1))
            X[:, i] = grid
            lp = log_post(X)
            peak = np.flatnonzero((lp[1:-1] >= lp[:-2]) & (lp[1:-1] >= lp[2:])) + 1
            starts += [X[j] for j in peak[np.argsort(-lp[peak])][:3]]
        ends = np.array([ascend(log_post, x0, scale, 1e-3) for x0 in starts])
        lp = log_post(ends)
        if lp.max() < best + 1.0:
            break
        x, best = ends[int(np.argmax(lp))], float(lp.max())
    return x


def posterior_map(log_post, priors, rng: np.random.Generator, n_starts: int = 4, n_scan: int = 0):
    """(MAP, Laplace covariance): L-BFGS-B in scaled coordinates from the prior mean and from
    n_starts - 1 prior draws (the best kept), then (n_scan > 0) `rescan` with n_scan points
    per slice, then twice in the coordinates whitened by the Laplace covariance there. The
    Hessian's steps are fixed (1e-5 for EI, rhoA; 1e-4 for the vehicle): log L carries
    round-off of about 1e-3, which steps scaled to a shrinking sd would amplify."""
    d = priors.ndim
    scale = np.diag(np.r_[1e-3, 1e-3, np.full(d - 2, 0.1)])
    starts = np.vstack([np.ones(d), priors.sample(rng, n_starts - 1)])
    ends = np.array([ascend(log_post, x0, scale, 1e-3) for x0 in starts])
    x = ends[int(np.argmax(log_post(ends)))]
    if n_scan:
        x = rescan(log_post, x, scale, n_scan)
    h = np.r_[1e-5, 1e-5, np.full(d - 2, 1e-4)]
    cov = hessian_cov(log_post, x, h)
    for _ in range(2):
        x = ascend(log_post, x, np.linalg.cholesky(cov), 0.1)
        cov = hessian_cov(log_post, x, h)
    return x, cov


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replicates", type=int, default=20)
    parser.add_argument("--noise", type=float, default=0.01, help="noise, percent")
    parser.add_argument("--walkers", type=int, default=32)
    parser.add_argument("--ensembles", type=int, default=1)
    parser.add_argument("--min-steps", type=int, default=1000)
    parser.add_argument("--max-steps", type=int, default=3000)
    parser.add_argument("--tau-factor", type=float, default=20.0)
    parser.add_argument("--starts", type=int, default=4, help="starts of the MAP search")
    parser.add_argument(
        "--scan", type=int, default=201,
        help="points of the rhoA and EI slices that restart the MAP search (0: none)",
    )  # fmt: skip
    parser.add_argument("--only", type=int, nargs="*", help="run only these replicates")
    parser.add_argument("--quick", action="store_true", help="2 replicates, 250 steps")
    parser.add_argument(
        "--body-equation", choices=("auto", "on", "off"), default="auto",
        help="the body residual in the likelihood (auto: on, k_s and c_s are free)",
    )  # fmt: skip
    args = parser.parse_args()
    if args.quick:
        args.replicates, args.min_steps, args.max_steps = min(args.replicates, 2), 250, 250
    settings = SamplerSettings(
        nwalkers=args.walkers, n_ensembles=args.ensembles, min_steps=args.min_steps,
        max_steps=args.max_steps, check_interval=250, tau_factor=args.tau_factor, stop="tau",
        init="ball", init_center=tuple(np.ones(len(FREE))), init_scale=1e-4, progress=False,
    )  # fmt: skip
    lo_q, hi_q = (1 - PROB) / 2, (1 + PROB) / 2
    hits = np.zeros(len(FREE), dtype=int)
    z, sds, facts = [], [], []
    t_start = time.process_time()
    todo = range(args.replicates) if args.only is None else args.only
    for r in todo:
        t0 = time.process_time()
        post, truth = replicate(r, args.noise, args.body_equation)
        rng = np.random.default_rng(20_000 + r)
        center, cov = posterior_map(post.log_posterior, post.priors, rng, args.starts, args.scan)
        lp_gap = float(post.log_posterior(center[None])[0] - post.log_posterior(truth[None])[0])
        t_fit = time.process_time() - t0
        start = rng.multivariate_normal(center, 1.5**2 * cov, args.ensembles * args.walkers)
        run = dataclasses.replace(settings, init_center=tuple(center), seed=r)
        res = SAMPLERS["emcee"].run(Target(post.likelihood, post.priors), run, seed=r,
                                   progress=False, start=start)  # fmt: skip
        draws = res.draws.reshape(-1, len(FREE))
        lo, med, hi = np.quantile(draws, [lo_q, 0.5, hi_q], axis=0)
        sd = draws.std(axis=0)
        covered = (lo <= truth) & (truth <= hi)
        hits += covered
        z.append((med - truth) / sd)
        sds.append(sd)
        steps = res.facts["steps"][0]
        # One ensemble has no R-hat across ensembles: its verdict is the other checks.
        failed = [
            k for k, ok in res.checks.items() if not ok and (k != "rhat" or args.ensembles > 1)
        ]
        rhat = [v for v in res.facts["rhat_ensembles"].values() if v is not None]
        facts.append({
            "converged": not failed, "failed_checks": failed, "steps": steps,
            "max_tau": round(max(res.facts["tau"].values()), 1), "evaluations": res.evaluations,
            "cpu_s": round(time.process_time() - t0, 1), "fit_cpu_s": round(t_fit, 1),
            "lp_map_minus_truth": round(lp_gap, 2), "rhat_max": max(rhat, default=None),
        })  # fmt: skip
        print(f"replicate {r}: {facts[-1]}, covered {covered.astype(int).tolist()}, z "
              f"{np.array2string(z[-1], precision=2, max_line_width=200)}", flush=True)  # fmt: skip
    z, sds = np.array(z), np.array(sds)
    n = len(todo)
    print(
        f"\npaper2021, {args.noise} % noise, {n} replicates, true vehicle drawn from the "
        f"prior (normal, sd {PRIOR_SD}); {args.ensembles} x {args.walkers} walkers; "
        f"{post.likelihood.describe()}"
    )
    print(f"{'parameter':<10}{'90 % coverage':>15}{'mean z':>9}{'sd z':>7}{'median sd':>12}")
    for i, name in enumerate(FREE):
        print(
            f"{name:<10}{f'{hits[i]}/{n}':>15}{z[:, i].mean():>9.2f}{z[:, i].std():>7.2f}"
            f"{np.median(sds[:, i]):>12.2e}"
        )
    conv = sum(f["converged"] for f in facts)
    print(
        f"converged {conv}/{n}; CPU {time.process_time() - t_start:.0f} s; standard error "
        f"of a mean z about {1 / np.sqrt(n):.2f}"
    )
    print(json.dumps({
        "replicates": n, "noise_percent": args.noise, "free": list(FREE),
        "likelihood": post.likelihood.describe(),
        "coverage": dict(zip(FREE, hits.tolist(), strict=True)),
        "mean_z": dict(zip(FREE, np.round(z.mean(0), 3).tolist(), strict=True)),
        "sd_z": dict(zip(FREE, np.round(z.std(0), 3).tolist(), strict=True)),
        "median_sd": dict(zip(FREE, np.median(sds, 0).tolist(), strict=True)),
        "converged": conv, "replicate_facts": facts,
    }))  # fmt: skip


if __name__ == "__main__":
    main()
