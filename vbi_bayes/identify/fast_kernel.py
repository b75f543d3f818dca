"""The fast solver's time loop: every group's modal filters driven by the moving loads.

One compiled kernel, three outputs (profiles, residual, J); see `_solve`. It releases the GIL
(`_JIT`: nogil), so that threads run different sets of a batch side by side
(`vbi_bayes.threads`).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.np.numpy_support import carray

from vbi_bayes.identify.kernel_tools import (
    _JIT,
    _STATE_SIZE,
    LANES,
    MAX_LOAD_TERMS,
    MAX_MODES,
    _fma,
    stack_f64,
)
from vbi_bayes.identify.modal_analysis import _group_model

# Stack buffer of the per-lane load weights (at most 2 axles).
_LOAD_TERMS_SIZE = 2 * MAX_LOAD_TERMS * LANES

# Kernel modes (one kernel, three outputs).
_PROFILES, _OBJECTIVE, _RESIDUAL = 0, 1, 2


@njit(inline="always")
def _gather_load_weights(load_weight: np.ndarray, src: np.ndarray, lw: np.ndarray) -> None:
    """lw[i, t, v] = load_weight[src[v], i, t]: the load-term weights of a group's lanes."""
    for i in range(load_weight.shape[1]):
        for t in range(load_weight.shape[2]):
            for v in range(LANES):
                lw[i, t, v] = load_weight[src[v], i, t]


@njit(inline="always")
def _axle_loads(
    k: int,
    two: bool,
    loads: np.ndarray,
    lw: np.ndarray,
    load_signal: np.ndarray,
    n_terms: int,
    src: np.ndarray,
    p0: np.ndarray,
    p1: np.ndarray,
) -> None:
    """p0, p1 (LANES,) = -P_1, -P_2 at step k (upward; p1 = 0 with one axle): from the load
    terms when n_terms > 0, else from loads (1 or n_sets, n_axles, n_steps)."""
    if n_terms > 0:
        s0 = load_signal[0, 0, k]
        for v in range(LANES):
            p0[v] = lw[0, 0, v] * s0
        for t in range(1, n_terms):
            s0 = load_signal[0, t, k]
            for v in range(LANES):
                p0[v] += lw[0, t, v] * s0
        for v in range(LANES):
            p0[v] = -p0[v]
            p1[v] = 0.0
        if two:
            for t in range(n_terms):
                s1t = load_signal[1, t, k]
                for v in range(LANES):
                    p1[v] -= lw[1, t, v] * s1t
    elif loads.shape[0] == 1:
        for v in range(LANES):
            p0[v] = -loads[0, 0, k]
            p1[v] = -loads[0, 1, k] if two else 0.0
    else:
        for v in range(LANES):
            p0[v] = -loads[src[v], 0, k]
            p1[v] = -loads[src[v], 1, k] if two else 0.0


@njit(**_JIT)
def _group_output(
    mode: int,
    prof: np.ndarray,
    lanes: np.ndarray,
    src: np.ndarray,
    ok: np.ndarray,
    e0: np.ndarray,
    g_index: np.ndarray,
    g_weight: np.ndarray,
    g_sign: np.ndarray,
    offset: float,
    out_profiles: np.ndarray,
    out_residual: np.ndarray,
    out_J: np.ndarray,
) -> None:
    """A group's output from its profiles prof (n_axles, n_steps, LANES): the profiles, or the
    residual on the grid and J, for the lanes that hold a set with a finite model."""
    n_axles, n_steps = prof.shape[0], prof.shape[1]
    if mode == _PROFILES:
        for i in range(n_axles):
            for k in range(n_steps):
                for v in range(LANES):
                    if lanes[v] >= 0 and ok[v] != 0.0:
                        out_profiles[lanes[v], i, k] = prof[i, k, v]
        return
    shared_e0 = e0.shape[0] == 1
    n_grid = g_index.shape[1]
    n_taps = g_weight.shape[2]
    acc = carray(stack_f64(LANES), (LANES,))
    res = carray(stack_f64(LANES), (LANES,))
    for v in range(LANES):
        acc[v] = 0.0
    for j in range(n_grid):
        if shared_e0:
            for v in range(LANES):
                res[v] = e0[0, j]
        else:
            for v in range(LANES):
                res[v] = e0[src[v], j]
        for i in range(n_axles):
            idx = g_index[i, j]
            for t in range(n_taps):
                w = g_sign[i] * g_weight[i, j, t]
                if w != 0.0:
                    for v in range(LANES):
                        res[v] = _fma(-w, prof[i, idx + t, v], res[v])
        for v in range(LANES):
            acc[v] = _fma(res[v], res[v], acc[v])
        if mode == _RESIDUAL:
            for v in range(LANES):
                if lanes[v] >= 0 and ok[v] != 0.0:
                    out_residual[lanes[v], j] = res[v]
    for v in range(LANES):
        if lanes[v] >= 0 and ok[v] != 0.0:
            out_J[lanes[v]] = offset + acc[v]


