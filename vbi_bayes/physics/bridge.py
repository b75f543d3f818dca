"""Euler-Bernoulli bridge with Hermite finite elements (docs/model.md section 4).

Two DOFs per node, deflection w (positive up) and rotation theta = dw/dx. The supports hold
the deflection at x = 0 and x = L (those two DOFs are removed, so every matrix here is on the
*free* DOFs); rotational springs k_rot1, k_rot2 there (default 0: simply supported) act on the
rotation DOFs of nodes 0 and n_elements, which stay free. Every assembly function takes a
leading batch axis of parameter sets, because the inverse problem evaluates many (EI, rhoA) at
once.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from vbi_bayes.config import BridgeConfig

# Hermite element matrices in units of EI/h^3 and rhoA h/420, written for h = 1; the powers of
# h are applied by `_element_scaling`.
_KE_UNIT = np.array(
    [
        [12.0, 6.0, -12.0, 6.0],
        [6.0, 4.0, -6.0, 2.0],
        [-12.0, -6.0, 12.0, -6.0],
        [6.0, 2.0, -6.0, 4.0],
    ]
)
_ME_UNIT = np.array(
    [
        [156.0, 22.0, 54.0, -13.0],
        [22.0, 4.0, 13.0, -3.0],
        [54.0, 13.0, 156.0, -22.0],
        [-13.0, -3.0, -22.0, 4.0],
    ]
)


def _element_scaling(h: float) -> np.ndarray:
    """Powers of h for the [w, theta, w, theta] DOF pattern: entry (i, j) is h^(p_i + p_j)."""
    p = np.array([0.0, 1.0, 0.0, 1.0])
    return h ** (p[:, None] + p[None, :])


def free_dofs(n_elements: int) -> np.ndarray:
    """Indices of the free DOFs of the beam (w at both supports removed)."""
    n_full = 2 * (n_elements + 1)
    return np.setdiff1d(np.arange(n_full), [0, 2 * n_elements])


def spring_dofs(n_elements: int) -> tuple[int, int]:
    """Free-DOF indices of the support rotations theta(0) and theta(L), where k_rot1 and
    k_rot2 act: the first and the last free DOF."""
    return 0, 2 * n_elements - 1


def assemble_matrices(
    EI: np.ndarray,
    rhoA: np.ndarray,
    length: float,
    k_rot1: np.ndarray | float = 0.0,
    k_rot2: np.ndarray | float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness and mass matrices on the free DOFs.

    EI, rhoA: (..., n_elements) per-element values (N m^2, kg/m); k_rot1, k_rot2: rotational
    springs at x = 0 and x = L (N m/rad), scalars or arrays of the batch shape (...), added to
    K on the support rotations (`spring_dofs`). Returns K, M of shape (..., n_free, n_free)
    with n_free = 2 n_elements.
    """
    EI = np.asarray(EI, dtype=float)
    rhoA = np.asarray(rhoA, dtype=float)
    EI, rhoA = np.broadcast_arrays(EI, rhoA)
    n_e = EI.shape[-1]
    h = length / n_e
    scale = _element_scaling(h)
    ke = (EI / h**3)[..., None, None] * (_KE_UNIT * scale)
    me = (rhoA * h / 420.0)[..., None, None] * (_ME_UNIT * scale)
    n_full = 2 * (n_e + 1)
    batch = EI.shape[:-1]
    K = np.zeros(batch + (n_full, n_full))
    M = np.zeros(batch + (n_full, n_full))
    for e in range(n_e):
        sl = slice(2 * e, 2 * e + 4)
        K[..., sl, sl] += ke[..., e, :, :]
        M[..., sl, sl] += me[..., e, :, :]
    free = free_dofs(n_e)
    K, M = K[..., free[:, None], free], M[..., free[:, None], free]
    for dof, k in zip(spring_dofs(n_e), (k_rot1, k_rot2), strict=True):
        k = np.asarray(k, dtype=float)
        if np.any(k != 0.0):  # 0: simply supported, K untouched
            K[..., dof, dof] += k
    return K, M


