"""Free channel gains without a map per set: the residual is affine in the channels' scales.

The inverse map (docs/model.md section 9) is affine in the record: the Newmark integrals, the
contact rows, the contact forces P = W + g - k z, the bridge's response to P (from rest), the
profiles and the grid's interpolation are all linear, the static axle loads W the affine part.
A free gain g_c divides channel c by g_c (section 10), so with s_c = g0_c / g_c (g0_c the
model's gain: s = 1 is the map the model assumes)

    e(theta, s) = e_0(theta) + sum_c (s_c - 1) d_c(theta),

e_0 the residual of the record at the model's gains and d_c that of channel c alone less
that of no record at all (the static loads' share), each an `InverseProblem` built once. At
the grid points that no axle on the bridge touches every term is independent of theta
(`GainResidualMap.fixed_rows`); at the bridge points each costs one bridge solve per set.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vbi_bayes.errors import DataError
from vbi_bayes.identify.fast_bridge import LoadTerms, mismatch_residual
from vbi_bayes.identify.inverse import InverseProblem
from vbi_bayes.identify.parameters import nominal_value

__all__ = ["GainResidualMap", "gains_only"]


def gains_only(problem: InverseProblem) -> bool:
    """True where the free sensor parameters are all channel gains and no vehicle parameter
    is free (the vehicle's part of the map is then one linear map of the record)."""
    names = problem.space.sensor_names
    return (bool(names) and all(n.startswith("gain_") for n in names)
            and not problem.space.vehicle_names)  # fmt: skip


class GainResidualMap:
    """e(theta, s) of a problem whose free sensor parameters are channel gains (`gains_only`):
    the residual at the model's gains and one term per free gain (module docstring)."""

    def __init__(self, problem: InverseProblem):
        if not gains_only(problem):
            raise DataError("GainResidualMap: free channel gains only (no vehicle parameters, "
                            "no speed_scale or delay_body)")  # fmt: skip
        space = problem.space
        self.names = space.sensor_names
        self.nominal = np.array([nominal_value(problem.model, n) for n in self.names])
        dofs = list(problem.vehicle.dof_names)
        self.channels = [dofs.index(n[len("gain_") :]) for n in self.names]
        #: The map at the model's gains (the other parameters free as in `problem`).
        self.base = problem.sensor_problem(dict(zip(self.names, map(float, self.nominal),
                                                    strict=True)))  # fmt: skip
        rec = problem.recorded

        def alone(channels: list[int]) -> InverseProblem:
            acc = np.zeros_like(rec.acceleration)
            acc[:, channels] = rec.acceleration[:, channels]
            m = dataclasses.replace(rec, acceleration=acc)
            return InverseProblem(m, self.base.model, self.base.space.names, **problem._options)

        self._zero = alone([])
        self._parts = [alone([c]) for c in self.channels]
        for p in (self._zero, *self._parts):  # the same grid: the record's positions only
            if not np.array_equal(p.x, self.base.x) or not np.array_equal(
                    p.bridge_points, self.base.bridge_points):  # fmt: skip
                raise DataError("GainResidualMap: the channel maps' grids differ")
        self.bridge_points = self.base.bridge_points
        self.n_grid = self.base.x.size

    @property
    def n_terms(self) -> int:
        """1 + the number of free gains: the rows of `fixed_rows` and `bridge_terms`."""
        return 1 + len(self.names)

    def scales(self, gains: np.ndarray) -> np.ndarray:
        """s_c = g0_c / g_c per set, (n_sets, n_gains), from physical gains (n_sets, n_gains)."""
        return self.nominal[None, :] / np.atleast_2d(gains)

    @staticmethod
    def coefficients(scales: np.ndarray) -> np.ndarray:
        """The terms' coefficients (1, s_c - 1) per set, (n_sets, n_terms)."""
        s = np.atleast_2d(scales)
        return np.hstack([np.ones((s.shape[0], 1)), s - 1.0])

    @property
    def fixed_rows(self) -> np.ndarray:
        """(n_terms, n_grid) e_0 and the d_c at the nominal other parameters: off the bridge
        points they are the same for every theta."""
        if not hasattr(self, "_fixed"):
            theta = self.base.space.nominal()[None, :]
            zero = self._zero.residual(theta)[0]
            rows = [self.base.residual(theta)[0]]
            rows += [p.residual(theta)[0] - zero for p in self._parts]
            self._fixed = np.array(rows)
        return self._fixed

    @property
    def _window_terms(self) -> tuple[np.ndarray, np.ndarray]:
        """e_0 and the d_c's vehicle-only part at the bridge points (n_terms, n_pts), and
        their contact forces over the on-bridge window (n_axles, n_terms, n_window)."""
        if not hasattr(self, "_window"):
            e0, P = [], []
            zero = self._zero._nominal_bridge_inputs[2][0]
            for j, p in enumerate((self.base, *self._parts)):
                e0.append(
                    p._nominal_e0_bridge[0] - (0.0 if j == 0 else self._zero._nominal_e0_bridge[0])
                )
                P.append(p._nominal_bridge_inputs[2][0] - (0.0 if j == 0 else zero))
            self._window = (np.array(e0), np.ascontiguousarray(np.stack(P, axis=1)))
        return self._window

    def bridge_residual(self, theta_rest: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
        """e(theta, s) at the bridge points, (n_sets, n_pts), for the other parameters' sets
        (n_sets, n_rest) and the terms' coefficients (n_sets, n_terms) (`coefficients`): one
        bridge solve per set, the contact forces c @ P of the terms formed in the fast
        solver's kernel (`LoadTerms`); NaN rows for non-physical sets."""
        base = self.base
        phys = base.space.physical(theta_rest)
        e0, P = self._window_terms
        c = np.ascontiguousarray(coefficients, dtype=float)
        weight = np.ascontiguousarray(np.broadcast_to(c[:, None, :], (c.shape[0],) + P.shape[:2]))
        e = mismatch_residual(
            base.load_case, LoadTerms(weight, P), phys.EI, phys.rhoA, phys.damping_ratio,
            base._grid(c @ e0), k_rot=base._k_rot_of(phys),
        )  # fmt: skip
        e[~phys.valid] = np.nan
        return e

    def residual(self, theta_rest: np.ndarray, scales: np.ndarray) -> np.ndarray:
        """The whole residual e(theta, s), (n_sets, n_grid) (for checks: the likelihood uses
        the fixed rows and the bridge terms)."""
        c = self.coefficients(scales)
        e = c @ self.fixed_rows
        e[:, self.bridge_points] = self.bridge_residual(theta_rest, c)
        return e
