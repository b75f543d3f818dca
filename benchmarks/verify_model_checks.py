"""The verdict on the model (posterior.adequacy) on data the identification model did not make.

For each case, records are made (our simulator with something the identification model does
not have, or VBI-2D's independent records), noise is added with seeds 1..N at the given level
(uniform, the paper's), and `vb.sample(..., free=EI,rhoA, sampler="grid")` is run with the
nominal paper2021 model (``--free EI,rhoA,c_u1,c_u2``: the matching parameters freed too, with
the sampler auto; their posterior mean and sd are printed). Printed per case: how often the
model was judged adequate, how often the posterior was wrong (|z| > 3 for EI or rhoA, or the
truth outside a 90 % interval), and how often both (the failure the checks exist to prevent),
with the median fitted-sd ratio and Ljung-Box p, and the first culprit of the misfit warnings
(the held parameter that gains the most log-likelihood when freed, `posterior.culprits`).
Last line: the table as JSON.

    python benchmarks/verify_model_checks.py [--seeds 5] [--noise 0.01] [--cases all]
        [--free EI,rhoA[,...]]
"""

from __future__ import annotations

import argparse
import gzip
import json
import time
from pathlib import Path

import numpy as np

import vbi_bayes as vb
from vbi_bayes.config import load_model
from vbi_bayes.simulation import simulate


def _find_vbi2d() -> Path:
    """shared/data/vbi2d beside the checkout (or beside a folder above it: worktrees)."""
    for folder in Path(__file__).resolve().parents[1:]:
        candidate = folder / "shared" / "data" / "vbi2d"
        if candidate.is_dir():
            return candidate
    raise SystemExit("shared/data/vbi2d not found beside the checkout")


VBI2D = _find_vbi2d()
NOMINAL = load_model("paper2021")


def _ours(overrides, gain=None, recorded_speed=None):
    """A clean record of our simulator under `overrides` (and a gain on one channel, or a
    speed recorded other than the true one)."""

    def make():
        ds = simulate(load_model("paper2021", ["measurement.noise_percent=0", *overrides]))
        ds = ds.to_dataset()
        if gain is not None:
            channel, factor = gain
            acc = ds["acceleration"].values.copy()
            acc[:, list(ds["channel"].values).index(channel)] *= factor
            ds["acceleration"] = (ds["acceleration"].dims, acc)
        if recorded_speed is not None:
            ds.attrs["speed"] = recorded_speed
        return ds

    return make


def _vbi2d(name):
    """A VBI-2D record (clean), imported as `vbi-bayes import-csv` does."""

    def make():
        import tempfile

        from vbi_bayes.config import model_to_toml
        from vbi_bayes.io import read_csv_measurement
        from vbi_bayes.physics.vehicle import build_vehicle

        model = load_model("paper2021", ["engine.amplitude=0"])
        with tempfile.TemporaryDirectory() as tmp:
            csv = Path(tmp) / "record.csv"
            csv.write_bytes(gzip.open(VBI2D / name).read())
            ds = read_csv_measurement(csv, build_vehicle(model.vehicle).dof_names, 10.0, -20.0)
        ds.attrs["model_toml"] = model_to_toml(model)
        return ds

    return make


CASES = {
    "correct (our simulator)": _ours([]),
    "VBI-2D, 60 elements": _vbi2d("case1_cu0.csv.gz"),
    "VBI-2D, tyre damping 1000": _vbi2d("case2_cu1000.csv.gz"),
    "vehicle off (k_s1 +5 %, c_s2 -10 %, m_s +3 %)": _ours(
        ["vehicle.k_s1=4725.0", "vehicle.c_s2=1800.0", "vehicle.m_s=9270.0"]
    ),
    "+2 % gain on z_s1": _ours([], gain=("z_s1", 1.02)),
    "damping ratio 0.025": _ours(["bridge.damping_ratio=0.025"]),
    "true speed 10.1 m/s, recorded 10.0": _ours(["scenario.speed=10.1"], recorded_speed=10.0),
    "our simulator, tyre damping 1000": _ours(["vehicle.c_u1=1000.0", "vehicle.c_u2=1000.0"]),
    "body channels 5 ms late": _ours(["measurement.delay_body=0.005"]),
    "bridge meshed with 24 elements": _ours(
        ["bridge.n_elements=24", "bridge.EI=1.56e11", "bridge.rhoA=3000.0"]
    ),
}


