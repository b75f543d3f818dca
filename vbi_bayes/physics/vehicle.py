"""Vehicle models (docs/model.md sections 2 and 3).

Every vehicle is a linear system M z'' + C z' + K z = e f(t) + sum_i b_i (k_i u_i + c_i u_i')
about its static equilibrium, with displacements positive up. Axle i rides on the road through
a contact spring k_i and a damper c_i (the tyre damping c_u of the half and quarter car, 0 by
default; the sprung mass's own damper) attached to DOF
`contact_dof[i]`, whose own k_i and c_i are already on the diagonal of K and C. The downward
force that axle i puts on the road or bridge is

    P_i = W_i + k_i (u_i - z_ci) + c_i (u_i' - z_ci').

A moving force is the degenerate vehicle with no DOF: P = W.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vbi_bayes.config import (
    HalfCarConfig,
    MovingForceConfig,
    QuarterCarConfig,
    SprungMassConfig,
    VehicleConfig,
)

GRAVITY = 9.81  # m/s^2, docs/model.md section 1


@dataclass(frozen=True)
class VehicleModel:
    """Matrices and contact description of a vehicle (all SI).

    dof_names: names of the DOFs (the acceleration channels of a sensor).
    axle_names, axle_offsets: axles front to rear; offset = distance behind the front axle (m).
    contact_dof: per axle, the index of the DOF that rests on the contact spring (-1: none).
    contact_k, contact_c: per axle, contact (tyre) stiffness and damping.
    static_loads: per axle, W_i, the static downward force (N).
    engine_vector: f_v = engine_vector * f(t) is the engine excitation on the DOFs.
    """

    kind: str
    dof_names: tuple[str, ...]
    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    axle_names: tuple[str, ...]
    axle_offsets: np.ndarray
    contact_dof: np.ndarray
    contact_k: np.ndarray
    contact_c: np.ndarray
    static_loads: np.ndarray
    engine_vector: np.ndarray

    @property
    def n_dof(self) -> int:
        return len(self.dof_names)

    @property
    def n_axles(self) -> int:
        return len(self.axle_names)

    @property
    def total_weight(self) -> float:
        return float(self.static_loads.sum())

    @property
    def tyre_time_constants(self) -> np.ndarray:
        """tau_i = c_i / k_i (s) of each axle's tyre filter (docs/model.md section 9), 0 for a
        spring-only tyre (and for an axle without a contact spring)."""
        k = np.asarray(self.contact_k, dtype=float)
        return np.divide(self.contact_c, k, out=np.zeros_like(k), where=k != 0.0)

    def contact_input_matrix(self) -> np.ndarray:
        """B (n_dof, n_axles) with B[contact_dof[i], i] = 1: where the road inputs enter."""
        B = np.zeros((self.n_dof, self.n_axles))
        for i, j in enumerate(self.contact_dof):
            if j >= 0:
                B[j, i] = 1.0
        return B

    def natural_frequencies_hz(self) -> np.ndarray:
        """Undamped natural frequencies on a rigid road (Hz), ascending."""
        if self.n_dof == 0:
            return np.zeros(0)
        lam = np.linalg.eigvals(np.linalg.solve(self.M, self.K))
        return np.sort(np.sqrt(np.abs(lam.real))) / (2.0 * np.pi)


def half_car_matrices(p: HalfCarConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M_v, C_v, K_v of the half-car, rows as in docs/model.md section 2 (row 2: pitch moment)."""
    l = p.d1 + p.d2  # noqa: E741 - the paper's symbol for the wheelbase
    M = np.array(
        [
            [p.d2 * p.m_s / l, p.d1 * p.m_s / l, 0.0, 0.0],
            [p.I_s / l, -p.I_s / l, 0.0, 0.0],
            [0.0, 0.0, p.m_u1, 0.0],
            [0.0, 0.0, 0.0, p.m_u2],
        ]
    )

    def suspension(s1: float, s2: float) -> np.ndarray:
        return np.array(
            [
                [s1, s2, -s1, -s2],
                [p.d1 * s1, -p.d2 * s2, -p.d1 * s1, p.d2 * s2],
                [-s1, 0.0, s1, 0.0],
                [0.0, -s2, 0.0, s2],
            ]
        )

    # The tyre dampers sit on the diagonal like the tyre springs; `+ diag(0, ...)` leaves the
    # undamped tyre's matrix bit for bit as it was.
    C = suspension(p.c_s1, p.c_s2) + np.diag([0.0, 0.0, p.c_u1, p.c_u2])
    K = suspension(p.k_s1, p.k_s2) + np.diag([0.0, 0.0, p.k_u1, p.k_u2])
    return M, C, K


