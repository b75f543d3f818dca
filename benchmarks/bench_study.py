"""Throughput of a noise study: replicates per minute with 1 and 2 workers (issue 9).

A small study on a short record of the paper scenario (dt = 4 ms, 6 s; EI and rhoA free,
whitened and iid posteriors on the exact grid, the J minimum by differential evolution), run
four ways: in this process (1 worker), the local process pool with 2 workers, and a Dask
LocalCluster (processes) with 1 and 2 workers. Every run writes a fresh STUDY.nc; the clock
covers run_study (worker start-up and kernel warm-up included; the LocalCluster itself is
started before). Reported per run: replicates per minute overall and after start-up (start-up
= until the first replicate could begin); scaling efficiency = rate with 2 workers / (2 x rate
with 1); overhead per replicate after start-up = (steady wall x workers - sum of the
replicates' own wall times) / replicates, against the replicate's posterior (sampling) time.
Last line: one JSON object.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from vbi_bayes.config import load_model
from vbi_bayes.study.design import StudyDesign
from vbi_bayes.study.execution import run_study

SHORT = ["scenario.dt=0.004", "scenario.duration=6.0"]
REPLICATES = int(os.environ.get("VBI_BENCH_REPLICATES", "6"))  # per level, two levels


def _design() -> StudyDesign:
    return StudyDesign(load_model("paper2021", SHORT), levels=(0.01, 0.03), replicates=REPLICATES)


def _measure(name: str, n_workers: int, folder: Path, **where) -> dict:
    design = _design()
    arrivals: list[tuple[float, float]] = []  # (clock, the replicate's own wall time)
    start = time.perf_counter()
    ds = run_study(design, folder / f"{name}.nc", progress=False,
                   on_result=lambda r: arrivals.append((time.perf_counter(), r["wall_s"])),
                   **where)  # fmt: skip
    wall = time.perf_counter() - start
    n = int(ds["done"].sum())
    own = float(ds["replicate_wall_s"].sum())
    sampling = float(ds["posterior_wall_s"].sum("likelihood").mean())
    # Start-up: processes, imports, the design's transfer and the kernel warm-up, until the
    # first replicate could begin; the rest is the steady state a long study sees.
    startup = arrivals[0][0] - start - arrivals[0][1]
    steady = wall - startup
    overhead = (steady * n_workers - own) / n
    out = {
        "run": name, "workers": n_workers, "replicates": n, "wall_s": round(wall, 2),
        "startup_s": round(startup, 2),
        "replicates_per_min": round(60 * n / wall, 2),
        "steady_replicates_per_min": round(60 * n / steady, 2),
        "replicate_s": round(own / n, 3), "sampling_s": round(sampling, 3),
        "overhead_s": round(overhead, 3), "overhead_fraction": round(overhead / sampling, 3),
    }  # fmt: skip
    print(f"{name:>8}: {out['replicates_per_min']:6.1f} replicates/min overall, "
          f"{out['steady_replicates_per_min']:6.1f} after start-up ({startup:4.1f} s); "
          f"replicate {own / n:.2f} s (sampling {sampling:.2f} s), overhead/replicate "
          f"{overhead:+.3f} s ({overhead / sampling:+.1%})", flush=True)  # fmt: skip
    return out


def main() -> None:
    from distributed import LocalCluster

    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        runs.append(_measure("inline", 1, folder, workers=1))
        runs.append(_measure("pool-2", 2, folder, workers=2))
        for n in (1, 2):
            with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                              dashboard_address=None) as cluster:  # fmt: skip
                runs.append(_measure(f"dask-{n}", n, folder, scheduler=cluster.scheduler_address))
    rate = {r["run"]: r["replicates_per_min"] for r in runs}
    steady = {r["run"]: r["steady_replicates_per_min"] for r in runs}
    result = {
        "cpus": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "replicates_per_run": runs[0]["replicates"],
        "pool_efficiency_2": round(rate["pool-2"] / (2 * rate["inline"]), 3),
        "dask_efficiency_2": round(rate["dask-2"] / (2 * rate["dask-1"]), 3),
        "pool_steady_efficiency_2": round(steady["pool-2"] / (2 * steady["inline"]), 3),
        "dask_steady_efficiency_2": round(steady["dask-2"] / (2 * steady["dask-1"]), 3),
        "median_overhead_fraction": float(np.median([r["overhead_fraction"] for r in runs])),
        "runs": runs,
    }
    print(
        f"scaling efficiency at 2 workers: pool {result['pool_efficiency_2']:.2f}, "
        f"dask {result['dask_efficiency_2']:.2f} (load average {result['load_average_1min']})"
    )
    print(json.dumps(result))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
