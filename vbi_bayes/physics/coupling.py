"""Vehicle-bridge interaction in time (docs/model.md sections 3, 5, 6).

State: vehicle DOFs z (n_v) and bridge free DOFs y (n_b). Axle i at x_i(t) has the shape row
N_i = N(x_i(t)) (zero off the bridge), its input profile u_i = r_i + N_i^T y and its rate
u_i' = v R'(x_i) + N_i^T y' + v N_i,x^T y. The contact force (downward on the bridge) is
P_i = W_i + k_i (u_i - z_ci) + c_i (u_i' - z_ci'), and the bridge load is F = -sum_i N_i P_i.

Two ways to advance one Newmark step, which agree at convergence:
- monolithic: the coupled system with its time-dependent coupling blocks evaluated at step k,
  solved at once;
- iterative (the paper): vehicle and bridge solved in turn, exchanging y~ and P, until the
  contact forces change by less than `tolerance` x the vehicle weight.
Both are compiled with numba; the loops are plain per-step code on small matrices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from vbi_bayes.errors import ConvergenceError


@dataclass(frozen=True)
class AxleInputs:
    """Everything about the axles that does not depend on the response, per time step.

    N, Nx: (n_steps, n_axles, n_b) shape rows and their x-derivatives on the free DOFs.
    road, road_rate: (n_steps, n_axles) r_i(t) and v R'(x_i(t)).
    engine: (n_steps, n_v) engine load on the vehicle DOFs.
    """

    N: np.ndarray
    Nx: np.ndarray
    road: np.ndarray
    road_rate: np.ndarray
    engine: np.ndarray


@dataclass(frozen=True)
class CoupledResponse:
    """Time histories of the coupled system (rows = time steps)."""

    z: np.ndarray
    z_dot: np.ndarray
    z_ddot: np.ndarray
    y: np.ndarray
    y_dot: np.ndarray
    y_ddot: np.ndarray
    contact_force: np.ndarray
    iterations: np.ndarray  # coupling iterations per step (1 for monolithic)


@njit(cache=True)
def _contact_forces(z, zd, y, yd, Nk, Nxk, rk, rdk, speed, cdof, kc, cc, W):
    n_axles = W.size
    P = np.empty(n_axles)
    for i in range(n_axles):
        u = rk[i] + Nk[i] @ y
        ud = rdk[i] + Nk[i] @ yd + speed * (Nxk[i] @ y)
        j = cdof[i]
        zj = z[j] if j >= 0 else 0.0
        zdj = zd[j] if j >= 0 else 0.0
        P[i] = W[i] + kc[i] * (u - zj) + cc[i] * (ud - zdj)
    return P


@njit(cache=True)
def _monolithic(Mv, Cv, Kv, Mb, Cb, Kb, cdof, kc, cc, W, N, Nx, road, rrate, engine, speed, dt):
    n_steps, n_axles, nb = N.shape
    nv = Mv.shape[0]
    n = nv + nb
    M = np.zeros((n, n))
    C0 = np.zeros((n, n))
    K0 = np.zeros((n, n))
    M[:nv, :nv] = Mv
    C0[:nv, :nv] = Cv
    K0[:nv, :nv] = Kv
    M[nv:, nv:] = Mb
    C0[nv:, nv:] = Cb
    K0[nv:, nv:] = Kb
    s = np.zeros((n_steps, n))
    v = np.zeros((n_steps, n))
    a = np.zeros((n_steps, n))
    P = np.zeros((n_steps, n_axles))
    C = np.empty((n, n))
    K = np.empty((n, n))
    Q = np.empty(n)
    for k in range(n_steps):
        C[:, :] = C0
        K[:, :] = K0
        Q[:] = 0.0
        Q[:nv] = engine[k]
        for i in range(n_axles):
            Ni = N[k, i]
            Nxi = Nx[k, i]
            j = cdof[i]
            road_force = kc[i] * road[k, i] + cc[i] * rrate[k, i]
            if j >= 0:
                Q[j] += road_force
            Q[nv:] -= Ni * (W[i] + road_force)
            for p in range(nb):
                if Ni[p] == 0.0 and Nxi[p] == 0.0:
                    continue
                for q in range(nb):
                    C[nv + p, nv + q] += cc[i] * Ni[p] * Ni[q]
                    K[nv + p, nv + q] += kc[i] * Ni[p] * Ni[q] + cc[i] * speed[k] * Ni[p] * Nxi[q]
                if j >= 0:
                    C[nv + p, j] -= cc[i] * Ni[p]
                    K[nv + p, j] -= kc[i] * Ni[p]
                    C[j, nv + p] -= cc[i] * Ni[p]
                    K[j, nv + p] -= kc[i] * Ni[p] + cc[i] * speed[k] * Nxi[p]
        if k == 0:
            a[0] = np.linalg.solve(M, Q)
        else:
            rhs = (
                Q
                - C @ (v[k - 1] + 0.5 * dt * a[k - 1])
                - K @ (s[k - 1] + dt * v[k - 1] + 0.25 * dt * dt * a[k - 1])
            )
            a[k] = np.linalg.solve(M + 0.5 * dt * C + 0.25 * dt * dt * K, rhs)
            v[k] = v[k - 1] + 0.5 * dt * (a[k - 1] + a[k])
            s[k] = s[k - 1] + dt * v[k - 1] + 0.25 * dt * dt * (a[k - 1] + a[k])
        P[k] = _contact_forces(
            s[k, :nv], v[k, :nv], s[k, nv:], v[k, nv:], N[k], Nx[k], road[k], rrate[k],
            speed[k], cdof, kc, cc, W,
        )  # fmt: skip
    return s, v, a, P


@njit(cache=True)
def _newmark_step(Ainv, C, K, Q, s, v, a, dt):
    """One Newmark step for constant matrices with a pre-inverted A; returns (s, v, a)."""
    a_new = Ainv @ (Q - C @ (v + 0.5 * dt * a) - K @ (s + dt * v + 0.25 * dt * dt * a))
    v_new = v + 0.5 * dt * (a + a_new)
    s_new = s + dt * v + 0.25 * dt * dt * (a + a_new)
    return s_new, v_new, a_new


@njit(cache=True)
def _iterative(
    Mv, Cv, Kv, Mb, Cb, Kb, cdof, kc, cc, W, N, Nx, road, rrate, engine, speed, dt, tol, max_it
):
    n_steps, n_axles, nb = N.shape
    nv = Mv.shape[0]
    z = np.zeros((n_steps, nv))
    zd = np.zeros((n_steps, nv))
    zdd = np.zeros((n_steps, nv))
    y = np.zeros((n_steps, nb))
    yd = np.zeros((n_steps, nb))
    ydd = np.zeros((n_steps, nb))
    P = np.zeros((n_steps, n_axles))
    iters = np.zeros(n_steps, dtype=np.int64)
    Av_inv = np.zeros((nv, nv))
    if nv > 0:
        Av_inv = np.ascontiguousarray(np.linalg.inv(Mv + 0.5 * dt * Cv + 0.25 * dt * dt * Kv))
    Ab_inv = np.ascontiguousarray(np.linalg.inv(Mb + 0.5 * dt * Cb + 0.25 * dt * dt * Kb))
    weight = W.sum()
    Qv = np.empty(nv)
    Fb = np.empty(nb)
    for k in range(n_steps):
        # Start from the bridge state extrapolated at constant acceleration.
        if k == 0:
            yk = np.zeros(nb)
            ydk = np.zeros(nb)
        else:
            yk = y[k - 1] + dt * yd[k - 1] + 0.5 * dt * dt * ydd[k - 1]
            ydk = yd[k - 1] + dt * ydd[k - 1]
        P_old = np.full(n_axles, np.inf)
        converged = False
        n_it = 0
        for _ in range(max_it):
            n_it += 1
            Qv[:] = engine[k]
            for i in range(n_axles):
                j = cdof[i]
                if j >= 0:
                    u = road[k, i] + N[k, i] @ yk
                    ud = rrate[k, i] + N[k, i] @ ydk + speed[k] * (Nx[k, i] @ yk)
                    Qv[j] += kc[i] * u + cc[i] * ud
            if k == 0:
                if nv > 0:
                    zdd[0] = np.linalg.solve(Mv, Qv)
                zk, zdk, zddk = z[0], zd[0], zdd[0]
            else:
                zk, zdk, zddk = _newmark_step(
                    Av_inv, Cv, Kv, Qv, z[k - 1], zd[k - 1], zdd[k - 1], dt
                )
            Pk = _contact_forces(
                zk, zdk, yk, ydk, N[k], Nx[k], road[k], rrate[k], speed[k], cdof, kc, cc, W
            )
            Fb[:] = 0.0
            for i in range(n_axles):
                Fb -= N[k, i] * Pk[i]
            if k == 0:
                yddk = np.linalg.solve(Mb, Fb)
                yk_new, ydk_new = y[0], yd[0]
            else:
                yk_new, ydk_new, yddk = _newmark_step(
                    Ab_inv, Cb, Kb, Fb, y[k - 1], yd[k - 1], ydd[k - 1], dt
                )
            change = np.max(np.abs(Pk - P_old))
            yk, ydk = yk_new, ydk_new
            P_old = Pk
            if change <= tol * weight:
                converged = True
                break
        if not converged:
            return z, zd, zdd, y, yd, ydd, P, iters, k
        z[k], zd[k], zdd[k] = zk, zdk, zddk
        y[k], yd[k], ydd[k] = yk, ydk, yddk
        # The contact force of the final bridge state, as the monolithic solver reports it.
        P[k] = _contact_forces(
            zk, zdk, yk, ydk, N[k], Nx[k], road[k], rrate[k], speed[k], cdof, kc, cc, W
        )
        iters[k] = n_it
    return z, zd, zdd, y, yd, ydd, P, iters, -1


def solve_coupled(
    vehicle,
    bridge,
    axles: AxleInputs,
    speed: float | np.ndarray,
    dt: float,
    coupling: str = "monolithic",
    tolerance: float = 1e-10,
    max_iterations: int = 50,
) -> CoupledResponse:
    """Integrate the coupled vehicle-bridge system over the time grid of `axles`.

    vehicle: a `VehicleModel`; bridge: a `Bridge` (matrices on its free DOFs).
    """
    common = (
        np.ascontiguousarray(vehicle.M, dtype=float),
        np.ascontiguousarray(vehicle.C, dtype=float),
        np.ascontiguousarray(vehicle.K, dtype=float),
        np.ascontiguousarray(bridge.M),
        np.ascontiguousarray(bridge.C),
        np.ascontiguousarray(bridge.K),
        np.asarray(vehicle.contact_dof, dtype=np.int64),
        np.asarray(vehicle.contact_k, dtype=float),
        np.asarray(vehicle.contact_c, dtype=float),
        np.asarray(vehicle.static_loads, dtype=float),
        np.ascontiguousarray(axles.N),
        np.ascontiguousarray(axles.Nx),
        np.ascontiguousarray(axles.road),
        np.ascontiguousarray(axles.road_rate),
        np.ascontiguousarray(axles.engine, dtype=float).reshape(axles.N.shape[0], vehicle.n_dof),
        np.ascontiguousarray(np.broadcast_to(np.asarray(speed, dtype=float), axles.N.shape[:1])),
        float(dt),
    )
    nv = vehicle.n_dof
    if coupling == "monolithic":
        s, v, a, P = _monolithic(*common)
        iters = np.ones(s.shape[0], dtype=np.int64)
        parts = (s[:, :nv], v[:, :nv], a[:, :nv], s[:, nv:], v[:, nv:], a[:, nv:])
    elif coupling == "iterative":
        *parts, P, iters, failed = _iterative(*common, float(tolerance), int(max_iterations))
        if failed >= 0:
            raise ConvergenceError(
                f"coupling iteration did not converge at step {failed} (t = {failed * dt:.4g} s) "
                f"within {max_iterations} iterations to tolerance {tolerance:g}; raise "
                '[scenario] max_iterations or tolerance, or use coupling = "monolithic"'
            )
    else:
        raise ValueError(f"unknown coupling {coupling!r}")
    z, zd, zdd, y, yd, ydd = parts
    return CoupledResponse(z, zd, zdd, y, yd, ydd, P, iters)
