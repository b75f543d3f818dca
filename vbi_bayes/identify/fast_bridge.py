"""Bridge response to a known moving load, for many parameter sets at once.

See docs/model.md section 9.

The inverse map of VBI identification evaluates, for every candidate parameter set theta =
(EI per element, rhoA per element, zeta), the bridge's response y(t) to the contact forces P_i(t)
derived from the measured vehicle, and from it the bridge deflection under each axle ("bridge
profile") y~_i(t_k) = N(x_i(t_k))^T y_k. Physics:

    M y'' + C y' + K y = F(t),   C = a M + b K,   F(t) = - sum_i N(x_i(t)) P_i(t)

with a, b fitted per set to its own modes 1 and 2 (damping ratio zeta), the bridge at rest at the
first step, Newmark average acceleration in acceleration form (docs/model.md section 6) and a_0
from the equation of motion at the first step.

Two implementations:

* `bridge_profiles_reference`: full matrices, step by step in Python. Slow and plainly right; it is
  the independent reference of the tests.
* `bridge_profiles`, `mismatch_objective`, `mismatch_residual`: the fast solver. Rayleigh damping
  is diagonal in the undamped modes, so the bridge decouples exactly into n_free modal
  oscillators. Average-acceleration Newmark on one oscillator is the trapezoidal rule, i.e. the
  bilinear (Tustin) transform, so each mode's Newmark recurrence *is* a second-order IIR filter
  (biquad) of the modal force; see `newmark_biquad_coefficients` for the exact start-up. All of
  it is compiled (numba) and runs on groups of `LANES` parameter sets side by side, the sets
  being the contiguous innermost axis of every array so that LLVM vectorises across them: per
  group the modal analysis (Cholesky of M, cyclic Jacobi on L^-1 K L^-T), the filter
  coefficients, then one loop over time with the mode shapes at the axles evaluated from the 4
  DOFs of their element, and finally the profiles, the residual or J. Results equal the
  reference to round-off, which grows with the conditioning of K: about 1e-13 relative for the
  6-element paper bridge, 1e-9 at 32 elements.

* The banded path (`banded_kernel`), taken above MODAL_MAX_ELEMENTS elements
  (`uses_banded_path`): Newmark in the physical DOFs with banded K, M and effective matrix
  (half-bandwidth 3), factored once per set, a banded solve per step; O(n) per step and set
  where the modal path's modes cost O(n^3) and stop at MAX_MODES / 2 elements. Equal to the
  reference to 2e-10 of the peak deflection at 64 elements, 3e-9 at 128 (docs/benchmarks.md).

Parameter sets that are not physical (EI or rhoA <= 0 or non-finite, zeta outside [0, 1), a
support spring k_rot < 0 or non-finite) give NaN profiles and residuals and J = +inf, without
affecting the other sets of the batch.

The supports' rotational springs (k_rot1, k_rot2, N m/rad; docs/model.md section 4) enter as
`k_rot`, (2,) or (n_sets, 2), None for simply supported: K = sum_e EI_e K_e + k_rot1 E_1 +
k_rot2 E_2 is assembled in the compiled kernel, where a zero spring adds exactly nothing.

This module is the fast solver's entry points (input checks, lane packing, the driver); the parts
live beside it: `moving_load` (MovingLoadCase, ResidualGrid, input checks), `bridge_reference`
(the full-matrix reference), `modal_analysis` (modes and biquad coefficients, compiled),
`fast_kernel` (the compiled time loop) and `kernel_tools` (lanes, stack buffers, FMA).
"""

from __future__ import annotations

import numpy as np

from vbi_bayes.errors import DataError
from vbi_bayes.identify.banded_kernel import _solve_banded, banded_model_inputs
from vbi_bayes.identify.bridge_reference import bridge_profiles_reference
from vbi_bayes.identify.fast_kernel import _OBJECTIVE, _PROFILES, _RESIDUAL, _solve
from vbi_bayes.identify.kernel_tools import LANES, MAX_MODES, stack_f64
from vbi_bayes.identify.modal_analysis import (
    _group_modes,
    _modal_model,
    _unit_element_matrices,
    newmark_biquad_coefficients,
)
from vbi_bayes.identify.moving_load import (
    LoadTerms,
    MovingLoadCase,
    ResidualGrid,
    _element_free_index,
    _prepare,
    _prepare_springs,
    _prepare_terms,
    valid_parameter_sets,
)

