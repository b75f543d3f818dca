"""The fast solver's modal analysis: each mode's Newmark recurrence as a biquad filter.

Rayleigh damping is diagonal in the undamped modes, so the bridge decouples into modal
oscillators; average-acceleration Newmark on one oscillator is the bilinear transform, a
second-order IIR filter (`newmark_biquad_coefficients`). The compiled part computes, for a
group of LANES parameter sets side by side, the modes (Cholesky of M, cyclic Jacobi on
L^-1 K L^-T) and each mode's filter coefficients and mode-shape cubics per element. Its
kernels release the GIL (`_JIT`: nogil), as the time loop's do.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import njit
from numba.np.numpy_support import carray

from vbi_bayes.identify.kernel_tools import _JIT, LANES, stack_f64
from vbi_bayes.physics.bridge import assemble_matrices

# Jacobi: a rotation is done while |a_pq| > tol sqrt(|a_pp a_qq|); sweeps are capped (a 12-DOF
# bridge needs about 7).
_JACOBI_TOL = 1e-15
_MAX_SWEEPS = 40


def newmark_biquad_coefficients(
    omega: np.ndarray, c: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Biquad equal to average-acceleration Newmark on q'' + c q' + omega^2 q = g.

    Returns (b, a1, a2) such that, for k >= 2,

        q_k = b (g_k + 2 g_{k-1} + g_{k-2}) - a1 q_{k-1} - a2 q_{k-2},

    and, from rest with a_0 = g_0 (equation of motion at step 0), q_0 = 0, q_1 = b (g_1 + g_0).
    Why: Newmark with gamma = 1/2, beta = 1/4 is the trapezoidal rule on both q' and q'' and the
    equation of motion holds at every step, which is the bilinear transform of 1/(s^2 + c s + w^2).
    The start differs from a zero-padded filter because a_0 = g_0 is not zero; in transposed
    direct form II it is the state s1 = s2 = b g_0 after step 0 with output q_0 = 0.
    """
    k = np.asarray(omega, dtype=float) ** 2
    c = np.asarray(c, dtype=float)
    h = 0.25 * dt * dt
    A = 1.0 + 0.5 * dt * c + h * k
    return h / A, (2.0 * h * k - 2.0) / A, (1.0 - 0.5 * dt * c + h * k) / A


@lru_cache(maxsize=16)
def _unit_element_matrices(n_elements: int, length: float) -> tuple[np.ndarray, np.ndarray]:
    """K and M on the free DOFs for EI (resp. rhoA) = 1 on one element and 0 elsewhere.

    (n_elements, n_free, n_free) each. K and M are linear in the per-element EI and rhoA, so the
    compiled solver assembles any set as sum_e EI_e K_e + k_rot1 E_1 + k_rot2 E_2, exactly as
    `assemble_matrices`; E_1, E_2 are the unit matrices of the support rotations, the first
    and last free DOF (`spring_dofs`), which `_group_modes` adds in place.
    """
    eye = np.eye(n_elements)
    K, M = assemble_matrices(eye, eye, length)
    K.setflags(write=False)
    M.setflags(write=False)
    return K, M


@njit(inline="always")
def _packed(i: int, j: int) -> int:
    """Index of A[i, j] in packed symmetric storage (either order of i, j)."""
    if i < j:
        i, j = j, i
    return i * (i + 1) // 2 + j


