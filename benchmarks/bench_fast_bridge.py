"""Parameter-set evaluations per second of the bridge engine's fused objective, one core.

The paper case: 2 axles 3 m apart at 10 m/s, dt = 1 ms, 3300 steps with an axle on the bridge,
6 elements, batches of 64 parameter sets with per-element EI (0.5..1.5 x 1.56e11), one rhoA
(3000 kg/m) and zeta = 0.02, a known load history 5e4 N + noise, and a residual grid at 1 cm
(linear interpolation of both axles' profiles in time). After a warm-up (numba compilation or
cache load) it times `mismatch_objective` (median of `--repeat` batches) and its modal part
alone (`_modal_groups`: modal analysis and filter coefficients of the 64 sets), then the plain
reference (`bridge_profiles_reference` + the residual in NumPy) on `--ref-sets` sets, and checks
that both give the same J. Then the mesh table: the same case on 6, 16, 32, 64, 128 elements
(`--meshes`), time per set and evaluations/s of `bridge_profiles` on 64 sets (median of
`--mesh-repeat`), on the path chosen automatically and, up to MODAL_MAX_ELEMENTS, on the other
path too (`fast_bridge.uses_banded_path` forced), against the reference on 2 sets in the same run,
with the largest profile difference from the reference relative to its peak. Prints tables and,
as the last line, one JSON object.

    python benchmarks/bench_fast_bridge.py [--repeat 50] [--ref-sets 4] [--ref-repeat 3]
        [--meshes 6,16,32,64,128] [--mesh-repeat 3]
"""

from __future__ import annotations

import os

# One core (the engine is single-threaded; so are BLAS and numba here): set before NumPy / numba
# are imported.
for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402

from vbi_bayes.identify import fast_bridge as be  # noqa: E402

L, NE, DT, SPEED, SPACING, N_STEPS, N_SETS = 30.0, 6, 1e-3, 10.0, 3.0, 3300, 64


