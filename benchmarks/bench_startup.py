"""Start-up of the command line against ``import numpy`` (issue 18).

Runs each command in a fresh process RUNS times and reports the median wall time and the
median CPU time (user + system of the child, from ``resource.getrusage(RUSAGE_CHILDREN)``
deltas) of: ``python -c "import numpy"``, ``vbi-bayes --version``, ``vbi-bayes --help`` and
``vbi-bayes sample --help`` (which lists the registered samplers, so it loads the registry and
with it the numerical libraries). Goal: ``--version`` within 2x of ``import numpy``.

Then the preflight (issue 21): the time from start to the one ``error:`` line of commands that
their preflight refuses (an output that is a folder, 1e9 walkers, a scan of 1e12 points, a
study of 1e12 replicates, an unreachable Dask scheduler, a simulation of 1e9 s), on a dataset
simulated first (4 s of the paper's crossing). Goal: well under a second each. The
vbi-bayes script beside this Python runs with this checkout first on PYTHONPATH; without one,
``python -m vbi_bayes.cli``. One warm-up run each first (the OS's file cache). Last line: one
JSON object.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUNS = int(os.environ.get("VBI_BENCH_RUNS", "5"))
GOAL = 2.0  # --version / import numpy


def _vbi_bayes() -> list[str]:
    script = Path(sys.executable).parent / "vbi-bayes"
    return [str(script)] if script.is_file() else [sys.executable, "-m", "vbi_bayes.cli"]


def _child_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def measure(cmd: list[str], runs: int = RUNS, code: int = 0) -> dict[str, float]:
    """Median wall and CPU seconds of ``cmd`` over ``runs`` fresh processes (each must exit
    with ``code``)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}  # fmt: skip
    walls, cpus = [], []
    for i in range(runs + 1):
        cpu0, t0 = _child_cpu(), time.perf_counter()
        done = subprocess.run(cmd, env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)  # fmt: skip
        if done.returncode != code:
            raise SystemExit(f"{' '.join(cmd)}: exit {done.returncode}, expected {code}")
        wall, cpu = time.perf_counter() - t0, _child_cpu() - cpu0
        if i:  # the first run only warms the file cache
            walls.append(wall)
            cpus.append(cpu)
    return {"wall_s": statistics.median(walls), "cpu_s": statistics.median(cpus)}


def main() -> None:
    cli = _vbi_bayes()
    cases = {
        'python -c "import numpy"': [sys.executable, "-c", "import numpy"],
        "vbi-bayes --version": [*cli, "--version"],
        "vbi-bayes --help": [*cli, "--help"],
        "vbi-bayes sample --help": [*cli, "sample", "--help"],
    }
    results = {name: measure(cmd) for name, cmd in cases.items()}
    numpy_wall = results['python -c "import numpy"']["wall_s"]
    numpy_cpu = results['python -c "import numpy"']["cpu_s"]

    print(f"start-up, median of {RUNS} runs each ({platform.machine()}, {os.cpu_count()} CPUs, "
          f"python {platform.python_version()}; vbi-bayes = {' '.join(cli)})")  # fmt: skip
    print()
    print("| command | wall (ms) | CPU (ms) | wall / import numpy |")
    print("|---|---|---|---|")
    for name, r in results.items():
        ratio = r["wall_s"] / numpy_wall
        print(f"| `{name}` | {1e3 * r['wall_s']:.0f} | {1e3 * r['cpu_s']:.0f} | {ratio:.2f} |")
    version = results["vbi-bayes --version"]
    ratio = version["wall_s"] / numpy_wall
    print()
    print(f"--version / import numpy: {ratio:.2f} (wall), {version['cpu_s'] / numpy_cpu:.2f} "
          f"(CPU); goal <= {GOAL:g}: {'met' if ratio <= GOAL else 'NOT met'}")  # fmt: skip
    preflight = measure_preflight(cli)
    print()
    print("| refused by its preflight | wall (ms) | CPU (ms) |")
    print("|---|---|---|")
    for name, r in preflight.items():
        print(f"| `{name}` | {1e3 * r['wall_s']:.0f} | {1e3 * r['cpu_s']:.0f} |")
    slowest = max(r["wall_s"] for r in preflight.values())
    print()
    print(f"slowest preflight refusal: {1e3 * slowest:.0f} ms; goal well under 1 s: "
          f"{'met' if slowest < PREFLIGHT_GOAL_S else 'NOT met'}")  # fmt: skip
    print(json.dumps({"runs": RUNS, "results": results, "version_over_numpy": ratio,
                      "preflight": preflight}))  # fmt: skip


PREFLIGHT_GOAL_S = 0.5  # "well under a second"


def measure_preflight(cli: list[str]) -> dict[str, dict[str, float]]:
    """Wall and CPU time of commands that their preflight refuses (exit 2)."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        data = folder / "d.nc"
        subprocess.run([*cli, "simulate", "paper2021", "-o", str(data), "--set",
                        "scenario.duration=4.0"], check=True, stdout=subprocess.DEVNULL,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})  # fmt: skip
        (folder / "adir").mkdir()
        d, out = str(data), str(folder / "out.nc")
        cases = {
            "sample DATA -o FOLDER": ["sample", d, "-o", str(folder / "adir")],
            "sample DATA --walkers 1000000000": ["sample", d, "-o", out, "--walkers",
                                                 "1000000000"],
            "scan DATA --range 0.5:1.5:1e12": ["scan", d, "--param", "EI", "--range",
                                               "0.5:1.5:1000000000000", "-o", out],
            "study --replicates 1e12": ["study", "paper2021", "-o", out, "--replicates",
                                        "1000000000000"],
            "study --scheduler tcp://127.0.0.1:9": ["study", "paper2021", "-o", out,
                                                    "--scheduler", "tcp://127.0.0.1:9"],
            "simulate --set scenario.duration=1e9": ["simulate", "paper2021", "-o", out,
                                                     "--set", "scenario.duration=1e9"],
        }  # fmt: skip
        return {name: measure([*cli, *argv], code=2) for name, argv in cases.items()}


if __name__ == "__main__":
    main()
