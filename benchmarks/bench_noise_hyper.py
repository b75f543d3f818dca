"""Speed of the noise models' log-likelihoods, side by side, on one core.

Paper grid (7,700 points, 10 m/s, Gaussian AR(1) noise phi = 0.9 at 0.01 %), batches of 64
random sets about the truth (EI, rhoA within 1 %; hyper-parameters within 20 % in sd, phi in
0.5..0.95): the white whitened likelihood (the baseline), the `ar1` plug-in (its one exact
filter, built once), and the sampled hyper-parameters of `channels` and `ar1` (every set its
own filter, `hyper_filter`), plus that path's log L against the exact per-set filter.

    python benchmarks/bench_noise_hyper.py [--batches 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from vbi_bayes.config import load_model
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood import make_likelihood
from vbi_bayes.likelihood.noise_hyper import NoiseHyperLikelihood, PluginNoiseLikelihood
from vbi_bayes.simulation import simulate


def rate(f, batches: list[np.ndarray]) -> float:
    """Evaluations per second of f over the batches (after one warm-up call)."""
    f(batches[0][:2])
    t0 = time.perf_counter()
    for b in batches:
        f(b)
    return sum(len(b) for b in batches) / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, default=3)
    args = parser.parse_args()
    model = load_model("paper2021", ["measurement.noise_percent=0.01",
                                     'measurement.noise_kind="gaussian"',
                                     "measurement.ar_phi=0.9"])  # fmt: skip
    ds = simulate(model, warn=False).to_dataset()
    p = InverseProblem(Measurement.from_dataset(ds, list(ds["channel"].values)), model,
                       ["EI", "rhoA"])  # fmt: skip
    rng = np.random.default_rng(0)
    sd = float(ds.attrs["noise_amplitude"])

    def sets(k: int, ar: bool) -> list[np.ndarray]:
        out = []
        for _ in range(args.batches):
            x = 1.0 + 0.01 * rng.standard_normal((64, 2))
            h = sd * np.exp(0.2 * rng.standard_normal((64, 4)))
            phi = rng.uniform(0.5, 0.95, (64, 4)) if ar else np.empty((64, 0))
            out.append(np.hstack([x, h, phi])[:, : 2 + k])
        return out

    white = make_likelihood("whitened", p)
    ar1 = NoiseHyperLikelihood(p, "ar1")
    channels = NoiseHyperLikelihood(p, "channels")
    plugin = PluginNoiseLikelihood(ar1, np.r_[np.full(4, sd), np.full(4, 0.9)])
    bridge = sets(0, False)
    print(f"white whitened (baseline): {rate(white, bridge):,.0f} evaluations/s")
    print(f"ar1 plug-in (one exact filter): {rate(plugin, bridge):,.0f} evaluations/s")
    print(f"channels sampled: {rate(channels, sets(4, False)):,.0f} evaluations/s")
    ar_sets = sets(8, True)
    print(f"ar1 sampled: {rate(ar1, ar_sets):,.0f} evaluations/s")
    fast = ar1(ar_sets[0][:4])
    exact = []
    for row in ar_sets[0][:4]:
        m = ar1.noise_model_for(row[2:])
        q = m.mahalanobis(p.residual(row[None, :2]))[0]
        exact.append(-0.5 * (q + m.logdet + m.n * np.log(2 * np.pi)))
    print(f"ar1 sampled vs the exact per-set filter: |d log L| <= "
          f"{np.max(np.abs(fast - exact)):.1e} (log L about {np.mean(exact):.3g})")  # fmt: skip


if __name__ == "__main__":
    main()