def modal_analysis(
    K: np.ndarray, M: np.ndarray, factor: str = "mass"
) -> tuple[np.ndarray, np.ndarray]:
    """Undamped modes of K phi = omega^2 M phi, batched.

    Returns omega (..., n) in rad/s, ascending, and Phi (..., n, n) with mass-normalised columns
    (Phi^T M Phi = I), each column's sign fixed so that its largest deflection is positive.

    factor "mass": eigenvalues of L^-1 K L^-T with M = L L^T. factor "stiffness": eigenvalues
    mu = 1 / omega^2 of L^-1 M L^-T with K = L L^T (K must be positive definite). The latter is
    for a K with a few very stiff entries (rotational springs k_rot at the supports): through
    M's factor the spring's rank-one term spreads over the whole matrix and the low modes lose
    eps k_rot / (their stiffness) of relative accuracy (omega_1 is wrong by 4e-4 at
    k_rot L / EI = 1e10 on 40 elements), whereas in K^-1 the spring only bounds a term.
    """
    if factor == "stiffness":
        L = np.linalg.cholesky(K)
        Linv = np.linalg.inv(L)
        B = Linv @ M @ np.swapaxes(Linv, -1, -2)
        mu, U = np.linalg.eigh(0.5 * (B + np.swapaxes(B, -1, -2)))
        mu, U = mu[..., ::-1], U[..., ::-1]  # omega ascending
        lam = 1.0 / mu
        Phi = np.swapaxes(Linv, -1, -2) @ U
        # Mass-normalise directly (the stiff modes' mu is too small to divide by accurately).
        Phi = Phi / np.sqrt(np.einsum("...ij,...ik,...kj->...j", Phi, M, Phi))[..., None, :]
    elif factor == "mass":
        L = np.linalg.cholesky(M)
        Linv = np.linalg.inv(L)
        A = Linv @ K @ np.swapaxes(Linv, -1, -2)
        A = 0.5 * (A + np.swapaxes(A, -1, -2))
        lam, V = np.linalg.eigh(A)
        Phi = np.swapaxes(Linv, -1, -2) @ V
    else:
        raise ValueError(f"factor must be 'mass' or 'stiffness', got {factor!r}")
    # A deterministic sign makes mode shapes comparable between parameter sets.
    idx = np.argmax(np.abs(Phi), axis=-2, keepdims=True)
    sign = np.sign(np.take_along_axis(Phi, idx, axis=-2))
    sign[sign == 0] = 1.0
    return np.sqrt(np.clip(lam, 0.0, None)), Phi * sign


