"""Verification: the default engine (auto) against the exact grid posterior (issue 7).

Cases (paper preset, uniform noise, priors uniform:0.5:3): 1-D rhoA at 0.1 % noise with
--init prior, 1-D rhoA at 0.3 % and at 1 % noise, and 2-D EI & rhoA at 0.3 % noise. For each,
the mass of every mode the grid found (partitioned by `modes.assign`, so both engines use the
same mode regions) and the 5/50/95 % marginal quantiles. Pass: every mode mass within 3 Monte
Carlo standard errors or 1.5 percentage points, every quantile within 4 MC standard errors
(of the sampler; the grid is exact to its resolution). Prints a table per case; last line JSON.

    ./dev run python benchmarks/verify_multimodal.py [--case N ...]
"""

from __future__ import annotations

import argparse
import json
import time

import arviz_stats as azs
import numpy as np

from vbi_bayes.config import load_model
from vbi_bayes.inference.diagnostics import pooled_chains
from vbi_bayes.inference.engines.base import EngineResult
from vbi_bayes.inference.modes import modes_from_dataset
from vbi_bayes.inference.posterior import (
    InferenceSettings,
    build_posterior,
    sample_posterior,
    sampler_settings,
)
from vbi_bayes.inference.tree import mode_table
from vbi_bayes.simulate import simulate

CASES = [
    ("0.1 % 1-D init prior", 0.1, ("rhoA",), "prior"),
    ("0.3 % 1-D", 0.3, ("rhoA",), "fit"),
    ("1 % 1-D", 1.0, ("rhoA",), "fit"),
    ("0.3 % 2-D", 0.3, ("EI", "rhoA"), "fit"),
]
QUANTILES = (0.05, 0.5, 0.95)


def _weighted_quantile(x: np.ndarray, w: np.ndarray, q: float) -> float:
    order = np.argsort(x)
    cdf = np.cumsum(w[order])
    cdf = (cdf - 0.5 * w[order]) / cdf[-1]
    return float(np.interp(q, cdf, x[order]))


def run_case(label: str, noise: float, free: tuple[str, ...], init: str) -> dict:
    model = load_model("paper2021", [f"measurement.noise_percent={noise!r}"])
    ds = simulate(model, warn=False).to_dataset()
    st = InferenceSettings(free=free, priors={n: "uniform:0.5:3" for n in free}, init=init)
    post = build_posterior(ds, model, st)
    t0 = time.perf_counter()
    grid = sample_posterior(post, sampler_settings(st, progress=False), model=model, engine="grid")
    t_grid = time.perf_counter() - t0
    t0 = time.perf_counter()
    auto = sample_posterior(post, sampler_settings(st, progress=False), model=model)
    t_auto = time.perf_counter() - t0
    modes = modes_from_dataset(grid["modes"].to_dataset(), free)
    draws = np.stack([auto.posterior[n].values for n in free], -1)
    k = int(auto.attrs["n_ensembles"])
    result = EngineResult("emcee", draws, draws[..., 0] * 0, draws[..., 0] * 0, k, True)
    table = mode_table(result, free, modes)
    exact = grid["modes"]["mass"].values
    mass, mcse = table["mass"].values, table["mass_mcse"].values
    rows, ok = [], True
    for j in range(len(exact)):
        if max(exact[j], mass[j]) < 0.001:
            continue
        good = abs(mass[j] - exact[j]) <= max(3 * mcse[j], 0.015)
        ok &= good
        rows.append(f"  {table['mode'].values[j]:>8}: grid {exact[j]:.4f}  auto {mass[j]:.4f}"
                    f" +- {mcse[j]:.4f}  {'ok' if good else 'FAIL'}")  # fmt: skip
    w = grid["weighted"]["weight"].values
    for i, name in enumerate(free):
        x_grid = grid["weighted"][name].values
        along = pooled_chains(draws[..., i], k, draws.shape[0] // k, interleave=False)
        for q in QUANTILES:
            ref = _weighted_quantile(x_grid, w, q)
            got = float(np.quantile(draws[..., i], q))
            se = float(azs.mcse(along, method="quantile", prob=q))
            good = abs(got - ref) <= 4 * se
            ok &= good
            rows.append(f"  {name} q{q:.2f}: grid {ref:.5f}  auto {got:.5f} +- {se:.5f}"
                        f"  {'ok' if good else 'FAIL'}")  # fmt: skip
    print(f"{label}: auto converged {auto.attrs['converged']} steps {auto.attrs['steps']} "
          f"evaluations {auto.attrs['evaluations']} ({t_auto:.0f} s); grid "
          f"{grid.attrs['evaluations']} evaluations ({t_grid:.0f} s)")  # fmt: skip
    print("\n".join(rows))
    print(f"  -> {'PASS' if ok else 'FAIL'}", flush=True)
    return {"case": label, "pass": bool(ok), "converged": int(auto.attrs["converged"]),
            "auto_s": round(t_auto, 1), "grid_s": round(t_grid, 1),
            "auto_evaluations": int(auto.attrs["evaluations"]),
            "main_mode_mass_grid": float(exact[0]),
            "main_mode_mass_auto": float(mass[0])}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", type=int, action="append", help="case index (default all)")
    args = parser.parse_args()
    picked = [CASES[i] for i in (args.case or range(len(CASES)))]
    results = [run_case(*c) for c in picked]
    print(json.dumps({"verify_multimodal": results, "all_pass": all(r["pass"] for r in results)}))


if __name__ == "__main__":
    main()