def build_vehicle(config: VehicleConfig) -> VehicleModel:
    """The `VehicleModel` of a vehicle section of a model file."""
    g = GRAVITY
    if isinstance(config, HalfCarConfig):
        M, C, K = half_car_matrices(config)
        l = config.d1 + config.d2  # noqa: E741
        return VehicleModel(
            kind="half_car",
            dof_names=("z_s1", "z_s2", "z_u1", "z_u2"),
            M=M,
            C=C,
            K=K,
            axle_names=("front", "rear"),
            axle_offsets=np.array([0.0, l]),
            contact_dof=np.array([2, 3]),
            contact_k=np.array([config.k_u1, config.k_u2]),
            contact_c=np.array([config.c_u1, config.c_u2], dtype=float),
            static_loads=np.array(
                [
                    (config.m_u1 + config.m_s * config.d2 / l) * g,
                    (config.m_u2 + config.m_s * config.d1 / l) * g,
                ]
            ),
            engine_vector=np.array([1.0, config.d3, 0.0, 0.0]),
        )
    if isinstance(config, QuarterCarConfig):
        ks, cs, cu = config.k_s, config.c_s, config.c_u
        return VehicleModel(
            kind="quarter_car",
            dof_names=("z_s", "z_u"),
            M=np.diag([config.m_s, config.m_u]),
            C=np.array([[cs, -cs], [-cs, cs + cu]]),
            K=np.array([[ks, -ks], [-ks, ks + config.k_u]]),
            axle_names=("front",),
            axle_offsets=np.zeros(1),
            contact_dof=np.array([1]),
            contact_k=np.array([config.k_u]),
            contact_c=np.array([config.c_u], dtype=float),
            static_loads=np.array([(config.m_s + config.m_u) * g]),
            engine_vector=np.array([1.0, 0.0]),
        )
    if isinstance(config, SprungMassConfig):
        return VehicleModel(
            kind="sprung_mass",
            dof_names=("z",),
            M=np.array([[config.m]]),
            C=np.array([[config.c]]),
            K=np.array([[config.k]]),
            axle_names=("front",),
            axle_offsets=np.zeros(1),
            contact_dof=np.array([0]),
            contact_k=np.array([config.k]),
            contact_c=np.array([config.c]),
            static_loads=np.array([config.m * g]),
            engine_vector=np.array([1.0]),
        )
    if isinstance(config, MovingForceConfig):
        return VehicleModel(
            kind="moving_force",
            dof_names=(),
            M=np.zeros((0, 0)),
            C=np.zeros((0, 0)),
            K=np.zeros((0, 0)),
            axle_names=("front",),
            axle_offsets=np.zeros(1),
            contact_dof=np.array([-1]),
            contact_k=np.zeros(1),
            contact_c=np.zeros(1),
            static_loads=np.array([config.P]),
            engine_vector=np.zeros(0),
        )
    raise TypeError(f"unsupported vehicle config {type(config).__name__}")


def engine_force(time: np.ndarray, amplitude: float, frequency: float, phase: float = 0.0):
    """Harmonic engine excitation f(t) = A sin(2 pi f t + phase), N (acts upward on the body)."""
    return amplitude * np.sin(2.0 * np.pi * frequency * np.asarray(time) + phase)
