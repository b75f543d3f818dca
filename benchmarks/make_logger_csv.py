"""Write a CSV the way a data logger on a real car would: what `vbi-bayes import-csv` reads.

The crossing is not the paper's kind one: the speed changes over the record (a position
table, 11.3 -> 8.1 m/s, so the wheelbase is never a whole number of samples), each channel has
its own noise level (x 1, 2, 0.5, 1.5) with AR(1) memory (phi = 0.8), and the vehicle's
suspension and tyres are a few percent off the nominal paper2021 values the analysis assumes.
The CSV has the logger's columns: time, the four accelerations and the front axle's position
x_front (as from a wheel encoder or GNSS).

    python benchmarks/make_logger_csv.py -o logger.csv
    vbi-bayes import-csv logger.csv -o logger.nc
    vbi-bayes sample logger.nc --noise-model ar1 --sampler grid -o post.nc
    vbi-bayes report post.nc -o report

The README's "A measured record, end to end" walks it through, with the figures it gives:
the vehicle's few percent off nominal are what sends a plain fit (and the white model's
posterior) to the prior bound of EI, and what the `ar1` noise model absorbs as a large,
uninformative noise on the body channels unless the vehicle is known (`--set vehicle.*`).
"""

from __future__ import annotations

import argparse
import csv

from vbi_bayes.config import load_model
from vbi_bayes.io import atomic_path
from vbi_bayes.simulation import simulate

#: The truth of this crossing: overrides of paper2021.
TRUTH = [
    "scenario.profile=[[0.0, -20.0], [2.0, 2.0], [4.0, 21.0], [6.0, 38.0], [8.0, 54.5]]",
    "vehicle.k_s1=4.64e3", "vehicle.k_s2=4.37e3", "vehicle.k_u1=6.12e4", "vehicle.m_u2=485.0",
    "measurement.noise_percent=0.01", 'measurement.noise_kind="gaussian"',
    "measurement.channel_scales=[1.0, 2.0, 0.5, 1.5]", "measurement.ar_phi=0.8",
]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", required=True)
    args = parser.parse_args()
    model = load_model("paper2021", TRUTH)
    ds = simulate(model, warn=False).to_dataset()
    channels = list(ds["channel"].values)
    acc, x = ds["acceleration"].values, ds["x_front"].values
    with atomic_path(args.output) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        out = csv.writer(fh)
        out.writerow(["time", *channels, "x_front"])
        for k, t in enumerate(ds["time"].values):
            out.writerow([f"{t:.6f}", *(f"{a:.9e}" for a in acc[k]), f"{x[k]:.6f}"])
    print(f"wrote {args.output}: {len(x)} samples, x_front {x[0]:.2f} .. {x[-1]:.2f} m")


if __name__ == "__main__":
    main()