@njit(**_JIT)
def _solve(
    mode: int,
    element: np.ndarray,
    shape: np.ndarray,
    loads: np.ndarray,
    load_weight: np.ndarray,
    load_signal: np.ndarray,
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
    k_rot: np.ndarray,
    lane_set: np.ndarray,
    Kb: np.ndarray,
    Mb: np.ndarray,
    dof: np.ndarray,
    he: float,
    dt: float,
    e0: np.ndarray,
    g_index: np.ndarray,
    g_weight: np.ndarray,
    g_sign: np.ndarray,
    offset: float,
    out_profiles: np.ndarray,
    out_residual: np.ndarray,
    out_J: np.ndarray,
) -> None:
    """Modes, filters and time loop of every group of LANES sets; writes the output of `mode`.

    lane_set (n_groups * LANES,): the set of each lane, -1 for padding (which computes set
    lane_set[0]); k_rot (n_sets, 2) the support springs (see `_group_modes`). One or two
    axles. The loads are `loads` (1 or n_sets, n_axles, n_steps), or, when load_weight (n_sets,
    n_axles, n_terms) has terms, sum_t load_weight[s, i, t] load_signal[i, t, k] formed per
    step (no (n_sets, n_axles, n_steps) array is read).
    Outputs are written only for sets whose model is finite.

    Per step and mode, for all lanes at once: phi~_n at each axle (a cubic in its local
    coordinate, see `_group_filters`), the modal force g~ = -sum_i P_i phi~_n(x_i), one filter
    step and y~_i += phi~_n(x_i) q~_n. The mode shapes carry a factor sqrt(b_n), so each filter
    runs on g~ = sqrt(b) g with unit numerator gain and its state is q / sqrt(b): the product
    phi~ q~ is the deflection and b leaves the loop. Transposed direct form II: q = alpha g + s1;
    s1 = s2 + beta g - a1 q; s2 = g - a2 q, with (alpha, beta) = (1, 2), except (0, 1) at step
    0, which from the zero state gives exactly the Newmark start q_0 = 0, s1 = s2 = g_0 (see
    `newmark_biquad_coefficients`).
    """
    n_groups = lane_set.shape[0] // LANES
    n_axles, n_steps = element.shape
    n_modes = Kb.shape[1]
    n_e = Kb.shape[0]
    off = n_e  # the all-zero element: an axle off the bridge
    inv_h = 1.0 / he
    two = n_axles == 2
    n_terms = load_weight.shape[2]
    # Filter state and coefficients of one group, lanes innermost, on the stack (stack_f64).
    s1 = carray(stack_f64(_STATE_SIZE), (MAX_MODES, LANES))
    s2 = carray(stack_f64(_STATE_SIZE), (MAX_MODES, LANES))
    c1 = carray(stack_f64(_STATE_SIZE), (MAX_MODES, LANES))
    c2 = carray(stack_f64(_STATE_SIZE), (MAX_MODES, LANES))
    y0 = carray(stack_f64(LANES), (LANES,))
    y1 = carray(stack_f64(LANES), (LANES,))
    p0 = carray(stack_f64(LANES), (LANES,))
    p1 = carray(stack_f64(LANES), (LANES,))
    ok = np.empty(LANES)
    lw = carray(stack_f64(_LOAD_TERMS_SIZE), (2, MAX_LOAD_TERMS, LANES))
    src = np.empty(LANES, dtype=np.int64)
    B = np.empty((n_e + 1, 4, n_modes, LANES))
    prof = np.empty((n_axles, n_steps, LANES))  # every entry is written each group
    for grp in range(n_groups):
        lanes = lane_set[grp * LANES : (grp + 1) * LANES]
        _group_model(
            EI, rhoA, zeta, k_rot, lanes, lane_set[0], Kb, Mb, dof, he, dt, src, B, c1, c2, ok
        )  # fmt: skip
        _gather_load_weights(load_weight, src, lw)
        for n in range(n_modes):
            for v in range(LANES):
                s1[n, v] = 0.0
                s2[n, v] = 0.0
        for k in range(n_steps):
            ea = element[0, k]
            ea = off if ea < 0 else ea
            # Local coordinate of each axle in its element, exactly a = N_3 + (N_2 + N_4) / h.
            xa = shape[0, k, 2] + (shape[0, k, 1] + shape[0, k, 3]) * inv_h
            eb = off
            xb = 0.0
            if two:
                eb = element[1, k]
                eb = off if eb < 0 else eb
                xb = shape[1, k, 2] + (shape[1, k, 1] + shape[1, k, 3]) * inv_h
            _axle_loads(k, two, loads, lw, load_signal, n_terms, src, p0, p1)
            alpha = 0.0 if k == 0 else 1.0
            beta = 1.0 if k == 0 else 2.0
            for v in range(LANES):
                y0[v] = 0.0
                y1[v] = 0.0
            for n in range(n_modes):
                for v in range(LANES):
                    # phi~_n at each axle: a cubic in a on the axle's element (Horner).
                    f0 = _fma(_fma(B[ea, 3, n, v], xa, B[ea, 2, n, v]), xa, B[ea, 1, n, v])
                    f0 = _fma(f0, xa, B[ea, 0, n, v])
                    f1 = _fma(_fma(B[eb, 3, n, v], xb, B[eb, 2, n, v]), xb, B[eb, 1, n, v])
                    f1 = _fma(f1, xb, B[eb, 0, n, v])
                    g = _fma(p0[v], f0, p1[v] * f1)  # p = -P: the load acts downward
                    q = _fma(alpha, g, s1[n, v])
                    s1[n, v] = _fma(-c1[n, v], q, _fma(beta, g, s2[n, v]))
                    s2[n, v] = _fma(-c2[n, v], q, g)
                    y0[v] = _fma(f0, q, y0[v])
                    y1[v] = _fma(f1, q, y1[v])
            for v in range(LANES):
                prof[0, k, v] = y0[v]
            if two:
                for v in range(LANES):
                    prof[1, k, v] = y1[v]
        _group_output(
            mode, prof, lanes, src, ok, e0, g_index, g_weight, g_sign, offset,
            out_profiles, out_residual, out_J,
        )  # fmt: skip
