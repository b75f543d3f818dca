"""The fast bridge solver's independent reference: full matrices, plain Newmark, set by set.

Slow and plainly right: the fast solver (`fast_bridge`) is tested against it.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from vbi_bayes.identify.moving_load import (
    LoadTerms,
    MovingLoadCase,
    _prepare,
    _prepare_springs,
    valid_parameter_sets,
)
from vbi_bayes.physics.bridge import assemble_matrices, rayleigh_coefficients


def bridge_profiles_reference(
    case: MovingLoadCase,
    loads: np.ndarray,
    EI: np.ndarray,
    rhoA: np.ndarray,
    zeta: np.ndarray,
    k_rot: np.ndarray | None = None,
) -> np.ndarray:
    """Bridge profiles y~_i(t_k) by plain full-matrix Newmark, one set at a time (slow).

    loads: (n_axles, n_steps), (n_sets, n_axles, n_steps) or `LoadTerms`, downward contact
    forces in N; EI, rhoA: (n_sets, n_elements) in N m^2 and kg/m; zeta: (n_sets,); k_rot: the
    support springs (k_rot1, k_rot2) in N m/rad, (2,) or (n_sets, 2), None for simply
    supported. Returns (n_sets, n_axles, n_steps) in m (positive up); NaN for non-physical sets.
    """
    if isinstance(loads, LoadTerms):
        loads = loads.dense()
    loads, EI, rhoA, zeta = _prepare(case, loads, EI, rhoA, zeta)
    n_sets = EI.shape[0]
    springs = _prepare_springs(k_rot, n_sets)
    dt = case.dt
    rows = case.interpolation_rows()
    out = np.full((n_sets, case.n_axles, case.n_steps), np.nan)
    valid = valid_parameter_sets(EI, rhoA, zeta, springs)
    for s in np.flatnonzero(valid):
        K, M = assemble_matrices(EI[s], rhoA[s], case.length, *springs[s])
        with np.errstate(all="ignore"):
            try:
                # Independent of the fast solver's modes: scipy's generalised symmetric eigensolver.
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
