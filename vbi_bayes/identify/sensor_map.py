"""Free channel gains and delay_body without a map per set: the residual is affine in them.

The inverse map (docs/model.md section 9) is affine in the record: the Newmark integrals, the
contact rows, the contact forces P = W + g - k z, the bridge's response to P (from rest), the
profiles and the grid's interpolation are all linear, the static axle loads W the affine part.
So is the correction of section 10 for a gain or the body channels' delay:

- a free gain g_c divides channel c by g_c: with s_c = g0_c / g_c (g0_c the model's gain, s = 1
  the map the model assumes), e(theta, s) = e_0(theta) + sum_c (s_c - 1) d_c(theta), e_0 the
  residual of the record at the model's gains and d_c that of channel c alone less that of no
  record at all (the static loads' share);
- delay_body reads the body channels sum_t w_t a(k + first + t) (`inverse.delay_taps`: one
  tap for whole samples, six Lagrange taps otherwise): e(theta, delay) = e_u(theta) + sum_t w_t
  D_{first + t}(theta), e_u the record without its body channels and D_m that of the body
  channels alone m whole samples later (less no record), one term per m the range can reach.

Each term is an `InverseProblem` built once (`AffineSensorMap`): at the grid points that no
axle on the bridge touches the terms do not depend on theta (`fixed_rows`); at the bridge
points a set's combination costs one bridge solve (its contact forces c @ P formed in the fast
solver's kernel, `LoadTerms`).
"""

from __future__ import annotations

import copy
import dataclasses
import types
from functools import cached_property

import numpy as np

from vbi_bayes.errors import DataError
from vbi_bayes.identify.fast_bridge import LoadTerms, mismatch_residual
from vbi_bayes.identify.inverse import (
    DELAY_TAPS,
    InverseProblem,
    lagrange_weights,
    lagrange_weights_batch,
    sensor_corrected,
)
from vbi_bayes.identify.parameters import OWN_UNIT_RANGES, nominal_value
from vbi_bayes.physics.sensor_errors import body_channels

__all__ = [
    "AffineSensorMap",
    "DelayResidualMap",
    "GainResidualMap",
    "SensorObjective",
    "affine_sensor_map",
    "delay_only",
    "gains_only",
    "sensor_objective",
]


def gains_only(problem: InverseProblem) -> bool:
    """True where the free sensor parameters are all channel gains and no vehicle parameter
    is free (the vehicle's part of the map is then one linear map of the record)."""
    names = problem.space.sensor_names
    return (bool(names) and all(n.startswith("gain_") for n in names)
            and not problem.space.vehicle_names)  # fmt: skip


def delay_only(problem: InverseProblem) -> bool:
    """True where delay_body is the only free sensor parameter and no vehicle parameter is."""
    return problem.space.sensor_names == ("delay_body",) and not problem.space.vehicle_names


class AffineSensorMap:
    """e = sum_t c_t e_t(theta) over term problems on one grid: the first with the static
    loads, the others linear (their residual less that of no record)."""

    def __init__(self, problem: InverseProblem, model, first: np.ndarray, linear: list):
        """first, linear: the records (n_steps, n_dof) of the terms, read under `model`."""
        rec = problem.recorded
        rest = [n for n in problem.space.names if n not in problem.space.sensor_names]

        def term(acc: np.ndarray) -> InverseProblem:
            m = dataclasses.replace(rec, acceleration=acc)
            return InverseProblem(m, model, rest, **problem._options)

        self.problem = problem
        self._first = term(first)
        self._zero = term(np.zeros_like(rec.acceleration))
        self._linear = [term(a) for a in linear]
        for p in (self._zero, *self._linear):  # the same grid: the record's positions only
            if not (np.array_equal(p.x, self._first.x)
                    and np.array_equal(p.bridge_points, self._first.bridge_points)):  # fmt: skip
                raise DataError(f"{type(self).__name__}: the terms' grids differ")
        self.bridge_points = self._first.bridge_points
        self.n_grid = self._first.x.size

    @property
    def n_terms(self) -> int:
        return 1 + len(self._linear)

    @cached_property
    def fixed_rows(self) -> np.ndarray:
        """(n_terms, n_grid) the terms at the nominal other parameters: off the bridge points
        they are the same for every theta."""
        theta = self._first.space.nominal()[None, :]
        zero = self._zero.residual(theta)[0]
        rows = [self._first.residual(theta)[0]]
        return np.array(rows + [p.residual(theta)[0] - zero for p in self._linear])

    @cached_property
    def _window_terms(self) -> tuple[np.ndarray, np.ndarray]:
        """The terms' vehicle-only residual at the bridge points (n_terms, n_pts) and their
        contact forces over the on-bridge window (n_axles, n_terms, n_window)."""
        e0_zero, P_zero = self._zero._nominal_e0_bridge[0], self._zero._nominal_bridge_inputs[2][0]
        e0, P = [self._first._nominal_e0_bridge[0]], [self._first._nominal_bridge_inputs[2][0]]
        for p in self._linear:
            e0.append(p._nominal_e0_bridge[0] - e0_zero)
            P.append(p._nominal_bridge_inputs[2][0] - P_zero)
        return np.array(e0), np.ascontiguousarray(np.stack(P, axis=1))

    def bridge_residual(self, theta_rest: np.ndarray, c: np.ndarray) -> np.ndarray:
        """e at the bridge points, (n_sets, n_pts), for the other parameters' sets (n_sets,
        n_rest) and the terms' coefficients c (n_sets, n_terms): one bridge solve per set, in
        groups of sets that use the same terms; NaN rows for non-physical sets."""
        base = self._first
        phys = base.space.physical(theta_rest)
        e0, P = self._window_terms
        c = np.atleast_2d(np.asarray(c, dtype=float))
        out = np.full((c.shape[0], self.bridge_points.size), np.nan)
        used, group = np.unique(c != 0.0, axis=0, return_inverse=True)
        for g, cols in enumerate(used):
            rows = np.flatnonzero(group.ravel() == g)
            cg = np.ascontiguousarray(c[np.ix_(rows, np.flatnonzero(cols))])
            shape = (rows.size, P.shape[0], cg.shape[1])  # every axle: the same terms
            weight = np.ascontiguousarray(np.broadcast_to(cg[:, None, :], shape))
            k_rot = base._k_rot_of(phys)
            out[rows] = mismatch_residual(
                base.load_case, LoadTerms(weight, P[:, cols]), phys.EI[rows], phys.rhoA[rows],
                phys.damping_ratio[rows], base._grid(cg @ e0[cols]),
                k_rot=None if k_rot is None else np.broadcast_to(k_rot, (c.shape[0], 2))[rows],
            )  # fmt: skip
        out[~phys.valid] = np.nan
        return out

    def residual(self, theta_rest: np.ndarray, c: np.ndarray) -> np.ndarray:
        """The whole residual, (n_sets, n_grid) (for checks: the likelihood uses the fixed rows
        and the bridge points)."""
        c = np.atleast_2d(np.asarray(c, dtype=float))
        e = c @ self.fixed_rows
        e[:, self.bridge_points] = self.bridge_residual(theta_rest, c)
        return e


