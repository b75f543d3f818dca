"""Bridge response to a known moving load, for many parameter sets at once (MODEL.md section 9).

The inverse map of VBI identification evaluates, for every candidate parameter set theta =
(EI per element, rhoA per element, zeta), the bridge's response y(t) to the contact forces P_i(t)
derived from the measured vehicle, and from it the bridge deflection under each axle ("bridge
profile") y~_i(t_k) = N(x_i(t_k))^T y_k. Physics:

    M y'' + C y' + K y = F(t),   C = a M + b K,   F(t) = - sum_i N(x_i(t)) P_i(t)

with a, b fitted per set to its own modes 1 and 2 (damping ratio zeta), the bridge at rest at the
first step, Newmark average acceleration in acceleration form (MODEL.md section 6) and a_0 from the
equation of motion at the first step.

Two implementations:

* `bridge_profiles_reference`: full matrices, step by step in Python. Slow and plainly right; it is
  the independent reference of the tests.
* `bridge_profiles`, `mismatch_objective`, `mismatch_residual`: the fast engine. Rayleigh damping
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

Parameter sets that are not physical (EI or rhoA <= 0 or non-finite, zeta outside [0, 1)) give
NaN profiles and residuals and J = +inf, without affecting the other sets of the batch.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import llvmlite.ir
import numpy as np
import scipy.linalg
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.numpy_support import carray

from vbi_bayes.errors import DataError
from vbi_bayes.physics.bridge import (
    assemble_matrices,
    evaluate_shapes,
    free_dofs,
    hermite_shape_functions,
    rayleigh_coefficients,
)

__all__ = [
    "LANES",
    "MAX_MODES",
    "MovingLoadCase",
    "ResidualGrid",
    "bridge_profiles",
    "bridge_profiles_reference",
    "mismatch_objective",
    "mismatch_residual",
    "newmark_biquad_coefficients",
    "valid_parameter_sets",
]

# Parameter sets processed side by side in the compiled loops (a group). A compile-time constant,
# so that the innermost loops over a group's sets have a fixed trip count and LLVM turns them into
# whole SIMD vectors; 16 measured best on this machine (8 and 32: about 10 % and 20 % slower). A
# batch is padded to whole groups, so batches of fewer than 16 sets cost as much as 16.
LANES = 16
# Bound on the number of modes (2 n_elements), for the stack buffers of the filter state.
MAX_MODES = 64
_STATE_SIZE = MAX_MODES * LANES
# Jacobi: a rotation is done while |a_pq| > tol sqrt(|a_pp a_qq|); sweeps are capped (a 12-DOF
# bridge needs about 7).
_JACOBI_TOL = 1e-15
_MAX_SWEEPS = 40

# Kernel modes (one kernel, three outputs).
_PROFILES, _OBJECTIVE, _RESIDUAL = 0, 1, 2


@dataclass(frozen=True)
class MovingLoadCase:
    """Where the axles are, step by step, on a simply supported Hermite-element bridge.

    element: (n_axles, n_steps) int64, element under the axle or -1 off the bridge; shape:
    (n_axles, n_steps, 4) float64 Hermite shape values of that element's DOFs [w_e, theta_e,
    w_e+1, theta_e+1] (zero off the bridge); free_index: (n_axles, n_steps, 4) int64 positions of
    those DOFs in the free-DOF vector (-1 for a constrained DOF, whose entry is dropped). Step 0 is
    the first step of the window; the bridge is at rest there. The constructor checks that each
    shape row is the Hermite functions of one local coordinate a = N_3 + (N_2 + N_4) / h in
    [0, 1] (the fast engine evaluates mode shapes from a) and converts the arrays to contiguous
    int64 / float64.
    """

    length: float
    n_elements: int
    dt: float
    element: np.ndarray
    shape: np.ndarray
    free_index: np.ndarray

    def __post_init__(self) -> None:
        element = np.ascontiguousarray(self.element, dtype=np.int64)
        shape = np.ascontiguousarray(self.shape, dtype=np.float64)
        free_index = np.ascontiguousarray(self.free_index, dtype=np.int64)
        if element.ndim != 2 or element.shape[1] < 1:
            raise DataError(f"element must be (n_axles, n_steps), got {element.shape}")
        if shape.shape != element.shape + (4,) or free_index.shape != element.shape + (4,):
            raise DataError(
                f"shape {shape.shape} and free_index {free_index.shape} must be "
                f"{element.shape + (4,)}"
            )
        if not (self.length > 0 and self.dt > 0 and self.n_elements >= 1):
            raise DataError("length, dt and n_elements must be positive")
        if np.any((element < -1) | (element >= self.n_elements)):
            raise DataError("element indices must be in [-1, n_elements)")
        if not np.all(np.isfinite(shape)) or np.any(shape[element < 0] != 0.0):
            raise DataError("shape values must be finite and zero off the bridge")
        # The fast engine reads mode shapes per element, so the DOF map must be the standard one.
        on = element >= 0
        expected = _element_free_index(self.n_elements)[element[on]]
        if not np.array_equal(free_index[on], expected):
            raise DataError("free_index does not match the element's DOFs")
        h = self.length / self.n_elements
        a = shape[on, 2] + (shape[on, 1] + shape[on, 3]) / h
        hermite, _ = hermite_shape_functions(a, h)
        dev = np.abs(hermite - shape[on]) / np.array([1.0, h, 1.0, h])
        if a.size and (np.max(dev) > 1e-12 or np.min(a) < -1e-12 or np.max(a) > 1.0 + 1e-12):
            raise DataError("shape values are not the Hermite functions of a point in the element")
        object.__setattr__(self, "element", element)
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "free_index", free_index)
        object.__setattr__(self, "length", float(self.length))
        object.__setattr__(self, "n_elements", int(self.n_elements))
        object.__setattr__(self, "dt", float(self.dt))

    @classmethod
    def from_positions(
        cls, positions: np.ndarray, length: float, n_elements: int, dt: float
    ) -> MovingLoadCase:
        """Build a case from axle positions (n_axles, n_steps) in m; off [0, L] = off the bridge."""
        positions = np.asarray(positions, dtype=float)
        if positions.ndim != 2:
            raise DataError(f"positions must be (n_axles, n_steps), got {positions.shape}")
        ev = evaluate_shapes(positions, length, n_elements)
        return cls(
            length=length,
            n_elements=n_elements,
            dt=dt,
            element=ev.element.reshape(positions.shape),
            shape=ev.values.reshape(positions.shape + (4,)),
            free_index=ev.free_index.reshape(positions.shape + (4,)),
        )

    @property
    def n_axles(self) -> int:
        return self.element.shape[0]

    @property
    def n_steps(self) -> int:
        return self.element.shape[1]

    @property
    def n_free(self) -> int:
        """Free DOFs of the bridge (= number of modes)."""
        return 2 * self.n_elements

    def interpolation_rows(self) -> np.ndarray:
        """Dense N(x_i(t_k)) rows on the free DOFs, (n_axles, n_steps, n_free)."""
        out = np.zeros(self.element.shape + (self.n_free + 1,))
        # Column n_free collects the constrained DOFs and is dropped.
        cols = np.where(self.free_index < 0, self.n_free, self.free_index)
        np.put_along_axis(out, cols, self.shape, axis=-1)
        return out[..., : self.n_free]


@dataclass(frozen=True)
class ResidualGrid:
    """Residual of the road mismatch on a grid, from the axles' bridge profiles.

    e_j = e0_j - sum_i sign_i sum_t weight[i, j, t] y~_i[index[i, j] + t] (an interpolation
    over n_taps consecutive samples; 2 taps: linear), J = offset + sum_j e_j^2. e0: (n_grid,)
    or (n_sets, n_grid); index: (n_axles, n_grid) int; weight: (n_axles, n_grid, n_taps);
    sign: (n_axles,). index + t may reach n_steps only where weight[..., t] is 0.
    """

    e0: np.ndarray
    index: np.ndarray
    weight: np.ndarray
    sign: np.ndarray
    offset: float = 0.0

    def __post_init__(self) -> None:
        e0 = np.ascontiguousarray(self.e0, dtype=np.float64)
        index = np.ascontiguousarray(self.index, dtype=np.int64)
        weight = np.ascontiguousarray(self.weight, dtype=np.float64)
        sign = np.ascontiguousarray(self.sign, dtype=np.float64)
        if index.ndim != 2 or weight.ndim != 3 or weight.shape[:2] != index.shape:
            raise DataError(
                f"index {index.shape} / weight {weight.shape} must be (n_axles, n_grid)"
            )
        if sign.shape != (index.shape[0],):
            raise DataError(f"sign must be ({index.shape[0]},), got {sign.shape}")
        if e0.shape[-1:] != index.shape[1:] or e0.ndim not in (1, 2):
            raise DataError(f"e0 must be (n_grid,) or (n_sets, n_grid), got {e0.shape}")
        object.__setattr__(self, "e0", e0)
        object.__setattr__(self, "index", index)
        object.__setattr__(self, "weight", weight)
        object.__setattr__(self, "sign", sign)
        object.__setattr__(self, "offset", float(self.offset))

    @property
    def n_grid(self) -> int:
        return self.index.shape[1]

    def check(self, case: MovingLoadCase, n_sets: int) -> None:
        """Raise DataError unless the grid fits the case and a batch of n_sets."""
        if self.index.shape[0] != case.n_axles:
            raise DataError(f"grid has {self.index.shape[0]} axles, the case {case.n_axles}")
        if np.any(self.index < 0) or np.any(self.index >= case.n_steps):
            raise DataError("grid index out of [0, n_steps)")
        reach = self.index[..., None] + np.arange(self.weight.shape[-1])
        if np.any((reach >= case.n_steps) & (self.weight != 0.0)):
            raise DataError("grid index + tap reaches n_steps with a non-zero weight")
        if self.e0.ndim == 2 and self.e0.shape[0] != n_sets:
            raise DataError(f"e0 has {self.e0.shape[0]} sets, the batch {n_sets}")


def _element_free_index(n_elements: int) -> np.ndarray:
    """(n_elements, 4): free-DOF index of each element's local DOFs, -1 where constrained."""
    full_to_free = np.full(2 * (n_elements + 1), -1, dtype=np.int64)
    full_to_free[free_dofs(n_elements)] = np.arange(2 * n_elements)
    return full_to_free[2 * np.arange(n_elements)[:, None] + np.arange(4)[None, :]]