def median_time(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """(median, best) wall-clock seconds of fn() over `repeat` calls."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times)


def paper_problem(seed: int = 0) -> tuple:
    rng = np.random.default_rng(seed)
    t = np.arange(N_STEPS) * DT
    case = be.MovingLoadCase.from_positions(np.stack([SPEED * t, SPEED * t - SPACING]), L, NE, DT)
    loads = 5e4 + 2e3 * rng.standard_normal((2, N_STEPS))
    EI = 1.56e11 * rng.uniform(0.5, 1.5, (N_SETS, NE))
    rhoA = np.full((N_SETS, NE), 3000.0)
    zeta = np.full(N_SETS, 0.02)
    # Grid over the span both axles cover, at 1 cm, off the sample positions.
    x = np.arange(0.0037, L - SPACING, SPEED * DT)
    steps = (x[None, :] + np.array([0.0, SPACING])[:, None]) / (SPEED * DT)
    index = np.floor(steps).astype(np.int64)
    weight = np.stack([1.0 - (steps - index), steps - index], axis=-1)
    grid = be.ResidualGrid(
        e0=1e-4 * rng.standard_normal(x.size), index=index, weight=weight,
        sign=np.array([1.0, -1.0]),
    )  # fmt: skip
    return case, loads, EI, rhoA, zeta, grid


def reference_objective(case, loads, EI, rhoA, zeta, grid) -> np.ndarray:  # noqa: ANN001
    """J from the plain reference profiles, the residual formed in NumPy."""
    y = be.bridge_profiles_reference(case, loads, EI, rhoA, zeta)
    e = np.array(np.broadcast_to(grid.e0, (y.shape[0], grid.n_grid)))
    for i in range(grid.index.shape[0]):
        idx = grid.index[i]
        e -= grid.sign[i] * (
            grid.weight[i, :, 0] * y[:, i, idx]
            + grid.weight[i, :, 1] * y[:, i, np.minimum(idx + 1, case.n_steps - 1)]
        )
    return grid.offset + np.sum(e * e, axis=-1)


def mesh_row(n_e: int, repeat: int, n_ref: int = 2) -> dict:
    """Timings and agreement of the fast paths and the reference on the paper case's load on
    n_e elements (per-element EI as in `paper_problem`)."""
    rng = np.random.default_rng(1)
    t = np.arange(N_STEPS) * DT
    case = be.MovingLoadCase.from_positions(np.stack([SPEED * t, SPEED * t - SPACING]), L, n_e, DT)
    loads = 5e4 + 2e3 * rng.standard_normal((2, N_STEPS))
    EI = 1.56e11 * rng.uniform(0.5, 1.5, (N_SETS, n_e))
    rhoA = np.full((N_SETS, n_e), 3000.0)
    zeta = np.full(N_SETS, 0.02)
    auto = be.uses_banded_path(n_e)
    paths = [auto] if n_e > be.MODAL_MAX_ELEMENTS else [False, True]
    row = {"elements": n_e, "auto_path": "banded" if auto else "modal"}
    chosen = be.uses_banded_path
    try:
        for banded in paths:
            be.uses_banded_path = lambda n, b=banded: b  # the other path, for comparison
            be.bridge_profiles(case, loads, EI[:1], rhoA[:1], zeta[:1])  # compile / cache load
            y = be.bridge_profiles(case, loads, EI, rhoA, zeta)
            med, _ = median_time(lambda: be.bridge_profiles(case, loads, EI, rhoA, zeta), repeat)
            row["banded_s_per_set" if banded else "modal_s_per_set"] = med / N_SETS
            if banded == auto:
                fast_y = y
    finally:
        be.uses_banded_path = chosen
    t0 = time.perf_counter()
    ref = be.bridge_profiles_reference(case, loads, EI[:n_ref], rhoA[:n_ref], zeta[:n_ref])
    row["reference_s_per_set"] = (time.perf_counter() - t0) / n_ref
    row["max_rel_diff"] = float(np.max(np.abs(fast_y[:n_ref] - ref)) / np.max(np.abs(ref)))
    return row


def print_mesh_table(rows: list[dict]) -> None:
    print(f"\nmesh table: {N_STEPS} steps, {N_SETS} sets a batch (profiles), reference on 2 sets")
    print(f"{'elements':>8} {'path':>6} {'fast ms/set':>11} {'evals/s':>8} {'modal ms':>9} "
          f"{'banded ms':>9} {'ref ms/set':>10} {'ref evals/s':>11} {'ratio':>6} "
          f"{'max rel diff':>12}")  # fmt: skip
    for r in rows:
        fast = r[f"{r['auto_path']}_s_per_set"]
        other = {k: f"{1e3 * r[k]:9.2f}" if k in r else f"{'-':>9}"
                 for k in ("modal_s_per_set", "banded_s_per_set")}  # fmt: skip
        ref = r["reference_s_per_set"]
        print(f"{r['elements']:8d} {r['auto_path']:>6} {1e3 * fast:11.2f} {1 / fast:8.0f} "
              f"{other['modal_s_per_set']} {other['banded_s_per_set']} {1e3 * ref:10.0f} "
              f"{1 / ref:11.2f} {ref / fast:6.0f} {r['max_rel_diff']:12.1e}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=50, help="timed fast batches")
    parser.add_argument("--ref-sets", type=int, default=4, help="sets timed on the reference")
    parser.add_argument("--ref-repeat", type=int, default=3, help="timed reference batches")
    parser.add_argument("--meshes", default="6,16,32,64,128", help="elements of the mesh table")
    parser.add_argument("--mesh-repeat", type=int, default=3, help="timed batches per mesh")
    args = parser.parse_args()

    case, loads, EI, rhoA, zeta, grid = paper_problem()

    def fast() -> np.ndarray:
        return be.mismatch_objective(case, loads, EI, rhoA, zeta, grid)

    def modal_part() -> object:
        return be._modal_groups(case, EI, rhoA, zeta, valid.copy())

    n_ref = args.ref_sets

    def reference() -> np.ndarray:
        sl = slice(0, n_ref)
        return reference_objective(case, loads, EI[sl], rhoA[sl], zeta[sl], grid)

    t0 = time.perf_counter()
    J = fast()  # warm-up: numba compilation or cache load
    warm = time.perf_counter() - t0
    fast_med, fast_best = median_time(fast, args.repeat)
    valid = be.valid_parameter_sets(EI, rhoA, zeta)
    modal_med, _ = median_time(modal_part, args.repeat)
    J_ref = reference()
    ref_med, _ = median_time(reference, args.ref_repeat)
    agree = float(np.max(np.abs(J[:n_ref] - J_ref) / J_ref))

    fast_rate, ref_rate = N_SETS / fast_med, n_ref / ref_med
    us = 1e6 / N_SETS
    print(
        f"paper case: {case.n_axles} axles, {case.n_steps} steps, {NE} elements, {N_SETS} sets"
        f" a batch, {grid.n_grid} grid points, {be.LANES} sets per compiled group, one core"
    )
    rows = [
        ("warm-up (compile or cache load)", f"{warm:9.2f} s", ""),
        ("fast mismatch_objective, median", f"{us * fast_med:9.1f} us/set", f"{fast_rate:.0f}"),
        ("  best of the repeats", f"{us * fast_best:9.1f} us/set", f"{N_SETS / fast_best:.0f}"),
        ("  modal model (_modal_groups)", f"{us * modal_med:9.1f} us/set", ""),
        ("  the rest: time loop, residual", f"{us * (fast_med - modal_med):9.1f} us/set", ""),
        (f"reference, {n_ref} sets", f"{1e6 * ref_med / n_ref:9.0f} us/set", f"{ref_rate:.1f}"),
        ("ratio fast / reference", f"{fast_rate / ref_rate:9.0f}", ""),
    ]
    for name, value, rate in rows:
        print(f"{name:34s} {value:16s} {rate + ' evals/s' if rate else ''}")
    print(f"max relative J difference fast vs reference: {agree:.1e}")
    result = {
        "reference_evals_per_s": round(ref_rate, 2),
        "fast_evals_per_s": round(fast_rate, 1),
        "ratio": round(fast_rate / ref_rate, 1),
    }
    meshes = [mesh_row(int(n), args.mesh_repeat) for n in args.meshes.split(",") if n]
    if meshes:
        print_mesh_table(meshes)
        result["meshes"] = meshes
    print(json.dumps(result))


if __name__ == "__main__":
    main()