class GainResidualMap(AffineSensorMap):
    """e(theta, s) of a problem whose free sensor parameters are channel gains (`gains_only`):
    the record at the model's gains and each free gain's channel alone (module docstring).
    Its interpolation variables are the scales s_c (`variables`)."""

    def __init__(self, problem: InverseProblem):
        if not gains_only(problem):
            raise DataError("GainResidualMap: free channel gains only (no vehicle parameters, "
                            "no speed_scale or delay_body)")  # fmt: skip
        self.names = problem.space.sensor_names
        self.nominal = np.array([nominal_value(problem.model, n) for n in self.names])
        dofs = list(problem.vehicle.dof_names)
        self.channels = [dofs.index(n[len("gain_") :]) for n in self.names]
        acc = problem.recorded.acceleration
        alone = []
        for ch in self.channels:
            a = np.zeros_like(acc)
            a[:, ch] = acc[:, ch]
            alone.append(a)
        super().__init__(problem, problem.model, acc, alone)

    def scales(self, gains: np.ndarray) -> np.ndarray:
        """s_c = g0_c / g_c per set, (n_sets, n_gains), from physical gains (n_sets, n_gains)."""
        return self.nominal[None, :] / np.atleast_2d(gains)

    @staticmethod
    def coefficients(scales: np.ndarray) -> np.ndarray:
        """The terms' coefficients (1, s_c - 1) per set, (n_sets, n_terms)."""
        s = np.atleast_2d(scales)
        return np.hstack([np.ones((s.shape[0], 1)), s - 1.0])

    def variables(self, sensor: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(x, c): the interpolation variables (the scales, (n_sets, n_gains)) and the terms'
        coefficients of physical sensor values (`PhysicalBatch.sensor`)."""
        s = self.scales(np.column_stack([sensor[n] for n in self.names]))
        return s, self.coefficients(s)

    def node_problem(self, node: np.ndarray) -> InverseProblem:
        """The per-set path's map at the scales `node`: its noise model is the node's."""
        return self.problem.sensor_problem(
            {n: float(g / s) for n, g, s in zip(self.names, self.nominal, node, strict=True)}
        )


#: Body-channel noise scale sqrt(sum w^2) of the delay's taps: 1 at whole samples, least
#: half-way between them (0.84 for the quintic).
DELAY_SCALE_RANGE = (float(np.sqrt(np.sum(lagrange_weights(0.5, DELAY_TAPS) ** 2))), 1.0)


class DelayResidualMap(AffineSensorMap):
    """e(theta, delay) of a problem whose only free sensor parameter is delay_body
    (`delay_only`): the record without its body channels and the body channels alone at each
    whole-sample shift that a delay in 0..`OWN_UNIT_RANGES["s"]` reads (module docstring). Its
    interpolation variable is the body channels' noise scale sqrt(sum w^2) of the taps."""

    names = ("delay_body",)

    def __init__(self, problem: InverseProblem):
        if not delay_only(problem):
            raise DataError("DelayResidualMap: delay_body the only sensor parameter free (no "
                            "vehicle parameters)")  # fmt: skip
        m = problem.recorded
        self.dt = m.dt
        self.max_delay = OWN_UNIT_RANGES["s"][1]
        self.first_shift = 1 - DELAY_TAPS // 2  # the taps of a delay in (0, 1) sample
        last = int(np.floor(self.max_delay / m.dt + 1e-9)) + DELAY_TAPS // 2
        self.body = body_channels(problem.vehicle.contact_dof, problem.vehicle.n_dof)
        unsprung = m.acceleration.copy()
        unsprung[:, self.body] = 0.0
        alone = dataclasses.replace(m, acceleration=m.acceleration - unsprung)  # the body's
        shifted = []
        for shift in range(self.first_shift, last + 1):
            # the body channels `shift` whole samples later, as the map reads them
            sensor = types.SimpleNamespace(delay_body=shift * m.dt, speed_scale=1.0)
            shifted.append(sensor_corrected(alone, sensor, problem.vehicle)[0].acceleration)
        self.n_shifts = len(shifted)
        model = dataclasses.replace(problem.model, measurement=dataclasses.replace(
            problem.model.measurement, delay_body=0.0))  # fmt: skip
        super().__init__(problem, model, unsprung, shifted)
        self._delay0 = self._first  # a map with the model's gains and no delay: its scales

    def inside(self, delay: np.ndarray) -> np.ndarray:
        """Where the terms reach: 0 <= delay <= the range's upper end."""
        return (delay >= 0.0) & (delay <= self.max_delay * (1 + 1e-12))

    def variables(self, sensor: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(x, c): the body noise scale (n_sets, 1) and the terms' coefficients of each set's
        delay (inside the range: `inside`)."""
        shift = np.asarray(sensor["delay_body"], dtype=float) / self.dt
        # `delay_taps` for a batch: the sample itself at whole samples, else the Lagrange taps
        whole = np.abs(shift - np.round(shift)) <= 1e-9
        base = np.where(whole, np.round(shift), np.floor(shift)).astype(int)
        w = lagrange_weights_batch(np.where(whole, 0.0, shift - base), DELAY_TAPS)
        w[whole] = np.eye(DELAY_TAPS)[0]
        first = np.where(whole, base, base - (DELAY_TAPS // 2 - 1))
        c = np.zeros((shift.size, self.n_terms))
        c[:, 0] = 1.0
        cols = 1 + first[:, None] - self.first_shift + np.arange(DELAY_TAPS)
        np.put_along_axis(c, np.minimum(cols, self.n_terms - 1), w, axis=1)
        x = np.sqrt(np.sum(w * w, axis=1, keepdims=True))
        return x, c

    def node_problem(self, node: np.ndarray) -> InverseProblem:
        """A map whose noise is that of a delay with body noise scale `node[0]`: the no-delay
        map with its body channels' noise scaled (the grid does not move with the delay)."""
        sub = copy.copy(self._delay0)
        scale = np.array(sub.channel_noise_scale, dtype=float)
        scale[self.body] *= float(node[0])
        sub.channel_noise_scale = scale
        return sub


def affine_sensor_map(problem: InverseProblem) -> AffineSensorMap | None:
    """The affine map of a problem whose free sensor parameters are channel gains or
    delay_body alone (`gains_only`, `delay_only`), else None."""
    if gains_only(problem):
        return GainResidualMap(problem)
    if delay_only(problem):
        return DelayResidualMap(problem)
    return None


class SensorObjective:
    """J(theta) of a problem with gains or delay_body free from its affine map (one bridge
    solve per set, no map per set); sets the map does not cover (a delay beyond its terms)
    take the problem's own per-set path. Equal to it to round-off."""

    def __init__(self, problem: InverseProblem, smap: AffineSensorMap):
        self.problem, self.map = problem, smap
        names = problem.space.names
        self._rest = [i for i, n in enumerate(names) if n not in smap.names]

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        space = self.problem.space
        theta = space.as_batch(theta)
        phys = space.physical(theta)
        covered = phys.valid.copy()
        if isinstance(self.map, DelayResidualMap):
            covered &= self.map.inside(phys.sensor["delay_body"])
        J = np.full(theta.shape[0], np.inf)
        if np.any(covered):
            sensor = {k: v[covered] for k, v in phys.sensor.items()}
            _, c = self.map.variables(sensor)
            e = self.map.residual(theta[np.ix_(covered, self._rest)], c)
            J[covered] = np.sum(e * e, axis=1)
        other = phys.valid & ~covered
        if np.any(other):
            J[other] = self.problem.objective(theta[other])
        return np.where(np.isfinite(J), J, np.inf)


def sensor_objective(problem) -> SensorObjective | None:
    """The fast J of `SensorObjective` where it applies (an `InverseProblem` with gains or
    delay_body free, the fast bridge solver, no high-pass), else None (its own objective)."""
    if not isinstance(problem, InverseProblem) or problem.solver != "fast" or (
            problem.highpass is not None):  # fmt: skip
        return None
    smap = affine_sensor_map(problem)
    return None if smap is None else SensorObjective(problem, smap)