@njit(**_JIT)
def _group_modes(
    EIg: np.ndarray,
    rhoAg: np.ndarray,
    krg: np.ndarray,
    Kb: np.ndarray,
    Mb: np.ndarray,
    lam: np.ndarray,
    Phi: np.ndarray,
    ok: np.ndarray,
) -> None:
    """Undamped modes K phi = lam M phi of the LANES sets of a group.

    EIg, rhoAg: (n_elements, LANES); krg: (2, LANES) the support springs k_rot1, k_rot2 (N m/rad,
    on the first and last free DOF; 0 adds nothing: K is bit for bit the simply supported one);
    Kb, Mb: `_unit_element_matrices`. Writes lam (n, LANES),
    Phi (n, n, LANES) with mass-normalised columns (in no particular order or sign) and ok
    (LANES,) = 1.0 where the lane's result is finite. Method: Cholesky M = L L^T, then cyclic
    Jacobi on L^-1 K L^-T, vectorised across the lanes; Jacobi, unlike LAPACK called per set, lets
    all sets of the group run the same sweeps side by side, and it is accurate to round-off for
    the small eigenvalues that matter most here.
    """
    n_e, n = Kb.shape[0], Kb.shape[1]
    acc = carray(stack_f64(LANES), (LANES,))
    cs = carray(stack_f64(LANES), (LANES,))
    sn = carray(stack_f64(LANES), (LANES,))
    tn = carray(stack_f64(LANES), (LANES,))
    K = np.zeros((n, n, LANES))
    M = np.zeros((n, n, LANES))
    for e in range(n_e):
        for i in range(n):
            for j in range(n):
                kb = Kb[e, i, j]
                mb = Mb[e, i, j]
                if kb != 0.0 or mb != 0.0:
                    for v in range(LANES):
                        K[i, j, v] += EIg[e, v] * kb
                        M[i, j, v] += rhoAg[e, v] * mb
    for v in range(LANES):  # the support springs on theta(0) and theta(L) (`spring_dofs`)
        K[0, 0, v] += krg[0, v]
        K[n - 1, n - 1, v] += krg[1, v]
    # Cholesky factor L (lower) of M, then its inverse Li.
    L = np.zeros((n, n, LANES))
    for v in range(LANES):
        ok[v] = 1.0
    for j in range(n):
        for i in range(j, n):
            for v in range(LANES):
                acc[v] = M[i, j, v]
            for k in range(j):
                for v in range(LANES):
                    acc[v] -= L[i, k, v] * L[j, k, v]
            if i == j:
                for v in range(LANES):
                    ok[v] = ok[v] if acc[v] > 0.0 else 0.0
                    L[j, j, v] = np.sqrt(acc[v])
            else:
                for v in range(LANES):
                    L[i, j, v] = acc[v] / L[j, j, v]
    Li = np.zeros((n, n, LANES))
    for j in range(n):
        for v in range(LANES):
            Li[j, j, v] = 1.0 / L[j, j, v]
        for i in range(j + 1, n):
            for v in range(LANES):
                acc[v] = 0.0
            for k in range(j, i):
                for v in range(LANES):
                    acc[v] -= L[i, k, v] * Li[k, j, v]
            for v in range(LANES):
                Li[i, j, v] = acc[v] / L[i, i, v]
    # A = Li K Li^T (symmetric), via T = K Li^T.
    T = np.zeros((n, n, LANES))
    for i in range(n):
        for j in range(n):
            for v in range(LANES):
                acc[v] = 0.0
            for k in range(j + 1):
                for v in range(LANES):
                    acc[v] += K[i, k, v] * Li[j, k, v]
            for v in range(LANES):
                T[i, j, v] = acc[v]
    # A in packed symmetric storage, A[i, j] = P[i (i + 1) / 2 + j] for j <= i: a rotation then
    # updates row and column of p and q in one place.
    P = np.empty((n * (n + 1) // 2, LANES))
    for i in range(n):
        for j in range(i + 1):
            for v in range(LANES):
                acc[v] = 0.0
            for k in range(i + 1):
                for v in range(LANES):
                    acc[v] += Li[i, k, v] * T[k, j, v]
            for v in range(LANES):
                P[_packed(i, j), v] = acc[v]
    V = M  # reuse the storage of M
    for i in range(n):
        for j in range(n):
            for v in range(LANES):
                V[i, j, v] = 1.0 if i == j else 0.0
    # Cyclic Jacobi; a rotation is skipped where |a_pq| is round-off relative to sqrt(a_pp a_qq).
    for _sweep in range(_MAX_SWEEPS):
        n_rot = 0
        for p in range(n - 1):
            ipp = _packed(p, p)
            for q in range(p + 1, n):
                ipq = _packed(q, p)
                iqq = _packed(q, q)
                busy = 0
                for v in range(LANES):
                    apq = P[ipq, v]
                    app = P[ipp, v]
                    aqq = P[iqq, v]
                    big = abs(apq) > _JACOBI_TOL * np.sqrt(abs(app * aqq))
                    theta = (aqq - app) / (2.0 * apq if big else 1.0)
                    t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                    t = (t if theta >= 0.0 else -t) if big else 0.0
                    c = 1.0 / np.sqrt(1.0 + t * t)
                    cs[v] = c
                    sn[v] = t * c
                    tn[v] = t * apq
                    busy += big
                if busy == 0:
                    continue
                n_rot += busy
                # The (p, q) block becomes diagonal (Rutishauser's update of the diagonal).
                for v in range(LANES):
                    P[ipp, v] -= tn[v]
                    P[iqq, v] += tn[v]
                    P[ipq, v] = 0.0
                for r in range(n):
                    if r == p or r == q:
                        continue
                    irp = _packed(r, p)
                    irq = _packed(r, q)
                    for v in range(LANES):
                        x = P[irp, v]
                        y = P[irq, v]
                        P[irp, v] = cs[v] * x - sn[v] * y
                        P[irq, v] = sn[v] * x + cs[v] * y
                for r in range(n):
                    for v in range(LANES):
                        x = V[r, p, v]
                        y = V[r, q, v]
                        V[r, p, v] = cs[v] * x - sn[v] * y
                        V[r, q, v] = sn[v] * x + cs[v] * y
        if n_rot == 0:
            break
    # Phi = Li^T V (mass-normalised because V is orthogonal).
    for i in range(n):
        for v in range(LANES):
            lam[i, v] = P[_packed(i, i), v]
        for j in range(n):
            for v in range(LANES):
                acc[v] = 0.0
            for k in range(i, n):
                for v in range(LANES):
                    acc[v] += Li[k, i, v] * V[k, j, v]
            for v in range(LANES):
                Phi[i, j, v] = acc[v]
    for v in range(LANES):
        for i in range(n):
            if not np.isfinite(lam[i, v]):
                ok[v] = 0.0
            for j in range(n):
                if not np.isfinite(Phi[i, j, v]):
                    ok[v] = 0.0


@njit(**_JIT)
def _group_filters(
    lam: np.ndarray,
    Phi: np.ndarray,
    zeta: np.ndarray,
    dof: np.ndarray,
    he: float,
    dt: float,
    blocks: np.ndarray,
    c1: np.ndarray,
    c2: np.ndarray,
    ok: np.ndarray,
) -> None:
    """Modal filters of a group from its modes (see `newmark_biquad_coefficients`).

    zeta (LANES,); dof (n_elements, 4) free DOF of each element's local DOFs (-1 constrained);
    he the element length. Writes c1, c2 (>= n_modes, LANES) = a1, a2 and blocks
    (n_elements + 1, 4, n_modes, LANES): on element e, mode i times sqrt(b_i) is the cubic
    sum_m blocks[e, m, i] a^m of the local coordinate a (the Hermite interpolation of the mode's
    values at the element's four DOFs, expanded in powers of a). The extra element n_elements is
    all zero and stands for an axle off the bridge.
    """
    n = lam.shape[0]
    n_e = dof.shape[0]
    h = 0.25 * dt * dt
    dv = np.empty(4)
    for v in range(LANES):
        # Rayleigh damping fitted to the two lowest modes (`rayleigh_coefficients`).
        w1 = np.inf
        w2 = np.inf
        for i in range(n):
            w = np.sqrt(max(lam[i, v], 0.0))
            if w < w1:
                w2 = w1
                w1 = w
            elif w < w2:
                w2 = w
        ra = 2.0 * zeta[v] * w1 * w2 / (w1 + w2)
        rb = 2.0 * zeta[v] / (w1 + w2)
        for i in range(n):
            k = max(lam[i, v], 0.0)
            c = ra + rb * k  # 2 zeta_i w_i: Rayleigh damping is diagonal in the modes
            A = 1.0 + 0.5 * dt * c + h * k
            c1[i, v] = (2.0 * h * k - 2.0) / A
            c2[i, v] = (1.0 - 0.5 * dt * c + h * k) / A
            if not (np.isfinite(c1[i, v]) and np.isfinite(c2[i, v])):
                ok[v] = 0.0
            scale = np.sqrt(h / A)
            for e in range(n_e):
                # Mode i at the element's DOFs [w_e, theta_e, w_e+1, theta_e+1], times sqrt(b);
                # then its cubic in the local coordinate a: the Hermite functions expanded.
                for j in range(4):
                    d = dof[e, j]
                    dv[j] = Phi[d, i, v] * scale if d >= 0 else 0.0
                wa, ta, wb, tb = dv[0], he * dv[1], dv[2], he * dv[3]
                blocks[e, 0, i, v] = wa
                blocks[e, 1, i, v] = ta
                blocks[e, 2, i, v] = 3.0 * (wb - wa) - 2.0 * ta - tb
                blocks[e, 3, i, v] = 2.0 * (wa - wb) + ta + tb
            for j in range(4):
                blocks[n_e, j, i, v] = 0.0
        if ok[v] == 0.0:
            # Keep a failed lane harmless for the shared loops; its results are discarded.
            for i in range(n):
                c1[i, v] = 0.0
                c2[i, v] = 0.0
                for e in range(n_e + 1):
                    for j in range(4):
                        blocks[e, j, i, v] = 0.0


@njit(**_JIT)
def _group_model(
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
    k_rot: np.ndarray,
    lanes: np.ndarray,
    fill: int,
    Kb: np.ndarray,
    Mb: np.ndarray,
    dof: np.ndarray,
    he: float,
    dt: float,
    src: np.ndarray,
    blocks: np.ndarray,
    c1: np.ndarray,
    c2: np.ndarray,
    ok: np.ndarray,
) -> None:
    """Modal filters of one group: lanes (LANES,) are set indices, -1 for padding (which
    computes set `fill`); k_rot (n_sets, 2) the support springs. Writes src (the set each lane
    computes), blocks, c1, c2, ok."""
    n_e, n = Kb.shape[0], Kb.shape[1]
    zg = np.empty(LANES)
    EIg = np.empty((n_e, LANES))
    rhoAg = np.empty((n_e, LANES))
    krg = np.empty((2, LANES))
    lam = np.empty((n, LANES))
    Phi = np.empty((n, n, LANES))
    for v in range(LANES):
        src[v] = lanes[v] if lanes[v] >= 0 else fill
        zg[v] = zeta[src[v]]
        krg[0, v] = k_rot[src[v], 0]
        krg[1, v] = k_rot[src[v], 1]
        for e in range(n_e):
            EIg[e, v] = EI[src[v], e]
            rhoAg[e, v] = rhoA[src[v], e]
    _group_modes(EIg, rhoAg, krg, Kb, Mb, lam, Phi, ok)
    _group_filters(lam, Phi, zg, dof, he, dt, blocks, c1, c2, ok)


@njit(**_JIT)
def _modal_model(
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
    blocks: np.ndarray,
    c1: np.ndarray,
    c2: np.ndarray,
    ok: np.ndarray,
) -> None:
    """`_group_model` of every group into arrays with a leading group axis (for inspection and
    timing; `_solve` builds each group's model just before its time loop)."""
    src = np.empty(LANES, dtype=np.int64)
    for grp in range(lane_set.shape[0] // LANES):
        lanes = lane_set[grp * LANES : (grp + 1) * LANES]
        _group_model(
            EI, rhoA, zeta, k_rot, lanes, lane_set[0], Kb, Mb, dof, he, dt, src, blocks[grp],
            c1[grp],
            c2[grp], ok[grp * LANES : (grp + 1) * LANES],
        )  # fmt: skip
