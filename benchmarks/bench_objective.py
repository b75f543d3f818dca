"""Objective evaluations per second on the paper problem, reference and fast solver, one core.

The problem of issue 3: the paper2021 scenario (8000 samples, 6 elements, noise-free data),
7 free parameters EI_1..EI_6, rhoA, batches of 64 random parameter sets uniform in 0.8..1.2.
After a warm-up (numba compilation or cache load), times `InverseProblem(..., solver=...)`
calls: the fast solver `--repeat` batches (best and median), the plain per-step Newmark
reference `--ref-repeat` batches. Then the parts of one fast call:

- modal analysis: `assemble_matrices` + `modal_analysis` for the 64 sets (NumPy, batched), for
  comparison only: the solver does its modal analysis in compiled code inside `_modal_groups`;
- modal packing: the solver's `_modal_groups` (modal analysis + biquad coefficients + packing);
- solver call: `mismatch_objective` as InverseProblem calls it (input checks + modal packing +
  the compiled kernel); kernel = solver call - modal packing;
- Python layer: InverseProblem.__call__ - solver call (parameter map, residual grid set-up,
  slicing of the loads, the final np.where), itemised by timing its steps one by one.

Peak memory: `resource.getrusage` max RSS of the process (`peak_memory_mb`) and, in a separate
pass (tracing slows allocation, so not during the timings), the tracemalloc peak of the Python
heap for one fast and one reference batch. Prints a table, then as the last line one JSON object.

    python benchmarks/bench_objective.py [--batch 64] [--repeat 200] [--ref-repeat 1]
"""

from __future__ import annotations

import os

# One core: set before NumPy / numba are imported.
for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402

from vbi_bayes.config import load_model  # noqa: E402
from vbi_bayes.identify import fast_bridge  # noqa: E402
from vbi_bayes.identify.inverse import InverseProblem, Measurement  # noqa: E402
from vbi_bayes.physics.bridge import assemble_matrices, modal_analysis  # noqa: E402
from vbi_bayes.simulation import simulate  # noqa: E402

FREE = [f"EI_{i}" for i in range(1, 7)] + ["rhoA"]


