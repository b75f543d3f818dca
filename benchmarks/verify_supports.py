"""Partly fixed supports identified as simply supported (issue 19): what one speed and a
second speed show.

Records of the paper vehicle over the paper bridge with rotational springs of 1e9 N m/rad at
both supports (`[bridge] k_rot1 = k_rot2 = 1e9`, k L / EI = 0.19), 0.01 % uniform noise, at
10 m/s and at 14 m/s, and at 25 m/s (each pass its own noise seed). Each pass's posterior of
EI and rhoA (free, the default priors and whitened likelihood, the grid engine: exact on its
grid) is
computed with the identification model simply supported (springs left out: the user's usual
model) and, as the control, with the true springs. Printed: each posterior's median and sd of
EI and rhoA and what its model checks say, and each faster pass's EI difference from the
10 m/s one in units of their combined sd. Last line: JSON.

    python benchmarks/verify_supports.py
"""

from __future__ import annotations

import json
import time

import numpy as np

import vbi_bayes as vb

FREE = ("EI", "rhoA")
SPEEDS = ((10.0, 7), (14.0, 8), (25.0, 9))  # m/s, noise seed; 25 m/s: how far it holds
SPRINGS = 1e9  # N m/rad at both supports


def truth_model(speed: float, seed: int, k_rot: float):
    return vb.load_model(
        "paper2021",
        [
            f"scenario.speed={speed!r}",
            "measurement.noise_percent=0.01",
            f"measurement.seed={seed}",
            f"bridge.k_rot1={k_rot!r}",
            f"bridge.k_rot2={k_rot!r}",
        ],
    )


def summary(tree) -> dict:
    post = tree["posterior"]
    row: dict = {
        n: {"median": float(np.median(post[n].values)), "sd": float(post[n].std())} for n in FREE
    }
    # What the posterior's own model checks (residual whiteness, noise level) say.
    row["model_adequate"] = tree.attrs.get("model_adequate")
    row["model_warning"] = tree.attrs.get("model_warning", "")
    return row


def main() -> None:
    out: dict = {}
    for speed, seed in SPEEDS:
        data = vb.simulate(truth_model(speed, seed, SPRINGS))
        for label, k_model in (
            ("simply supported model", 0.0),
            ("model with the springs", SPRINGS),
        ):
            t0 = time.perf_counter()
            tree = vb.sample(data, model=truth_model(speed, seed, k_model), free=list(FREE),
                             sampler="grid", progress=False)  # fmt: skip
            row = summary(tree)
            row["wall_s"] = time.perf_counter() - t0
            out.setdefault(label, {})[f"{speed:g} m/s"] = row
            print(f"{speed:g} m/s, {label}: "
                  + ", ".join(f"{n} median {row[n]['median']:.5f} sd {row[n]['sd']:.5f}"
                              for n in FREE)
                  + f"; model checks: adequate {row['model_adequate']}"
                  + (f" ({row['model_warning']})" if row["model_warning"] else "")
                  + f" ({row['wall_s']:.0f} s)")  # fmt: skip
    for label, rows in out.items():
        a = rows[f"{SPEEDS[0][0]:g} m/s"]["EI"]
        for speed, _ in SPEEDS[1:]:
            b = rows[f"{speed:g} m/s"]["EI"]
            z = (b["median"] - a["median"]) / np.hypot(a["sd"], b["sd"])
            rows[f"EI {speed:g} - 10 m/s / combined sd"] = float(z)
            print(f"{label}: EI at {speed:g} m/s - EI at 10 m/s = "
                  f"{b['median'] - a['median']:+.5f}, {z:+.1f} combined sds")  # fmt: skip
    print(json.dumps(out))


if __name__ == "__main__":
    main()
