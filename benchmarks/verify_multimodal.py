"""Verification: the scan-informed MCMC (sampler mcmc: emcee with the likelihood scan's modes
and mode-jump moves, what the default sampler auto was until issue 22, and what auto now falls
back to) against the exact grid posterior (issue 7). (auto itself takes the exact grid in
1-D, so it would compare the grid with itself.)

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

from vbi_bayes.config import load_model
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.grid_check import compare_with_grid
from vbi_bayes.posterior.run import sample_posterior
from vbi_bayes.posterior.settings import InferenceSettings, sampler_settings
from vbi_bayes.simulation import simulate

CASES = [
    ("0.1 % 1-D init prior", 0.1, ("rhoA",), "prior"),
    ("0.3 % 1-D", 0.3, ("rhoA",), "fit"),
    ("1 % 1-D", 1.0, ("rhoA",), "fit"),
    ("0.3 % 2-D", 0.3, ("EI", "rhoA"), "fit"),
]


def run_case(label: str, noise: float, free: tuple[str, ...], init: str) -> dict:
    model = load_model("paper2021", [f"measurement.noise_percent={noise!r}"])
    ds = simulate(model, warn=False).to_dataset()
    st = InferenceSettings(free=free, priors={n: "uniform:0.5:3" for n in free}, init=init)
    post = build_posterior(ds, model, st)
    t0 = time.perf_counter()
    grid = sample_posterior(post, sampler_settings(st, progress=False), model=model, sampler="grid")
    t_grid = time.perf_counter() - t0
    t0 = time.perf_counter()
    auto = sample_posterior(post, sampler_settings(st, progress=False), model=model,
                            sampler="mcmc")  # fmt: skip
    t_auto = time.perf_counter() - t0
    rows = compare_with_grid(grid, auto)
    ok = all(r.ok for r in rows)
    exact, mass = rows[0].exact, rows[0].sampled  # the main mode comes first
    lines = [f"  {r.what:>22}: grid {r.exact:.5f}  auto {r.sampled:.5f} +- {r.mcse:.5f}"
             f"  {'ok' if r.ok else 'FAIL'}" for r in rows]  # fmt: skip
    print(f"{label}: auto converged {auto.attrs['converged']} steps {auto.attrs['steps']} "
          f"evaluations {auto.attrs['evaluations']} ({t_auto:.0f} s); grid "
          f"{grid.attrs['evaluations']} evaluations ({t_grid:.0f} s)")  # fmt: skip
    print("\n".join(lines))
    print(f"  -> {'PASS' if ok else 'FAIL'}", flush=True)
    return {"case": label, "pass": bool(ok), "converged": int(auto.attrs["converged"]),
            "auto_s": round(t_auto, 1), "grid_s": round(t_grid, 1),
            "auto_evaluations": int(auto.attrs["evaluations"]),
            "main_mode_mass_grid": float(exact),
            "main_mode_mass_auto": float(mass)}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", type=int, action="append", help="case index (default all)")
    args = parser.parse_args()
    picked = [CASES[i] for i in (args.case or range(len(CASES)))]
    results = [run_case(*c) for c in picked]
    print(json.dumps({"verify_multimodal": results, "all_pass": all(r["pass"] for r in results)}))


if __name__ == "__main__":
    main()
