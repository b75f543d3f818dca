"""The fast solver's banded path: Newmark in the physical DOFs, for fine meshes.

See docs/model.md section 9. The modal path (`modal_analysis`, `fast_kernel._solve`) costs
O(n^3) per set for the modes (Jacobi) and is bounded by MAX_MODES; this path costs O(n) per
step and per set, whatever the mesh. The beam's K and M on the free DOFs are banded (half
bandwidth 3: an element couples the four DOFs of its two nodes, numbered in order along the
span), and so is the Newmark effective matrix A = M + dt/2 C + dt^2/4 K with C = a M + b K. Per
group of LANES sets, lanes innermost as in the modal kernel:

1. K, M assembled in lower-band storage, X[i, d] = X[i, i - d] for d = 0..3;
2. the two lowest eigenvalues of K phi = lam M phi, for the Rayleigh coefficients (a, b), by
   subspace iteration with SUBSPACE vectors (X <- K^-1 M X, Rayleigh-Ritz on the subspace,
   started from the sine modes of a uniform beam; banded LDL^T of K, O(n) an iteration);
3. A factored once (banded LDL^T); then every step is the reference's Newmark step
   (`bridge_reference`): rhs = F_k - C (v + dt/2 a) - K (y + dt v + dt^2/4 a), two banded
   products, and a banded solve for the new acceleration; a_0 = M^-1 F_0 from rest.

Same operations as the reference, in another order, so the results agree to round-off.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import njit
from numba.np.numpy_support import carray

from vbi_bayes.identify.fast_kernel import (
    _LOAD_TERMS_SIZE,
    _axle_loads,
    _gather_load_weights,
    _group_output,
)
from vbi_bayes.identify.kernel_tools import _JIT, LANES, MAX_LOAD_TERMS, stack_f64
from vbi_bayes.identify.moving_load import _element_free_index
from vbi_bayes.physics.bridge import assemble_matrices

BAND = 3  # half bandwidth of K, M and A on the free DOFs
SUBSPACE = 4  # subspace iteration vectors (2 wanted; 4 make each iteration gain (2/5)^8)
# Subspace iteration stops one iteration after the two Ritz values changed by less than this
# (relative) in every lane, or after _MAX_ITER iterations.
_RITZ_TOL = 1e-13
_MAX_ITER = 60


@lru_cache(maxsize=16)
def banded_model_inputs(n_elements: int, length: float) -> tuple[np.ndarray, ...]:
    """(ke, me, dof, start) of `_solve_banded` for a uniform mesh of n_elements >= 2.

    ke, me: the 4x4 element matrices for EI = 1, rhoA = 1 ([w, theta, w, theta] of one element,
    taken from `assemble_matrices` on three elements, the middle one unit, so that they are
    its matrices exactly); dof: `_element_free_index`; start (SUBSPACE, 2 n_elements): the
    sine modes 1..SUBSPACE of the uniform beam at the free DOFs (w = sin, theta = its slope).
    """
    h = length / n_elements
    K3, M3 = assemble_matrices(np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0]), 3 * h)
    ke, me = K3[1:5, 1:5].copy(), M3[1:5, 1:5].copy()  # free DOFs 1..4: w_1, th_1, w_2, th_2
    dof = _element_free_index(n_elements)
    n = 2 * n_elements
    x = np.zeros(n)
    rot = np.zeros(n, dtype=bool)
    for e in range(n_elements):
        for m in range(4):
            if dof[e, m] >= 0:
                x[dof[e, m]] = (e + m // 2) * h
                rot[dof[e, m]] = m % 2 == 1
    j = np.arange(1, SUBSPACE + 1)[:, None] * np.pi / length
    start = np.where(rot, j * np.cos(j * x), np.sin(j * x))
    for arr in (ke, me, dof, start):
        arr.setflags(write=False)
    return ke, me, dof, np.ascontiguousarray(start)


@njit(inline="always")
def _ldl(Ab: np.ndarray, Lb: np.ndarray, inv_d: np.ndarray, ok: np.ndarray) -> None:
    """Banded LDL^T of the symmetric Ab (n, BAND + 1, LANES), lower-band storage, per lane.

    Writes Lb[i, d] = L[i, i - d] (d = 1..BAND; unit diagonal) and inv_d = 1 / D; clears ok[v]
    where a pivot is not positive and finite (then that lane's factor is harmless garbage).
    """
    n = Ab.shape[0]
    for j in range(n):
        # Row j of L: L[j, j-d] = (A[j, j-d] - sum_k L[j, k] L[j-d, k] D_k) / D_{j-d}, then D_j.
        for d in range(BAND, 0, -1):
            c = j - d
            if c < 0:
                continue
            for v in range(LANES):
                Lb[j, d, v] = Ab[j, d, v]
            for m in range(d + 1, BAND + 1):  # k = j - m < c, within both rows' bands
                if j - m < 0 or m - d > BAND:
                    continue
                for v in range(LANES):
                    Lb[j, d, v] -= Lb[j, m, v] * Lb[c, m - d, v] / inv_d[j - m, v]
            for v in range(LANES):
                Lb[j, d, v] *= inv_d[c, v]
        for v in range(LANES):
            dj = Ab[j, 0, v]
            for d in range(1, BAND + 1):
                if j - d >= 0:
                    dj -= Lb[j, d, v] * Lb[j, d, v] / inv_d[j - d, v]
            if not (dj > 0.0 and np.isfinite(dj)):
                ok[v] = 0.0
                dj = 1.0
            inv_d[j, v] = 1.0 / dj


@njit(inline="always")
def _ldl_solve(Lb: np.ndarray, inv_d: np.ndarray, x: np.ndarray) -> None:
    """x <- A^-1 x in place (x (n, LANES)), A = L D L^T from `_ldl`."""
    n = x.shape[0]
    for i in range(n):
        for d in range(1, BAND + 1):
            if i - d >= 0:
                for v in range(LANES):
                    x[i, v] -= Lb[i, d, v] * x[i - d, v]
    for i in range(n):
        for v in range(LANES):
            x[i, v] *= inv_d[i, v]
    for i in range(n - 1, -1, -1):
        for d in range(1, BAND + 1):
            if i + d < n:
                for v in range(LANES):
                    x[i, v] -= Lb[i + d, d, v] * x[i + d, v]


@njit(inline="always")
def _band_product(Ab: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """out = A x for the symmetric Ab (n, BAND + 1, LANES) in lower-band storage."""
    n = x.shape[0]
    for i in range(n):
        for v in range(LANES):
            out[i, v] = Ab[i, 0, v] * x[i, v]
        for d in range(1, BAND + 1):
            if i - d >= 0:
                for v in range(LANES):
                    out[i, v] += Ab[i, d, v] * x[i - d, v]
            if i + d < n:
                for v in range(LANES):
                    out[i, v] += Ab[i + d, d, v] * x[i + d, v]


@njit(**_JIT)
def _group_band_matrices(
    EIg: np.ndarray,
    rhoAg: np.ndarray,
    krg: np.ndarray,
    ke: np.ndarray,
    me: np.ndarray,
    dof: np.ndarray,
    Kb: np.ndarray,
    Mb: np.ndarray,
) -> None:
    """K, M (n, BAND + 1, LANES) in lower-band storage: sum_e EI_e k_e (resp. rhoA_e m_e) over
    the elements' free DOFs dof (n_elements, 4), plus the support springs krg (2, LANES) on the
    first and last free DOF, as `physics.bridge.assemble_matrices`. ke, me: the 4x4 element
    matrices for EI = 1, rhoA = 1."""
    n = Kb.shape[0]
    for i in range(n):
        for d in range(BAND + 1):
            for v in range(LANES):
                Kb[i, d, v] = 0.0
                Mb[i, d, v] = 0.0
    for e in range(dof.shape[0]):
        for a in range(4):
            ga = dof[e, a]
            if ga < 0:
                continue
            for b in range(4):
                gb = dof[e, b]
                if gb < 0 or gb > ga:
                    continue
                d = ga - gb
                for v in range(LANES):
                    Kb[ga, d, v] += EIg[e, v] * ke[a, b]
                    Mb[ga, d, v] += rhoAg[e, v] * me[a, b]
    for v in range(LANES):
        Kb[0, 0, v] += krg[0, v]
        Kb[n - 1, 0, v] += krg[1, v]


@njit(**_JIT)
def _lowest_two(
    Kb: np.ndarray, Mb: np.ndarray, start: np.ndarray, lam: np.ndarray, ok: np.ndarray
) -> int:
    """The two lowest eigenvalues lam (2, LANES) of K phi = lam M phi by subspace iteration.

    start (SUBSPACE, n): the starting vectors (shared by the lanes). Clears ok where K is not
    positive definite or the Ritz problem fails. Returns the iterations done.
    """
    n = Kb.shape[0]
    p = start.shape[0]
    Lk = np.empty((n, BAND + 1, LANES))
    dk = np.empty((n, LANES))
    _ldl(Kb, Lk, dk, ok)
    X = np.empty((p, n, LANES))
    Y = np.empty((p, n, LANES))
    Z = np.empty((p, n, LANES))
    for a in range(p):
        for i in range(n):
            for v in range(LANES):
                X[a, i, v] = start[a, i]
        _band_product(Mb, X[a], Y[a])
    Kr = np.empty((p, p))
    Mr = np.empty((p, p))
    old = np.full((2, LANES), np.inf)
    done = False
    it = 0
    while it < _MAX_ITER:
        it += 1
        for a in range(p):  # X <- K^-1 M X; Z = M X
            for i in range(n):
                for v in range(LANES):
                    X[a, i, v] = Y[a, i, v]
            _ldl_solve(Lk, dk, X[a])
            _band_product(Mb, X[a], Z[a])
        for v in range(LANES):
            # Rayleigh-Ritz: X^T K X = X^T M X_old (no cancellation), X^T M X; symmetrised.
            for a in range(p):
                for b in range(a + 1):
                    kr = 0.0
                    kr2 = 0.0
                    mr = 0.0
                    for i in range(n):
                        kr += X[a, i, v] * Y[b, i, v]
                        kr2 += X[b, i, v] * Y[a, i, v]
                        mr += X[a, i, v] * Z[b, i, v]
                    Kr[a, b] = Kr[b, a] = 0.5 * (kr + kr2)
                    Mr[a, b] = Mr[b, a] = mr
            if ok[v] == 0.0 or not (np.all(np.isfinite(Kr)) and np.all(np.isfinite(Mr))):
                ok[v] = 0.0
                lam[0, v] = lam[1, v] = 1.0
                continue
            # Kr q = mu Mr q via Mr = R R^T (Cholesky), eigh of R^-1 Kr R^-T.
            R = np.linalg.cholesky(Mr)
            Ri = np.linalg.inv(R)
            mu, W = np.linalg.eigh(Ri @ Kr @ Ri.T)
            Q = Ri.T @ W  # Mr-orthonormal Ritz vectors, ascending mu
            lam[0, v] = mu[0]
            lam[1, v] = mu[1]
            # X <- X Q, Y <- Z Q (= M X Q): the next iteration's M X without a product.
            for i in range(n):
                for a in range(p):
                    sx = 0.0
                    sz = 0.0
                    for b in range(p):
                        sx += X[b, i, v] * Q[b, a]
                        sz += Z[b, i, v] * Q[b, a]
                    Kr[0, a] = sx  # row buffers: X, Y of DOF i for all vectors
                    Mr[0, a] = sz
                for a in range(p):
                    X[a, i, v] = Kr[0, a]
                    Y[a, i, v] = Mr[0, a]
        if done:
            break
        done = True
        for v in range(LANES):
            for j in range(2):
                if ok[v] != 0.0 and not abs(lam[j, v] - old[j, v]) <= _RITZ_TOL * lam[j, v]:
                    done = False
                old[j, v] = lam[j, v]
    return it


@njit(**_JIT)
def _solve_banded(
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
    ke: np.ndarray,
    me: np.ndarray,
    dof: np.ndarray,
    start: np.ndarray,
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
    """The banded path of every group of LANES sets; same arguments and outputs as
    `fast_kernel._solve`, except ke, me (4, 4) the element matrices for EI = rhoA = 1, dof
    (n_elements, 4) the elements' free DOFs and start (SUBSPACE, n_free) the eigen-solver's
    starting vectors (see the module docstring)."""
    n_groups = lane_set.shape[0] // LANES
    n_axles, n_steps = element.shape
    n_e = dof.shape[0]
    n = 2 * n_e
    two = n_axles == 2
    n_terms = load_weight.shape[2]
    hdt = 0.5 * dt
    qdt = 0.25 * dt * dt
    p0 = carray(stack_f64(LANES), (LANES,))
    p1 = carray(stack_f64(LANES), (LANES,))
    ra = carray(stack_f64(LANES), (LANES,))
    rb = carray(stack_f64(LANES), (LANES,))
    lw = carray(stack_f64(_LOAD_TERMS_SIZE), (2, MAX_LOAD_TERMS, LANES))
    ok = np.empty(LANES)
    src = np.empty(LANES, dtype=np.int64)
    EIg = np.empty((n_e, LANES))
    rhoAg = np.empty((n_e, LANES))
    krg = np.empty((2, LANES))
    lam = np.empty((2, LANES))
    Kb = np.empty((n, BAND + 1, LANES))
    Mb = np.empty((n, BAND + 1, LANES))
    Ab = np.empty((n, BAND + 1, LANES))
    La = np.empty((n, BAND + 1, LANES))
    da = np.empty((n, LANES))
    y = np.empty((n, LANES))
    vel = np.empty((n, LANES))
    acc = np.empty((n, LANES))
    u1 = np.empty((n, LANES))
    w = np.empty((n, LANES))
    rhs = np.empty((n, LANES))
    tmp = np.empty((n, LANES))
    prof = np.empty((n_axles, n_steps, LANES))
    for grp in range(n_groups):
        lanes = lane_set[grp * LANES : (grp + 1) * LANES]
        for v in range(LANES):
            src[v] = lanes[v] if lanes[v] >= 0 else lane_set[0]
            ok[v] = 1.0
            krg[0, v] = k_rot[src[v], 0]
            krg[1, v] = k_rot[src[v], 1]
            for e in range(n_e):
                EIg[e, v] = EI[src[v], e]
                rhoAg[e, v] = rhoA[src[v], e]
        _group_band_matrices(EIg, rhoAg, krg, ke, me, dof, Kb, Mb)
        _lowest_two(Kb, Mb, start, lam, ok)
        for v in range(LANES):
            # Rayleigh damping fitted to the two lowest modes (`rayleigh_coefficients`).
            w1 = np.sqrt(max(lam[0, v], 0.0))
            w2 = np.sqrt(max(lam[1, v], 0.0))
            ra[v] = 2.0 * zeta[src[v]] * w1 * w2 / (w1 + w2)
            rb[v] = 2.0 * zeta[src[v]] / (w1 + w2)
            if not (np.isfinite(ra[v]) and np.isfinite(rb[v])):
                ok[v] = 0.0
                ra[v] = rb[v] = 0.0
        for i in range(n):  # A = M + dt/2 (a M + b K) + dt^2/4 K
            for d in range(BAND + 1):
                for v in range(LANES):
                    Ab[i, d, v] = (Mb[i, d, v] + hdt * (ra[v] * Mb[i, d, v] + rb[v] * Kb[i, d, v])
                                   + qdt * Kb[i, d, v])  # fmt: skip
        _ldl(Mb, La, da, ok)  # for a_0; A replaces it after the first step
        _gather_load_weights(load_weight, src, lw)
        for i in range(n):
            for v in range(LANES):
                y[i, v] = 0.0
                vel[i, v] = 0.0
        for k in range(n_steps):
            _axle_loads(k, two, loads, lw, load_signal, n_terms, src, p0, p1)
            if k > 0:
                # rhs = -(a M u1 + K w), u1 = v + dt/2 a, w = b u1 + y + dt v + dt^2/4 a.
                for i in range(n):
                    for v in range(LANES):
                        u1[i, v] = vel[i, v] + hdt * acc[i, v]
                        w[i, v] = rb[v] * u1[i, v] + y[i, v] + dt * vel[i, v] + qdt * acc[i, v]
                _band_product(Mb, u1, rhs)
                _band_product(Kb, w, tmp)
                for i in range(n):
                    for v in range(LANES):
                        rhs[i, v] = -(ra[v] * rhs[i, v] + tmp[i, v])
            else:
                for i in range(n):
                    for v in range(LANES):
                        rhs[i, v] = 0.0
            # F = -sum_i N(x_i) P_i on the four DOFs of each axle's element.
            for ax in range(n_axles):
                e = element[ax, k]
                if e < 0:
                    continue
                for m in range(4):
                    g = dof[e, m]
                    if g < 0:
                        continue
                    s = shape[ax, k, m]
                    if ax == 0:
                        for v in range(LANES):
                            rhs[g, v] += p0[v] * s
                    else:
                        for v in range(LANES):
                            rhs[g, v] += p1[v] * s
            if k == 0:
                # From rest: a_0 = M^-1 F_0.
                _ldl_solve(La, da, rhs)
                for i in range(n):
                    for v in range(LANES):
                        acc[i, v] = rhs[i, v]
                _ldl(Ab, La, da, ok)
            else:
                _ldl_solve(La, da, rhs)
                for i in range(n):
                    for v in range(LANES):
                        s = acc[i, v] + rhs[i, v]
                        y[i, v] += dt * vel[i, v] + qdt * s
                        vel[i, v] += hdt * s
                        acc[i, v] = rhs[i, v]
            for ax in range(n_axles):
                e = element[ax, k]
                for v in range(LANES):
                    prof[ax, k, v] = 0.0
                if e < 0:
                    continue
                for m in range(4):
                    g = dof[e, m]
                    if g < 0:
                        continue
                    s = shape[ax, k, m]
                    for v in range(LANES):
                        prof[ax, k, v] += s * y[g, v]
        _group_output(
            mode, prof, lanes, src, ok, e0, g_index, g_weight, g_sign, offset,
            out_profiles, out_residual, out_J,
        )  # fmt: skip