def add_noise(ds, percent, seed):
    """The paper's uniform noise: A = p/100 x the largest absolute unsprung acceleration."""
    acc = ds["acceleration"].values
    channels = list(ds["channel"].values)
    unsprung = [channels.index(c) for c in ("z_u1", "z_u2")]
    A = percent / 100 * np.max(np.abs(acc[:, unsprung]))
    rng = np.random.default_rng(seed)
    out = ds.copy()
    out["acceleration"] = (ds["acceleration"].dims, acc + rng.uniform(-A, A, acc.shape))
    out.attrs.update(noise_amplitude=A, noise_kind="uniform", noise_percent=percent)
    return out, A / np.sqrt(3.0)


def run_case(name, make, seeds, percent, free=("EI", "rhoA")):
    clean = make()
    rows = []
    for seed in range(1, seeds + 1):
        ds, sensor_sd = add_noise(clean, percent, 1000 + seed)
        model = load_model(
            "paper2021",
            [
                f"measurement.noise_sd={float(sensor_sd)!r}",
                *(["engine.amplitude=0"] if "VBI" in name else []),
            ],
        )
        sampler = "grid" if len(free) <= 2 else "auto"
        tree = vb.sample(ds, model, free=list(free), sampler=sampler, progress=False)
        checks = json.loads(tree.attrs["model_checks"])
        z, covered = [], []
        for p in ("EI", "rhoA"):
            x = tree["posterior"][p].values.ravel()
            z.append((x.mean() - 1.0) / x.std())
            lo, hi = np.quantile(x, [0.05, 0.95])
            covered.append(lo <= 1.0 <= hi)
        wrong = max(abs(v) for v in z) > 3 or not all(covered)
        rows.append({
            "adequate": int(tree.attrs.get("model_adequate", -1)),
            "wrong": bool(wrong),
            "z_EI": float(z[0]),
            "z_rhoA": float(z[1]),
            "sd_ratio": checks["figures"].get("noise_sd_ratio"),
            "ljung_box_p": checks["figures"]["ljung_box_p"],
            # the held parameters ranked by their log-likelihood gain (posterior.culprits)
            "culprits": dict(list(checks.get("culprit_gains", {}).items())[:3]),
            **{f"{p}_mean_sd": [float(tree["posterior"][p].mean()),
                                float(tree["posterior"][p].std())] for p in free[2:]},
        })  # fmt: skip
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--noise", type=float, default=0.01, help="percent (default 0.01)")
    parser.add_argument("--cases", nargs="*", default=None, help="substrings of case names")
    parser.add_argument("--free", default="EI,rhoA", help="free parameters (EI, rhoA first)")
    args = parser.parse_args()
    table = {}
    print(f"{'case':46s} {'adequate':>9s} {'wrong':>6s} {'both':>5s} {'sd ratio':>9s} "
          f"{'LB p':>8s} {'z EI':>14s}  s")  # fmt: skip
    for name, make in CASES.items():
        if args.cases and not any(c in name for c in args.cases):
            continue
        t = time.perf_counter()
        free = tuple(args.free.split(","))
        if free[:2] != ("EI", "rhoA"):
            raise SystemExit("--free: EI,rhoA first")
        rows = run_case(name, make, args.seeds, args.noise, free)
        n = len(rows)
        adequate = sum(r["adequate"] == 1 for r in rows)
        wrong = sum(r["wrong"] for r in rows)
        both = sum(r["adequate"] == 1 and r["wrong"] for r in rows)
        ratio = np.median([r["sd_ratio"] for r in rows if r["sd_ratio"] is not None] or [np.nan])
        p = np.median([r["ljung_box_p"] for r in rows])
        zs = [r["z_EI"] for r in rows]
        top = sorted({next(iter(r["culprits"]), "-") for r in rows if r["adequate"] == 0})
        print(
            f"{name:46s} {adequate:>5d}/{n:<3d} {wrong:>3d}/{n:<2d} {both:>3d}  {ratio:9.3g} "
            f"{p:8.2g} {min(zs):+6.1f}..{max(zs):+6.1f}  {time.perf_counter() - t:.0f}  "
            f"first culprit: {', '.join(top) or '-'}"
        )
        table[name] = rows
    print(json.dumps({"noise_percent": args.noise, "seeds": args.seeds, "free": args.free,
                      "cases": table}))  # fmt: skip


if __name__ == "__main__":
    main()
