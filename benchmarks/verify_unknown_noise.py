"""Unknown noise verification: 90 % coverage of (EI, rhoA) when the sensor noise is not the
white, equal-level noise the whitened likelihood assumes.

Cases (paper2021, Gaussian noise at 0.01 %): "scales", a different level per channel (x 1, 2,
0.5, 1.5 on z_s1, z_s2, z_u1, z_u2); "ar1", AR(1) noise with phi = 0.9 on every channel. Per
replicate (new road and noise seeds), exact 2-D grid posteriors (uniform priors 0.5..1.5):

- baseline: the whitened likelihood as it is (white, one sd, marginalised);
- matched: the noise model "channels" (scales) or "ar1" with its hyper-parameters estimated by
  maximum likelihood at the baseline's posterior mode (`estimate_noise`), then held fixed
  (a plug-in, empirical-Bayes posterior; the one exact filter of those hyper-parameters);
- sampled (the first --sampled replicates): the hyper-parameters sampled with EI, rhoA
  (`NoiseHyperLikelihood`, the default priors of `default_noise_priors`) by emcee, --walkers
  walkers (DE / DE-snooker moves, as the engine's) from a small ball about the plug-in
  estimate, --steps steps, the first half dropped; 90 % intervals from the draws' quantiles.
  Each run prints its acceptance and emcee's autocorrelation time of EI and rhoA (the chain
  is --steps / 2 long: at least 50 tau is the engine's convergence rule).

Prints one line per replicate, then as the last line one JSON object. Plug-in: about 20 s per
replicate on one core; sampled: about 2 minutes each (loaded 2-core VM).

    python benchmarks/verify_unknown_noise.py --case scales [--replicates 20] [--sampled 3]
"""

from __future__ import annotations

import argparse
import json
import time

import emcee
import numpy as np

from vbi_bayes.config import load_model
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood import make_likelihood
from vbi_bayes.likelihood.noise_hyper import (
    NoiseHyperLikelihood,
    PluginNoiseLikelihood,
    default_noise_priors,
    estimate_noise,
)
from vbi_bayes.posterior.calibration import grid_intervals, replicate_model
from vbi_bayes.priors.distributions import Uniform
from vbi_bayes.priors.prior_set import PriorSet
from vbi_bayes.simulation import noise_amplitude, simulate

CASES = {
    "scales": (["measurement.channel_scales=[1.0, 2.0, 0.5, 1.5]"], "channels"),
    "ar1": (["measurement.ar_phi=0.9"], "ar1"),
}


