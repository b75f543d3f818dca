"""Where the axles are on the bridge and how the residual grid reads their profiles.

`MovingLoadCase` (the element and Hermite shape values under each axle at each step of the
on-bridge window), `ResidualGrid` (how the road mismatch e = R_1 - R_2 on the spatial grid
is formed from the axles' bridge profiles), and the input checks shared by the fast solver
(`fast_bridge`) and its reference (`bridge_reference`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vbi_bayes.errors import DataError
from vbi_bayes.identify.kernel_tools import MAX_LOAD_TERMS
from vbi_bayes.physics.bridge import evaluate_shapes, free_dofs, hermite_shape_functions


@dataclass(frozen=True)
class MovingLoadCase:
    """Where the axles are, step by step, on a Hermite-element bridge on two supports.

    element: (n_axles, n_steps) int64, element under the axle or -1 off the bridge; shape:
    (n_axles, n_steps, 4) float64 Hermite shape values of that element's DOFs [w_e, theta_e,
    w_e+1, theta_e+1] (zero off the bridge); free_index: (n_axles, n_steps, 4) int64 positions of
    those DOFs in the free-DOF vector (-1 for a constrained DOF, whose entry is dropped). Step 0 is
    the first step of the window; the bridge is at rest there. The constructor checks that each
    shape row is the Hermite functions of one local coordinate a = N_3 + (N_2 + N_4) / h in
    [0, 1] (the fast solver evaluates mode shapes from a) and converts the arrays to contiguous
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
        # The fast solver reads mode shapes per element, so the DOF map must be the standard one.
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


def valid_parameter_sets(
    EI: np.ndarray, rhoA: np.ndarray, zeta: np.ndarray, k_rot: np.ndarray | None = None
) -> np.ndarray:
    """(n_sets,) bool: EI, rhoA finite and > 0 on every element, 0 <= zeta < 1, and the support
    springs k_rot (n_sets, 2), when given, finite and >= 0."""
    ok_e = np.all(np.isfinite(EI) & (EI > 0), axis=-1)
    ok_m = np.all(np.isfinite(rhoA) & (rhoA > 0), axis=-1)
    ok = ok_e & ok_m & np.isfinite(zeta) & (zeta >= 0) & (zeta < 1)
    if k_rot is not None:
        ok &= np.all(np.isfinite(k_rot) & (k_rot >= 0), axis=-1)
    return ok


def _prepare_springs(k_rot: np.ndarray | None, n_sets: int) -> np.ndarray:
    """The support springs (k_rot1, k_rot2) in N m/rad as a contiguous (n_sets, 2) array:
    None (simply supported: zeros), one pair (2,) shared by all sets, or (n_sets, 2)."""
    if k_rot is None:
        return np.zeros((n_sets, 2))
    k = np.asarray(k_rot, dtype=np.float64)
    try:
        return np.ascontiguousarray(np.broadcast_to(k, (n_sets, 2)))
    except ValueError as exc:
        raise DataError(f"k_rot must be (2,) or ({n_sets}, 2), got {k.shape}") from exc


@dataclass(frozen=True)
class LoadTerms:
    """Contact forces as sums of signals, P[s, i, k] = sum_t weight[s, i, t] signal[i, t, k]
    (N, downward): the fast solver forms them per step instead of reading (n_sets, n_axles,
    n_steps). weight (n_sets, n_axles, n_terms), signal (n_axles, n_terms, n_steps)."""

    weight: np.ndarray
    signal: np.ndarray

    def dense(self) -> np.ndarray:
        """P (n_sets, n_axles, n_steps)."""
        return np.einsum("sit,itk->sik", self.weight, self.signal)


def _prepare_terms(case: MovingLoadCase, loads: LoadTerms, n_sets: int):
    """Checked, contiguous (weight, signal) of load terms."""
    w = np.ascontiguousarray(loads.weight, dtype=np.float64)
    sig = np.ascontiguousarray(loads.signal, dtype=np.float64)
    if (w.ndim != 3 or sig.ndim != 3 or w.shape[1:] != sig.shape[:2]
            or sig.shape[::2] != (case.n_axles, case.n_steps) or w.shape[0] != n_sets):  # fmt: skip
        raise DataError(
            f"load terms: weight {w.shape} must be ({n_sets}, {case.n_axles}, n_terms), signal "
            f"{sig.shape} ({case.n_axles}, n_terms, {case.n_steps})"
        )
    if not 0 < w.shape[2] <= MAX_LOAD_TERMS:
        raise DataError(f"load terms: 1 to {MAX_LOAD_TERMS} per axle, got {w.shape[2]}")
    return w, sig


def _prepare(
    case: MovingLoadCase,
    loads: np.ndarray,
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Check and broadcast the inputs: loads (1 or n_sets, n_axles, n_steps) or LoadTerms
    (checked by `_prepare_terms`), EI, rhoA (n_sets, n_elements), zeta (n_sets,)."""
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
    if isinstance(loads, LoadTerms):
        return loads, EI, rhoA, zeta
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