def best_and_median(fn, repeat: int) -> tuple[float, float]:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def python_layer_items(p: InverseProblem, theta: np.ndarray, repeat: int) -> dict[str, float]:
    """Median seconds of the steps InverseProblem.objective takes around the solver call.

    Mirrors inverse.py's fused path step by step (it reads the same attributes); if that code
    changes, these items may no longer add up to the measured Python layer.
    """
    items: dict[str, float] = {}

    def med(name, fn):
        items[name] = best_and_median(fn, repeat)[1]

    phys = p.space.physical(theta)
    e0, _off, loads = p._nominal_bridge_inputs
    med("space.physical (multipliers -> EI, rhoA, validity)", lambda: p.space.physical(theta))
    med("e0[:, bridge_points] (fancy-index copy)", lambda: e0[:, p.bridge_points])
    e0b = e0[:, p.bridge_points]
    med("ResidualGrid(...) construction", lambda: p._grid(e0b[0]))
    grid = p._grid(e0b[0])
    med("nominal vehicle inputs (cached lookup)", lambda: p._nominal_bridge_inputs)
    med("grid.check (index bounds)", lambda: grid.check(p.load_case, theta.shape[0]))
    med("solver _prepare (broadcast, checks)", lambda: fast_bridge._prepare(
        p.load_case, loads, phys.EI, phys.rhoA, phys.damping_ratio))  # fmt: skip
    J = np.zeros(theta.shape[0])
    med("np.where(valid & isfinite)", lambda: np.where(phys.valid & np.isfinite(J), J, np.inf))
    return items


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64, help="parameter sets per call")
    parser.add_argument("--repeat", type=int, default=200, help="timed fast-solver batches")
    parser.add_argument("--ref-repeat", type=int, default=1, help="timed reference batches")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    model = load_model("paper2021")
    sim = simulate(model, warn=False)
    ds = sim.to_dataset()
    meas = Measurement.from_dataset(ds, list(sim.vehicle.dof_names), source="paper2021")
    fast = InverseProblem(meas, model, FREE)
    ref = InverseProblem(meas, model, FREE, solver="reference")
    rng = np.random.default_rng(args.seed)
    theta = rng.uniform(0.8, 1.2, size=(args.batch, len(FREE)))

    # Warm-up (compilation / cache load, first-touch of the arrays, cached properties).
    t0 = time.perf_counter()
    J_fast = fast(theta)
    cold_s = time.perf_counter() - t0
    fast(theta)
    J_ref = ref(theta[:2])
    rel = float(np.max(np.abs(fast(theta[:2]) / J_ref - 1.0)))

    fast_best, fast_med = best_and_median(lambda: fast(theta), args.repeat)
    ref_best, ref_med = best_and_median(lambda: ref(theta), args.ref_repeat)
    n = args.batch
    fast_rate, ref_rate = n / fast_best, n / ref_best

    # Components of one fast call.
    phys = fast.space.physical(theta)
    EI, rhoA, zeta = phys.EI, phys.rhoA, phys.damping_ratio
    case = fast.load_case
    e0, _off, loads = fast._nominal_bridge_inputs
    e0 = e0[:, fast.bridge_points]
    grid = fast._grid(e0[0])
    reps = max(args.repeat // 2, 5)

    def modal():
        modal_analysis(*assemble_matrices(EI, rhoA, case.length))

    comp = {
        "modal_analysis": best_and_median(modal, reps)[1],
        "solver_call": best_and_median(
            lambda: fast_bridge.mismatch_objective(case, loads, EI, rhoA, zeta, grid), reps
        )[1],
        "inverse_problem_call": fast_med,
    }
    try:  # a private helper of the solver: may be renamed by its owner
        valid = fast_bridge.valid_parameter_sets(EI, rhoA, zeta)
        comp["modal_packing"] = best_and_median(
            lambda: fast_bridge._modal_groups(case, EI, rhoA, zeta, valid.copy()), reps
        )[1]
        comp["kernel"] = comp["solver_call"] - comp["modal_packing"]
    except (AttributeError, TypeError):
        comp["modal_packing"] = comp["kernel"] = float("nan")
    comp["python_layer"] = comp["inverse_problem_call"] - comp["solver_call"]
    items = python_layer_items(fast, theta, reps)

    # Memory: a traced pass (Python heap) apart from the timings, then the process's max RSS.
    tracemalloc.start()
    fast(theta)
    ref(theta[:2])
    _, traced_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux

    on_bridge = case.n_steps
    n_pts, n_grid = fast.bridge_points.size, fast.x.size
    print(f"paper problem: {meas.n_steps} samples, {model.bridge.n_elements} elements, "
          f"{len(FREE)} free ({', '.join(FREE)}), batch {n}; {on_bridge} steps in the bridge "
          f"window, {n_pts} of {n_grid} grid points bridge-dependent")  # fmt: skip
    print(f"one core: NUMBA_NUM_THREADS=1, OMP/OPENBLAS=1; {platform.processor() or '?'}; "
          f"python {platform.python_version()}, numpy {np.__version__}")  # fmt: skip
    print(f"fast vs reference J: max relative difference {rel:.2e}; cold first call "
          f"{cold_s:.3f} s")  # fmt: skip
    print()
    print(f"{'solver':<12}{'batches':>9}{'best s/batch':>14}{'median s':>12}{'evals/s':>12}")
    print(f"{'reference':<12}{args.ref_repeat:>9}{ref_best:>14.4f}{ref_med:>12.4f}"
          f"{ref_rate:>12.1f}")  # fmt: skip
    print(f"{'fast':<12}{args.repeat:>9}{fast_best:>14.6f}{fast_med:>12.6f}{fast_rate:>12.0f}")
    print(f"ratio fast / reference: {fast_rate / ref_rate:.0f}")
    print()
    print(f"components of one fast call ({n} sets), median:")
    total = comp["inverse_problem_call"]
    for key, label in [
        ("inverse_problem_call", "InverseProblem.__call__ (all)"),
        ("solver_call", "  mismatch_objective (solver call)"),
        ("modal_packing", "    modal analysis + packing (_modal_groups)"),
        ("modal_analysis", "      (NumPy assemble + modal_analysis, not used)"),
        ("kernel", "    compiled kernel (solver call - packing)"),
        ("python_layer", "  Python layer in inverse.py (all - solver call)"),
    ]:
        v = comp[key]
        print(f"  {label:<50}{1e6 * v:>10.1f} us {100 * v / total:>6.1f} %")
    print("  Python-layer steps, timed one by one:")
    for label, v in items.items():
        print(f"    {label:<48}{1e6 * v:>10.1f} us {100 * v / total:>6.1f} %")
    print()
    print(f"peak memory: max RSS {rss_mb:.1f} MB; tracemalloc peak (one fast + one reference "
          f"batch) {traced_peak / 2**20:.1f} MB")  # fmt: skip
    result = {
        "reference_evals_per_s": round(ref_rate, 3),
        "fast_evals_per_s": round(fast_rate, 1),
        "fast_evals_per_s_median": round(n / fast_med, 1),
        "ratio": round(fast_rate / ref_rate, 1),
        "peak_memory_mb": round(rss_mb, 1),
        "tracemalloc_peak_mb": round(traced_peak / 2**20, 2),
        "batch": n,
        "n_free": len(FREE),
        "n_samples": int(meas.n_steps),
        "bridge_window_steps": int(on_bridge),
        "max_rel_diff_fast_vs_reference": rel,
        "cold_first_call_s": round(cold_s, 4),
        "components_us": {k: round(1e6 * v, 1) for k, v in comp.items()},
        "python_layer_items_us": {k: round(1e6 * v, 1) for k, v in items.items()},
        "check_J": float(J_fast[0]),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
