"""Start-up of the command line against ``import numpy`` (issue 18).

Runs each command in a fresh process RUNS times and reports the median wall time and the
median CPU time (user + system of the child, from ``resource.getrusage(RUSAGE_CHILDREN)``
deltas) of: ``python -c "import numpy"``, ``vbi-bayes --version``, ``vbi-bayes --help`` and
``vbi-bayes sample --help`` (which lists the registered samplers, so it loads the registry and
with it the numerical libraries). Goal: ``--version`` within 2x of ``import numpy``. The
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


def measure(cmd: list[str], runs: int = RUNS) -> dict[str, float]:
    """Median wall and CPU seconds of ``cmd`` over ``runs`` fresh processes."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}  # fmt: skip
    walls, cpus = [], []
    for i in range(runs + 1):
        cpu0, t0 = _child_cpu(), time.perf_counter()
        subprocess.run(cmd, env=env, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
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
    print(json.dumps({"runs": RUNS, "results": results, "version_over_numpy": ratio}))


if __name__ == "__main__":
    main()