def rayleigh_coefficients(
    omega1: np.ndarray, omega2: np.ndarray, zeta: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """Rayleigh damping C = a M + b K with damping ratio zeta on the modes omega1, omega2."""
    a = 2.0 * zeta * omega1 * omega2 / (omega1 + omega2)
    b = 2.0 * zeta / (omega1 + omega2)
    return a, b


def modal_damping_ratios(omega: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Damping ratio of every mode under Rayleigh damping: zeta_n = a/(2 w_n) + b w_n / 2."""
    a = np.asarray(a)[..., None]
    b = np.asarray(b)[..., None]
    return a / (2.0 * omega) + b * omega / 2.0


def hermite_shape_functions(a: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Hermite shape functions N_1..N_4 and their x-derivatives at local coordinate a = xi/h.

    Returns two arrays of shape a.shape + (4,).
    """
    a = np.asarray(a, dtype=float)
    a2 = a * a
    a3 = a2 * a
    N = np.stack([1 - 3 * a2 + 2 * a3, h * (a - 2 * a2 + a3), 3 * a2 - 2 * a3, h * (a3 - a2)], -1)
    dN = np.stack(
        [(6 * a2 - 6 * a) / h, 1 - 4 * a + 3 * a2, (6 * a - 6 * a2) / h, 3 * a2 - 2 * a], -1
    )
    return N, dN


@dataclass(frozen=True)
class ShapeEvaluation:
    """Shape functions of the beam at a set of positions.

    element: (n,) element index (-1 where the position is off the bridge); values, slopes:
    (n, 4) N and dN/dx of that element's four DOFs [w_e, theta_e, w_e+1, theta_e+1] (zero off
    the bridge); free_index: (n, 4) those DOFs' positions in the free-DOF vector (-1 for a
    constrained DOF, whose entry must be dropped).
    """

    element: np.ndarray
    values: np.ndarray
    slopes: np.ndarray
    free_index: np.ndarray

    @property
    def on_bridge(self) -> np.ndarray:
        return self.element >= 0

    def dense(self, n_free: int, derivative: bool = False) -> np.ndarray:
        """The interpolation rows as a dense (n, n_free) matrix on the free DOFs."""
        src = self.slopes if derivative else self.values
        out = np.zeros((self.element.size, n_free + 1))
        rows = np.repeat(np.arange(self.element.size), 4)
        # Column n_free collects the constrained DOFs and is dropped.
        cols = np.where(self.free_index < 0, n_free, self.free_index).ravel()
        np.add.at(out, (rows, cols), src.ravel())
        return out[:, :n_free]


def evaluate_shapes(x: np.ndarray, length: float, n_elements: int) -> ShapeEvaluation:
    """Hermite shape functions at positions x (m); positions outside [0, L] get zeros."""
    x = np.asarray(x, dtype=float).ravel()
    h = length / n_elements
    inside = (x >= 0.0) & (x <= length)
    e = np.clip(np.floor(x / h).astype(int), 0, n_elements - 1)
    a = np.where(inside, (x - e * h) / h, 0.0)
    N, dN = hermite_shape_functions(a, h)
    N[~inside] = 0.0
    dN[~inside] = 0.0
    full_to_free = np.full(2 * (n_elements + 1), -1)
    full_to_free[free_dofs(n_elements)] = np.arange(2 * n_elements)
    full = 2 * e[:, None] + np.arange(4)[None, :]
    return ShapeEvaluation(
        element=np.where(inside, e, -1), values=N, slopes=dN, free_index=full_to_free[full]
    )


class Bridge:
    """A Hermite-element beam on two supports (rotational springs k_rot1, k_rot2; 0: simply
    supported) built from a `BridgeConfig`."""

    def __init__(self, config: BridgeConfig):
        self.config = config
        self.length = float(config.length)
        self.n_elements = int(config.n_elements)
        self.EI = np.asarray(config.EI, dtype=float)
        self.rhoA = np.asarray(config.rhoA, dtype=float)
        self.damping_ratio = float(config.damping_ratio)
        self.k_rot1 = float(config.k_rot1)
        self.k_rot2 = float(config.k_rot2)

    @property
    def element_length(self) -> float:
        return self.length / self.n_elements

    @property
    def n_dof(self) -> int:
        """Number of free DOFs."""
        return 2 * self.n_elements

    @cached_property
    def _KM(self) -> tuple[np.ndarray, np.ndarray]:
        return assemble_matrices(self.EI, self.rhoA, self.length, self.k_rot1, self.k_rot2)

    @property
    def K(self) -> np.ndarray:
        return self._KM[0]

    @property
    def M(self) -> np.ndarray:
        return self._KM[1]

    @cached_property
    def _modes(self) -> tuple[np.ndarray, np.ndarray]:
        # With springs, factor K (see `modal_analysis`); without, the modes as they always were.
        springs = self.k_rot1 != 0.0 or self.k_rot2 != 0.0
        return modal_analysis(self.K, self.M, "stiffness" if springs else "mass")

    @property
    def omega(self) -> np.ndarray:
        """Natural circular frequencies (rad/s), ascending."""
        return self._modes[0]

    @property
    def frequencies_hz(self) -> np.ndarray:
        return self.omega / (2.0 * np.pi)

    @property
    def mode_shapes(self) -> np.ndarray:
        """Mass-normalised mode shapes on the free DOFs, one column per mode."""
        return self._modes[1]

    @cached_property
    def rayleigh(self) -> tuple[float, float]:
        """Rayleigh coefficients (a, b) for the damping ratio on modes 1 and 2."""
        w = self.omega
        w2 = w[1] if w.size > 1 else w[0]
        a, b = rayleigh_coefficients(w[0], w2, self.damping_ratio)
        return float(a), float(b)

    @property
    def C(self) -> np.ndarray:
        a, b = self.rayleigh
        return a * self.M + b * self.K

    def shapes(self, x: np.ndarray) -> ShapeEvaluation:
        return evaluate_shapes(x, self.length, self.n_elements)

    def interpolation_matrix(self, x: np.ndarray, derivative: bool = False) -> np.ndarray:
        """(len(x), n_dof): row j maps the free DOF vector to w(x_j) (or dw/dx)."""
        return self.shapes(x).dense(self.n_dof, derivative)

    def deflection(self, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Deflection at positions x for DOF histories y (..., n_dof) -> (..., len(x))."""
        return np.asarray(y) @ self.interpolation_matrix(x).T

    def mode_shape(self, x: np.ndarray, mode: int) -> np.ndarray:
        """Mode `mode` (0-based) evaluated at positions x."""
        return self.interpolation_matrix(x) @ self.mode_shapes[:, mode]
