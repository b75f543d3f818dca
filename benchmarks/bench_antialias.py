"""The cost of the noise model that knows the anti-aliasing filter: "sensor_filtered" (order
12 per channel: 8 filter states, the level, the innovation) against "sensor" (order 2).

paper2021 without the engine, simulated at 1 ms and recorded at --rate Hz with the density's
noise before the filter (2.2e-5 m/s^2/sqrt(Hz)), bridge only (EI, rhoA). Per model, on one
core (CPU time of this process; the machine may be shared), median of --repeat batches of 64
sets uniform in 0.98..1.02 after a warm-up:

- plug-in: `PluginNoiseLikelihood` at held hyper-parameters (the exact filter built once);
- sampled: `NoiseHyperLikelihood` (batches of batch / 8), each set with its own
  hyper-parameters (here the same
  row, the filter run for each: `hyper_filter`; the plug-in's search, `estimate_noise`, is
  up to 600 such evaluations of one set).

The hyper-parameters are the record's own (sigma = D sqrt(rate/2), walk = drift x sqrt(dt)).

The last line is one JSON object.

    python benchmarks/bench_antialias.py [--rate 500] [--repeat 5]
"""

from __future__ import annotations

import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

import vbi_bayes as vb  # noqa: E402
from vbi_bayes.identify.inverse import InverseProblem, Measurement  # noqa: E402
from vbi_bayes.likelihood.noise_hyper import (  # noqa: E402
    NoiseHyperLikelihood,
    PluginNoiseLikelihood,
)
from vbi_bayes.simulation import simulate  # noqa: E402


def per_second(f, batch: int, repeat: int) -> float:
    """Median evaluations per CPU second of f over `repeat` batches (after one warm-up)."""
    f(batch)
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        f(batch)
        times.append(time.process_time() - t0)
    return batch / statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--batch", type=int, default=64)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    keys = ["engine.amplitude=0", "measurement.noise_percent=0", "measurement.drift=2e-5",
            "measurement.noise_density=2.2e-5", f"measurement.output_rate={args.rate}",
            "measurement.noise_stage='before_filter'"]  # fmt: skip
    model = vb.load_model("paper2021", keys)
    ds = simulate(model, warn=False).to_dataset()
    p = InverseProblem(Measurement.from_dataset(ds, list(ds["channel"].values)), model,
                       ["EI", "rhoA"])  # fmt: skip
    rng = np.random.default_rng(0)
    hyper = np.r_[
        np.full(4, 2.2e-5 * np.sqrt(0.5 * args.rate)), np.full(4, 2e-5 / np.sqrt(args.rate))
    ]
    out = {"rate": args.rate, "n_samples": int(p.measurement.n_steps)}
    for name in ("sensor", "sensor_filtered"):
        lik = NoiseHyperLikelihood(p, name)
        plugin = PluginNoiseLikelihood(lik, hyper)

        held = per_second(lambda n, f=plugin: f(rng.uniform(0.98, 1.02, (n, 2))),
                          args.batch, args.repeat)  # fmt: skip
        sampled = per_second(
            lambda n, f=lik, h=hyper: f(np.c_[rng.uniform(0.98, 1.02, (n, 2)), np.tile(h, (n, 1))]),
            max(args.batch // 8, 1), args.repeat)  # fmt: skip
        out[name] = {"plugin_per_s": held, "sampled_per_s": sampled,
                     "order": lik.channel_noise(hyper)[2].order}  # fmt: skip
        print(f"{name:16s} order {out[name]['order']:2d}: plug-in {held:8.1f} /s, sampled "
              f"{sampled:8.1f} /s", flush=True)  # fmt: skip
    for kind in ("plugin_per_s", "sampled_per_s"):
        out[f"ratio_{kind}"] = out["sensor_filtered"][kind] / out["sensor"][kind]
    print(f"sensor_filtered / sensor: plug-in {out['ratio_plugin_per_s']:.2f}, sampled "
          f"{out['ratio_sampled_per_s']:.2f}")  # fmt: skip
    print(json.dumps(out))


if __name__ == "__main__":
    main()
