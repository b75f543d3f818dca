"""The vehicle's part of the inverse map for a batch of vehicles, without one model per set.

The inverse map needs, per vehicle, the contact rows [M | C | K] of each axle's DOF, the tyre
stiffness k_i and the static axle load W_i. Every one of them is linear in each vehicle
parameter that may be free (masses, dampings, stiffnesses; the axle geometry is fixed), so a
batch follows from the nominal vehicle and one derivative per free parameter
(`VehicleRows`), checked for linearity when it is built. `road_difference` forms
e0 = u_1 - u_2 on the grid from those rows in compiled code, summing the squares off the
bridge as it goes, so that no (n_sets, n_grid) temporaries are made.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numba import njit

from vbi_bayes.physics.vehicle import VehicleModel

#: Relative deviation from linearity above which a vehicle parameter is refused by the batch
#: path (every parameter of the vehicle models in `physics.vehicle` is linear).
LINEARITY_TOLERANCE = 1e-12


def contact_rows(vehicle: VehicleModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(coef (n_axles, 3 n_dof) = rows [M | C | K] of the contact DOFs, k (n_axles,), W)."""
    rows = np.asarray(vehicle.contact_dof)
    coef = np.hstack([vehicle.M[rows], vehicle.C[rows], vehicle.K[rows]])
    return coef, np.asarray(vehicle.contact_k, float), np.asarray(vehicle.static_loads, float)


class VehicleRows:
    """Contact rows, tyre stiffnesses and static loads of a batch of vehicles, by linearity.

    build(values) is the VehicleModel of the model's vehicle with some keys replaced;
    nominal: the nominal value of each free vehicle key; rows: what is taken from each
    vehicle (a tuple of arrays linear in the free values; default `contact_rows`).
    """

    def __init__(
        self,
        build: Callable[[dict[str, float]], VehicleModel],
        nominal: dict[str, float],
        rows: Callable[[VehicleModel], tuple[np.ndarray, ...]] = contact_rows,
    ):
        self.names: Sequence[str] = tuple(nominal)
        self.nominal = {k: float(v) for k, v in nominal.items()}
        self.base = rows(build({}))
        self.slopes = {}
        for name, p0 in self.nominal.items():
            step = p0 if p0 != 0.0 else 1.0
            one = rows(build({name: p0 + step}))
            half = rows(build({name: p0 + 0.5 * step}))
            slope = tuple((a - b) / step for a, b in zip(one, self.base, strict=True))
            for s, h, b in zip(slope, half, self.base, strict=True):
                scale = max(float(np.max(np.abs(b))), float(np.max(np.abs(h))), 1e-300)
                if np.max(np.abs(b + 0.5 * step * s - h)) > LINEARITY_TOLERANCE * scale:
                    raise ValueError(f"vehicle parameter {name} does not enter linearly")
            self.slopes[name] = slope

    def __call__(self, values: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
        """The rows for physical values (n each): with `contact_rows`, (coef (n, n_axles,
        3 n_dof), k (n, n_axles), W (n, n_axles))."""
        n = len(next(iter(values.values())))
        out = [np.broadcast_to(b, (n,) + b.shape).copy() for b in self.base]
        for name, v in values.items():
            dv = np.asarray(v, dtype=float) - self.nominal[name]
            for o, s in zip(out, self.slopes[name], strict=True):
                o += dv.reshape((n,) + (1,) * s.ndim) * s
        return tuple(out)


@njit(cache=True, nogil=True)
def _road_difference(c, basis, off_weight, keep, e0_out, off_out):
    """e0 = c^T basis^T per set; off_out = sum of off_weight e0^2; e0_out = e0 at `keep`.

    c (n_terms, n_sets) and basis (n_grid, n_terms): the sets are the innermost axis, so the
    loops over them vectorise and every basis value is read once.
    """
    n_terms, n_sets = c.shape
    n_grid = basis.shape[0]
    acc = np.empty(n_sets)
    q = np.zeros(n_sets)
    j = 0
    for g in range(n_grid):
        b = basis[g, 0]
        for s in range(n_sets):
            acc[s] = c[0, s] * b
        for t in range(1, n_terms):
            b = basis[g, t]
            for s in range(n_sets):
                acc[s] += c[t, s] * b
        w = off_weight[g]
        for s in range(n_sets):
            q[s] += w * (acc[s] * acc[s])
        if j < keep.size and keep[j] == g:
            for s in range(n_sets):
                e0_out[s, j] = acc[s]
            j += 1
    for s in range(n_sets):
        off_out[s] = q[s]


def road_difference(
    c: np.ndarray, basis: np.ndarray, bridge: np.ndarray, full: bool
) -> tuple[np.ndarray, np.ndarray]:
    """e0 = c @ basis.T per set, (n_v, n_grid if full else bridge.sum()), and its sum of
    squares off the bridge (n_v,). c (n_v, n_terms), basis (n_grid, n_terms), bridge (n_grid,)
    bool."""
    keep = np.arange(bridge.size) if full else np.flatnonzero(bridge)
    e0 = np.empty((c.shape[0], keep.size))
    off = np.empty(c.shape[0])
    off_weight = np.where(bridge, 0.0, 1.0)
    _road_difference(np.ascontiguousarray(c.T), np.ascontiguousarray(basis), off_weight, keep,
                     e0, off)  # fmt: skip
    return e0, off
