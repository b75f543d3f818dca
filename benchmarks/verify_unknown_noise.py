"""Unknown noise verification: 90 % coverage of (EI, rhoA) when the sensor noise is not the
white, equal-level noise the whitened likelihood assumes.

Cases (paper2021, Gaussian noise at 0.01 %): "scales", a different level per channel (x 1, 2,
0.5, 1.5 on z_s1, z_s2, z_u1, z_u2); "ar1", AR(1) noise with phi = 0.9 on every channel. Per
replicate (new road and noise seeds), exact 2-D grid posteriors (uniform priors 0.5..1.5):

- baseline: the whitened likelihood as it is (white, one sd, marginalised);
- matched: the noise model "channels" (scales) or "ar1" with its hyper-parameters estimated by
  maximum likelihood at the baseline's posterior mode (`estimate_noise`), then held fixed
  (a plug-in, empirical-Bayes posterior).

Prints one line per replicate, then as the last line one JSON object. About 1 minute per
replicate on one core.

    python benchmarks/verify_unknown_noise.py --case scales [--replicates 20]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from vbi_bayes.config import load_model
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.inference.calibration import grid_intervals, replicate_model
from vbi_bayes.inference.likelihood import make_likelihood
from vbi_bayes.inference.noise_hyper import NoiseHyperLikelihood, estimate_noise
from vbi_bayes.simulate import noise_amplitude, simulate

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", choices=tuple(CASES), required=True)
    parser.add_argument("--replicates", type=int, default=20)
    args = parser.parse_args()
    overrides, noise_model = CASES[args.case]
    base = load_model("paper2021", ['measurement.noise_kind="gaussian"', *overrides])
    hits = {"baseline": np.zeros(2, int), "matched": np.zeros(2, int)}
    for r in range(args.replicates):
        m = replicate_model(base, r, 0.01)
        sim = simulate(m, warn=False)
        ds = sim.to_dataset()
        A = noise_amplitude(sim.acceleration_clean, sim.vehicle, 0.01)
        p = InverseProblem(Measurement.from_dataset(ds, list(ds["channel"].values)), m,
                           ["EI", "rhoA"])  # fmt: skip
        white = grid_intervals(BoxPosterior(make_likelihood("whitened", p)), [1.0, 1.0], n=41)
        lik = NoiseHyperLikelihood(p, noise_model)
        hyper = estimate_noise(lik, white.mode, A)
        matched = grid_intervals(
            BoxPosterior(lambda x, h=hyper, f=lik: f(np.hstack([x, np.tile(h, (len(x), 1))]))),
            white.mode, n=41,
        )  # fmt: skip
        hits["baseline"] += white.covers(np.ones(2))
        hits["matched"] += matched.covers(np.ones(2))
        print(f"replicate {r}: baseline {white.covers(np.ones(2)).tolist()}, matched "
              f"{matched.covers(np.ones(2)).tolist()}, hyper / A: "
              f"{np.round(hyper[:4] / A, 3).tolist()} phi {np.round(hyper[4:], 3).tolist()}",
              flush=True)  # fmt: skip
    print(
        f"{args.case}, {args.replicates} replicates: 90 % intervals cover (EI, rhoA): "
        f"baseline {hits['baseline'].tolist()}, matched {hits['matched'].tolist()}"
    )
    print(json.dumps({"case": args.case, "replicates": args.replicates,
                      **{k: v.tolist() for k, v in hits.items()}}))  # fmt: skip


if __name__ == "__main__":
    main()