class BoxPosterior:
    """log p = log L + a uniform prior on [0.5, 1.5]^2 (what `grid_intervals` needs)."""

    names = ("EI", "rhoA")

    def __init__(self, log_likelihood):
        self.log_likelihood = log_likelihood

    def log_posterior(self, x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(x)
        inside = np.all((x >= 0.5) & (x <= 1.5), axis=1)
        out = np.full(x.shape[0], -np.inf)
        if np.any(inside):
            out[inside] = self.log_likelihood(x[inside])
        return out


def sampled_intervals(
    lik: NoiseHyperLikelihood,
    start: np.ndarray,
    white_sd: float,
    walkers: int,
    steps: int,
    seed: int,
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """90 % intervals of (EI, rhoA) with the hyper-parameters sampled; and run facts."""
    priors = PriorSet({"EI": Uniform(0.5, 1.5), "rhoA": Uniform(0.5, 1.5),
                       **default_noise_priors(lik, white_sd)})  # fmt: skip

    def log_post(x: np.ndarray) -> np.ndarray:
        lp = priors.logpdf(x)
        out = np.full(len(x), -np.inf)
        ok = np.isfinite(lp)
        if ok.any():
            out[ok] = lp[ok] + lik(x[ok])
        return out

    rng = np.random.default_rng(seed)
    ndim = start.size
    lo, hi = priors.support
    start = np.clip(start, lo + 0.01 * (hi - lo), hi - 0.01 * (hi - lo))  # inside the prior
    p0 = start * (1.0 + 1e-3 * rng.standard_normal((walkers, ndim)))
    moves = [(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)]
    sampler = emcee.EnsembleSampler(walkers, ndim, log_post, vectorize=True, moves=moves)
    sampler._random = np.random.mtrand.RandomState(seed)
    t0 = time.perf_counter()
    sampler.run_mcmc(p0, steps, progress=False)
    wall = time.perf_counter() - t0
    chain = sampler.get_chain(discard=steps // 2)
    tau = emcee.autocorr.integrated_time(chain[:, :, :2], quiet=True)
    flat = chain[:, :, :2].reshape(-1, 2)
    lo, hi = np.quantile(flat, [0.05, 0.95], axis=0)
    facts = {"acceptance": float(np.mean(sampler.acceptance_fraction)),
             "tau_EI": float(tau[0]), "tau_rhoA": float(tau[1]),
             "evaluations_per_s": walkers * steps / wall}  # fmt: skip
    return lo, hi, facts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", choices=tuple(CASES), required=True)
    parser.add_argument("--replicates", type=int, default=20)
    parser.add_argument(
        "--sampled",
        type=int,
        default=0,
        help="replicates (the first ones) also run with sampled hyper-parameters",
    )
    parser.add_argument("--walkers", type=int, default=24)
    parser.add_argument("--steps", type=int, default=1200)
    args = parser.parse_args()
    overrides, noise_model = CASES[args.case]
    base = load_model("paper2021", ['measurement.noise_kind="gaussian"', *overrides])
    hits = {"baseline": np.zeros(2, int), "matched": np.zeros(2, int),
            "sampled": np.zeros(2, int)}  # fmt: skip
    for r in range(args.replicates):
        m = replicate_model(base, r, 0.01)
        sim = simulate(m, warn=False)
        ds = sim.to_dataset()
        A = noise_amplitude(sim.acceleration_clean, sim.vehicle, 0.01)
        p = InverseProblem(Measurement.from_dataset(ds, list(ds["channel"].values)), m,
                           ["EI", "rhoA"])  # fmt: skip
        white_lik = make_likelihood("whitened", p)
        white = grid_intervals(BoxPosterior(white_lik), [1.0, 1.0], n=41)
        lik = NoiseHyperLikelihood(p, noise_model)
        hyper = estimate_noise(lik, white.mode, A)
        matched = grid_intervals(BoxPosterior(PluginNoiseLikelihood(lik, hyper)), white.mode,
                                 n=41)  # fmt: skip
        hits["baseline"] += white.covers(np.ones(2))
        hits["matched"] += matched.covers(np.ones(2))
        line = (f"replicate {r}: baseline {white.covers(np.ones(2)).tolist()}, matched "
                f"{matched.covers(np.ones(2)).tolist()}, hyper / A: "
                f"{np.round(hyper[:4] / A, 3).tolist()} phi "
                f"{np.round(hyper[4:], 3).tolist()}")  # fmt: skip
        if r < args.sampled:
            Q, _, n = white_lik.terms(white.mode[None, :])
            lo, hi, facts = sampled_intervals(lik, np.r_[white.mode, hyper],
                                              float(np.sqrt(Q[0] / n)), args.walkers,
                                              args.steps, r)  # fmt: skip
            cov = (lo <= 1.0) & (1.0 <= hi)
            hits["sampled"] += cov
            line += (f", sampled {cov.tolist()} (acceptance {facts['acceptance']:.2f}, tau "
                     f"EI {facts['tau_EI']:.0f}, rhoA {facts['tau_rhoA']:.0f} steps, "
                     f"{facts['evaluations_per_s']:.0f} evaluations/s)")  # fmt: skip
        print(line, flush=True)
    print(
        f"{args.case}, {args.replicates} replicates: 90 % intervals cover (EI, rhoA): "
        f"baseline {hits['baseline'].tolist()}, matched {hits['matched'].tolist()}"
        + (
            f"; sampled ({args.sampled} replicates) {hits['sampled'].tolist()}"
            if args.sampled
            else ""
        )  # fmt: skip
    )
    print(json.dumps({"case": args.case, "replicates": args.replicates,
                      "sampled_replicates": args.sampled,
                      **{k: v.tolist() for k, v in hits.items()}}))  # fmt: skip


if __name__ == "__main__":
    main()