__all__ = [
    "LANES",
    "LoadTerms",
    "MAX_ELEMENTS",
    "MAX_MODES",
    "MODAL_MAX_ELEMENTS",
    "MovingLoadCase",
    "ResidualGrid",
    "bridge_profiles",
    "bridge_profiles_reference",
    "mismatch_objective",
    "mismatch_residual",
    "newmark_biquad_coefficients",
    "uses_banded_path",
    "valid_parameter_sets",
]
# The modal path (O(n^3) modes per set, then O(n) per step) up to this many elements, the banded
# path (O(n) per step and set) above; measured crossover in docs/benchmarks.md.
MODAL_MAX_ELEMENTS = 30
# The banded path's bound: none in the method; this keeps a mistyped mesh from running for hours.
MAX_ELEMENTS = 512
# Names of the parts that tests and benchmarks reach through this module.
_REEXPORTED = (_group_modes, stack_f64, _unit_element_matrices)


def uses_banded_path(n_elements: int) -> bool:
    """Whether the fast solver takes the banded path (`banded_kernel`) for this mesh: above
    MODAL_MAX_ELEMENTS elements, where it is the faster (docs/benchmarks.md), and always above
    the modal path's bound MAX_MODES / 2."""
    return n_elements > min(MODAL_MAX_ELEMENTS, MAX_MODES // 2)


def _pack_lanes(valid: np.ndarray) -> np.ndarray:
    """Lanes of the valid sets, padded with -1 to whole groups of LANES."""
    sets = np.flatnonzero(valid)
    lane_set = np.full(-(-sets.size // LANES) * LANES, -1, dtype=np.int64)
    lane_set[: sets.size] = sets
    return lane_set


def _modal_groups(
    case: MovingLoadCase,
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
    valid: np.ndarray,
    k_rot: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The fast solver's modal model of the valid sets, by groups (for tests and benchmarks).

    EI, rhoA (n_sets, n_elements), zeta (n_sets,) as `_prepare` returns them, k_rot the support
    springs as `_prepare_springs` takes them. Returns blocks
    (n_groups, n_elements + 1, 4, n_modes, LANES) (the cubics of the mode shapes times sqrt(b_n)
    on each element, see `_group_filters`), a1, a2 (n_groups, n_modes, LANES) and lane_set (the
    set of each lane, -1 for padding or for a set whose model is not finite); `valid` is cleared
    in place for the latter.
    """
    lane_set = _pack_lanes(valid)
    n_groups, n, n_e = lane_set.size // LANES, case.n_free, case.n_elements
    blocks = np.zeros((n_groups, n_e + 1, 4, n, LANES))
    a1 = np.zeros((n_groups, n, LANES))
    a2 = np.zeros((n_groups, n, LANES))
    ok = np.zeros(lane_set.size)
    if lane_set.size:
        Kb, Mb = _unit_element_matrices(n_e, case.length)
        _modal_model(
            np.ascontiguousarray(EI), np.ascontiguousarray(rhoA), np.ascontiguousarray(zeta),
            _prepare_springs(k_rot, EI.shape[0]), lane_set, Kb, Mb, _element_free_index(n_e),
            case.length / n_e, case.dt, blocks, a1, a2, ok,
        )  # fmt: skip
    bad = (ok == 0.0) & (lane_set >= 0)
    valid[lane_set[bad]] = False
    lane_set[ok == 0.0] = -1
    return blocks, a1, a2, lane_set


def _run(
    mode: int,
    case: MovingLoadCase,
    loads: np.ndarray,
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
    grid: ResidualGrid | None,
    k_rot: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shared driver of the fast entry points; returns (profiles, residual, J)."""
    if case.n_axles > 2:
        raise DataError(f"the fast solver handles 1 or 2 axles, the case has {case.n_axles}")
    if case.n_elements > MAX_ELEMENTS:
        raise DataError(
            f"[bridge] n_elements: the fast solver handles up to {MAX_ELEMENTS} elements, "
            f"the model has {case.n_elements}"
        )
    loads, EI, rhoA, zeta = _prepare(case, loads, EI, rhoA, zeta)
    n_sets = EI.shape[0]
    springs = _prepare_springs(k_rot, n_sets)
    if isinstance(loads, LoadTerms):
        load_weight, load_signal = _prepare_terms(case, loads, n_sets)
        loads = np.zeros((1, case.n_axles, 0))
    else:
        load_weight, load_signal = np.zeros((1, case.n_axles, 0)), np.zeros((case.n_axles, 0, 1))
    if grid is None:
        e0 = np.zeros((1, 0))
        g_index = np.zeros((case.n_axles, 0), dtype=np.int64)
        g_weight = np.zeros((case.n_axles, 0, 2))
        g_sign = np.ones(case.n_axles)
        offset = 0.0
    else:
        grid.check(case, n_sets)
        e0 = grid.e0 if grid.e0.ndim == 2 else grid.e0[None]
        g_index, g_weight, g_sign, offset = grid.index, grid.weight, grid.sign, grid.offset
    profiles = np.full((n_sets if mode == _PROFILES else 0, case.n_axles, case.n_steps), np.nan)
    residual = np.full((n_sets if mode == _RESIDUAL else 0, g_index.shape[1]), np.nan)
    J = np.full(n_sets, np.inf)
    lane_set = _pack_lanes(valid_parameter_sets(EI, rhoA, zeta, springs))
    if lane_set.size and uses_banded_path(case.n_elements):
        ke, me, dof, start = banded_model_inputs(case.n_elements, case.length)
        _solve_banded(
            mode, case.element, case.shape, loads, load_weight, load_signal,
            np.ascontiguousarray(EI), np.ascontiguousarray(rhoA), np.ascontiguousarray(zeta),
            springs, lane_set, ke, me, dof, start, case.dt, e0, g_index, g_weight, g_sign, offset,
            profiles, residual, J,
        )  # fmt: skip
    elif lane_set.size:
        Kb, Mb = _unit_element_matrices(case.n_elements, case.length)
        _solve(
            mode,
            case.element,
            case.shape,
            loads,
            load_weight,
            load_signal,
            np.ascontiguousarray(EI),
            np.ascontiguousarray(rhoA),
            np.ascontiguousarray(zeta),
            springs,
            lane_set,
            Kb,
            Mb,
            _element_free_index(case.n_elements),
            case.length / case.n_elements,
            case.dt,
            e0,
            g_index,
            g_weight,
            g_sign,
            offset,
            profiles,
            residual,
            J,
        )
    return profiles, residual, J


def bridge_profiles(
    case: MovingLoadCase,
    loads: np.ndarray,
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
    k_rot: np.ndarray | None = None,
) -> np.ndarray:
    """Bridge profiles y~_i(t_k), fast (modal biquads); same contract as the reference.

    loads: (n_axles, n_steps) shared by all sets, or (n_sets, n_axles, n_steps), in N (downward),
    or a `LoadTerms` (formed per step in the kernel);
    EI, rhoA: (n_sets, n_elements); zeta: (n_sets,); k_rot: the support springs (k_rot1, k_rot2)
    in N m/rad, (2,) or (n_sets, 2), None for simply supported. Returns (n_sets, n_axles,
    n_steps) float64 in m, NaN for non-physical sets.
    """
    return _run(_PROFILES, case, loads, EI, rhoA, zeta, None, k_rot)[0]


def mismatch_objective(
    case: MovingLoadCase,
    loads: np.ndarray,
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
    grid: ResidualGrid,
    k_rot: np.ndarray | None = None,
) -> np.ndarray:
    """J = grid.offset + sum_j e_j^2 per set, (n_sets,); +inf for non-physical sets.

    The residual e is formed from the bridge profiles inside the compiled loop, group by group,
    without materialising the profiles of the whole batch. k_rot as in `bridge_profiles`.
    """
    return _run(_OBJECTIVE, case, loads, EI, rhoA, zeta, grid, k_rot)[2]


def mismatch_residual(
    case: MovingLoadCase,
    loads: np.ndarray,
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
    grid: ResidualGrid,
    k_rot: np.ndarray | None = None,
) -> np.ndarray:
    """Residual e (n_sets, n_grid) of `mismatch_objective` (same code path); NaN rows for
    non-physical sets."""
    return _run(_RESIDUAL, case, loads, EI, rhoA, zeta, grid, k_rot)[1]