def valid_parameter_sets(EI: np.ndarray, rhoA: np.ndarray, zeta: np.ndarray) -> np.ndarray:
    """(n_sets,) bool: EI, rhoA finite and > 0 on every element, 0 <= zeta < 1."""
    ok_e = np.all(np.isfinite(EI) & (EI > 0), axis=-1)
    ok_m = np.all(np.isfinite(rhoA) & (rhoA > 0), axis=-1)
    return ok_e & ok_m & np.isfinite(zeta) & (zeta >= 0) & (zeta < 1)


def _prepare(
    case: MovingLoadCase,
    loads: np.ndarray,
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Check and broadcast the inputs: loads (1 or n_sets, n_axles, n_steps), EI, rhoA
    (n_sets, n_elements), zeta (n_sets,)."""
    EI = np.atleast_2d(np.asarray(EI, dtype=np.float64))
    rhoA = np.atleast_2d(np.asarray(rhoA, dtype=np.float64))
    n_sets = max(EI.shape[0], rhoA.shape[0])
    shape = (n_sets, case.n_elements)
    try:
        EI = np.broadcast_to(EI, shape)
        rhoA = np.broadcast_to(rhoA, shape)
        zeta = np.broadcast_to(np.asarray(zeta, dtype=np.float64), (n_sets,))
    except ValueError as exc:
        raise DataError(f"EI, rhoA must be (n_sets, {case.n_elements}), zeta (n_sets,)") from exc
    loads = np.asarray(loads, dtype=np.float64)
    if loads.ndim == 2:
        loads = loads[None]
    if loads.ndim != 3 or loads.shape[1:] != (case.n_axles, case.n_steps):
        raise DataError(
            f"loads must be (n_axles, n_steps) or (n_sets, n_axles, n_steps), got {loads.shape}"
        )
    if loads.shape[0] not in (1, n_sets):
        raise DataError(f"loads have {loads.shape[0]} sets, the parameters {n_sets}")
    return np.ascontiguousarray(loads), EI, rhoA, zeta


# --------------------------------------------------------------------------------------------
# Reference
# --------------------------------------------------------------------------------------------


def bridge_profiles_reference(
    case: MovingLoadCase,
    loads: np.ndarray,
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
) -> np.ndarray:
    """Bridge profiles y~_i(t_k) by plain full-matrix Newmark, one set at a time (slow).

    loads: (n_axles, n_steps) or (n_sets, n_axles, n_steps), downward contact forces in N; EI,
    rhoA: (n_sets, n_elements) in N m^2 and kg/m; zeta: (n_sets,). Returns (n_sets, n_axles,
    n_steps) in m (positive up); NaN for non-physical sets.
    """
    loads, EI, rhoA, zeta = _prepare(case, loads, EI, rhoA, zeta)
    n_sets = EI.shape[0]
    dt = case.dt
    rows = case.interpolation_rows()
    out = np.full((n_sets, case.n_axles, case.n_steps), np.nan)
    valid = valid_parameter_sets(EI, rhoA, zeta)
    for s in np.flatnonzero(valid):
        K, M = assemble_matrices(EI[s], rhoA[s], case.length)
        with np.errstate(all="ignore"):
            try:
                # Independent of the engine's modes: scipy's generalised symmetric eigensolver.
                lam = scipy.linalg.eigh(K, M, eigvals_only=True, subset_by_index=(0, 1))
            except (ValueError, np.linalg.LinAlgError):
                continue  # matrices that overflow: the set stays NaN
            w = np.sqrt(np.clip(lam, 0.0, None))
            a, b = rayleigh_coefficients(w[0], w[1], zeta[s])
            C = a * M + b * K
            A = M + 0.5 * dt * C + 0.25 * dt * dt * K
        if not np.all(np.isfinite(A)):
            continue
        lu = scipy.linalg.lu_factor(A)
        P = loads[min(s, loads.shape[0] - 1)]
        F = -np.einsum("ik,ikf->kf", P, rows)
        y = np.zeros(case.n_free)
        v = np.zeros(case.n_free)
        acc = scipy.linalg.solve(M, F[0], assume_a="pos")
        out[s, :, 0] = rows[:, 0] @ y
        for k in range(1, case.n_steps):
            rhs = F[k] - C @ (v + 0.5 * dt * acc) - K @ (y + dt * v + 0.25 * dt * dt * acc)
            acc_new = scipy.linalg.lu_solve(lu, rhs)
            y = y + dt * v + 0.25 * dt * dt * (acc + acc_new)
            v = v + 0.5 * dt * (acc + acc_new)
            acc = acc_new
            out[s, :, k] = rows[:, k] @ y
    return out


# --------------------------------------------------------------------------------------------
# Modal biquads
# --------------------------------------------------------------------------------------------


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
    compiled engine assembles any set as sum_e EI_e K_e + ..., exactly as `assemble_matrices`.
    """
    eye = np.eye(n_elements)
    K, M = assemble_matrices(eye, eye, length)
    K.setflags(write=False)
    M.setflags(write=False)
    return K, M


@intrinsic
def _stack_f64(typingctx, n):  # numba intrinsic: typing context and literal size
    """Pointer to n float64 on the stack of the calling compiled function (n a literal int).

    Why: LLVM knows that a non-escaping stack buffer aliases no argument array, so loops over
    the lanes that read heap arrays and update such buffers vectorise without runtime overlap
    checks (numba gives no `restrict` for arrays, and its SLP vectoriser is off by default).
    """
    if not isinstance(n, types.IntegerLiteral):
        return None
    size = n.literal_value

    def codegen(context, builder, sig, args):
        return cgutils.alloca_once(builder, context.get_value_type(types.float64), size=size)

    return types.CPointer(types.float64)(n), codegen


@intrinsic
def _fma(typingctx, a, b, c):  # numba intrinsic: typing context and three float64
    """a * b + c with one rounding (llvm.fma), in every compilation context.

    Why explicit: with fastmath "contract" LLVM fused multiply-adds wherever its optimisation
    context allowed, so a kernel compiled together with freshly compiled callees (inlined)
    rounded differently from one calling the same callees loaded from numba's cache, and
    results of cold and warm runs differed in the last bits (issue 8.2). No kernel allows
    contraction now; the hot loops ask for their FMAs here, which keeps their speed.
    """
    if not all(isinstance(x, types.Float) for x in (a, b, c)):
        return None
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        f64 = context.get_value_type(types.float64)
        fnty = llvmlite.ir.FunctionType(f64, [f64, f64, f64])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.fma.f64")
        x, y, z = (context.cast(builder, v, t, types.float64)
                   for v, t in zip(args, signature.args, strict=True))  # fmt: skip
        return builder.call(fn, [x, y, z])

    return sig, codegen


# No fastmath: results must not depend on how LLVM inlines (see _fma).
_JIT = dict(cache=True, error_model="numpy")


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
    Kb: np.ndarray,
    Mb: np.ndarray,
    lam: np.ndarray,
    Phi: np.ndarray,
    ok: np.ndarray,
) -> None:
    """Undamped modes K phi = lam M phi of the LANES sets of a group.

    EIg, rhoAg: (n_elements, LANES); Kb, Mb: `_unit_element_matrices`. Writes lam (n, LANES),
    Phi (n, n, LANES) with mass-normalised columns (in no particular order or sign) and ok
    (LANES,) = 1.0 where the lane's result is finite. Method: Cholesky M = L L^T, then cyclic
    Jacobi on L^-1 K L^-T, vectorised across the lanes; Jacobi, unlike LAPACK called per set, lets
    all sets of the group run the same sweeps side by side, and it is accurate to round-off for
    the small eigenvalues that matter most here.
    """
    n_e, n = Kb.shape[0], Kb.shape[1]
    acc = carray(_stack_f64(LANES), (LANES,))
    cs = carray(_stack_f64(LANES), (LANES,))
    sn = carray(_stack_f64(LANES), (LANES,))
    tn = carray(_stack_f64(LANES), (LANES,))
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
    computes set `fill`). Writes src (the set each lane computes), blocks, c1, c2, ok."""
    n_e, n = Kb.shape[0], Kb.shape[1]
    zg = np.empty(LANES)
    EIg = np.empty((n_e, LANES))
    rhoAg = np.empty((n_e, LANES))
    lam = np.empty((n, LANES))
    Phi = np.empty((n, n, LANES))
    for v in range(LANES):
        src[v] = lanes[v] if lanes[v] >= 0 else fill
        zg[v] = zeta[src[v]]
        for e in range(n_e):
            EIg[e, v] = EI[src[v], e]
            rhoAg[e, v] = rhoA[src[v], e]
    _group_modes(EIg, rhoAg, Kb, Mb, lam, Phi, ok)
    _group_filters(lam, Phi, zg, dof, he, dt, blocks, c1, c2, ok)


@njit(**_JIT)
def _modal_model(
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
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
    timing; `_engine` builds each group's model just before its time loop)."""
    src = np.empty(LANES, dtype=np.int64)
    for grp in range(lane_set.shape[0] // LANES):
        lanes = lane_set[grp * LANES : (grp + 1) * LANES]
        _group_model(
            EI, rhoA, zeta, lanes, lane_set[0], Kb, Mb, dof, he, dt, src, blocks[grp], c1[grp],
            c2[grp], ok[grp * LANES : (grp + 1) * LANES],
        )  # fmt: skip


@njit(**_JIT)
def _engine(
    mode: int,
    element: np.ndarray,
    shape: np.ndarray,
    loads: np.ndarray,
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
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
    lane_set[0]). One or two axles. Outputs are written only for sets whose model is finite.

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
    shared_loads = loads.shape[0] == 1
    shared_e0 = e0.shape[0] == 1
    n_grid = g_index.shape[1]
    n_taps = g_weight.shape[2]
    # Filter state and coefficients of one group, lanes innermost, on the stack (_stack_f64).
    s1 = carray(_stack_f64(_STATE_SIZE), (MAX_MODES, LANES))
    s2 = carray(_stack_f64(_STATE_SIZE), (MAX_MODES, LANES))
    c1 = carray(_stack_f64(_STATE_SIZE), (MAX_MODES, LANES))
    c2 = carray(_stack_f64(_STATE_SIZE), (MAX_MODES, LANES))
    y0 = carray(_stack_f64(LANES), (LANES,))
    y1 = carray(_stack_f64(LANES), (LANES,))
    p0 = carray(_stack_f64(LANES), (LANES,))
    p1 = carray(_stack_f64(LANES), (LANES,))
    acc = carray(_stack_f64(LANES), (LANES,))
    res = carray(_stack_f64(LANES), (LANES,))
    ok = np.empty(LANES)
    src = np.empty(LANES, dtype=np.int64)
    B = np.empty((n_e + 1, 4, n_modes, LANES))
    prof = np.empty((n_axles, n_steps, LANES))  # every entry is written each group
    for grp in range(n_groups):
        lanes = lane_set[grp * LANES : (grp + 1) * LANES]
        _group_model(EI, rhoA, zeta, lanes, lane_set[0], Kb, Mb, dof, he, dt, src, B, c1, c2, ok)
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
            if shared_loads:
                for v in range(LANES):
                    p0[v] = -loads[0, 0, k]
                    p1[v] = -loads[0, 1, k] if two else 0.0
            else:
                for v in range(LANES):
                    p0[v] = -loads[src[v], 0, k]
                    p1[v] = -loads[src[v], 1, k] if two else 0.0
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
        # Output of the group.
        if mode == _PROFILES:
            for i in range(n_axles):
                for k in range(n_steps):
                    for v in range(LANES):
                        if lanes[v] >= 0 and ok[v] != 0.0:
                            out_profiles[lanes[v], i, k] = prof[i, k, v]
            continue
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
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The fast engine's modal model of the valid sets, by groups (for tests and benchmarks).

    EI, rhoA (n_sets, n_elements), zeta (n_sets,) as `_prepare` returns them. Returns blocks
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
            lane_set, Kb, Mb, _element_free_index(n_e), case.length / n_e, case.dt, blocks, a1, a2,
            ok,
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
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shared driver of the fast entry points; returns (profiles, residual, J)."""
    if case.n_axles > 2:
        raise DataError(f"the fast engine handles 1 or 2 axles, the case has {case.n_axles}")
    if case.n_free > MAX_MODES:
        raise DataError(f"the fast engine handles up to {MAX_MODES // 2} elements")
    loads, EI, rhoA, zeta = _prepare(case, loads, EI, rhoA, zeta)
    n_sets = EI.shape[0]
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
    lane_set = _pack_lanes(valid_parameter_sets(EI, rhoA, zeta))
    if lane_set.size:
        Kb, Mb = _unit_element_matrices(case.n_elements, case.length)
        _engine(
            mode,
            case.element,
            case.shape,
            loads,
            np.ascontiguousarray(EI),
            np.ascontiguousarray(rhoA),
            np.ascontiguousarray(zeta),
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
) -> np.ndarray:
    """Bridge profiles y~_i(t_k), fast (modal biquads); same contract as the reference.

    loads: (n_axles, n_steps) shared by all sets, or (n_sets, n_axles, n_steps), in N (downward);
    EI, rhoA: (n_sets, n_elements); zeta: (n_sets,). Returns (n_sets, n_axles, n_steps) float64 in
    m, NaN for non-physical sets.
    """
    return _run(_PROFILES, case, loads, EI, rhoA, zeta, None)[0]


def mismatch_objective(
    case: MovingLoadCase,
    loads: np.ndarray,
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
    grid: ResidualGrid,
) -> np.ndarray:
    """J = grid.offset + sum_j e_j^2 per set, (n_sets,); +inf for non-physical sets.

    The residual e is formed from the bridge profiles inside the compiled loop, group by group,
    without materialising the profiles of the whole batch.
    """
    return _run(_OBJECTIVE, case, loads, EI, rhoA, zeta, grid)[2]


def mismatch_residual(
    case: MovingLoadCase,
    loads: np.ndarray,
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
    grid: ResidualGrid,
) -> np.ndarray:
    """Residual e (n_sets, n_grid) of `mismatch_objective` (same code path); NaN rows for
    non-physical sets."""
    return _run(_RESIDUAL, case, loads, EI, rhoA, zeta, grid)[1]
