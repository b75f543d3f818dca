"""Cross-pass road consistency: every pass over one lane rolls over the same road.

Within one pass the likelihood uses e = R_1 - R_2, the front tyre's road minus the rear's.
Passes over one lane also share the road between them: the mean road of pass k,
R_bar_k = (R_1 + R_2) / 2, must match that of the reference pass (the one with the most grid
points) at the same positions, so d_k = R_bar_ref - R_bar_k is noise alone at the true
bridge; under a wrong one it carries the difference of the two passes' bridge responses
(different speeds, different vehicles).

Each pass samples the road at its own positions (its speed x dt, a varying speed, another
start): R_bar_ref at pass k's grid point x is read by quintic Lagrange interpolation in
position over the reference's six grid points around x (one point, weight 1, where a grid
point of the reference is at x, as on the shared grid of distance-triggered logging or
`simulate --dx`). Its error on the road's highest harmonic (2 cycles/m) is about 5e-5 of its
amplitude at 3 cm spacing.

This module gives log p(d | e): the log-density of the contrasts d_k given every pass's own
residual e_1..e_K, the term that `MultiPassLikelihood` adds to its sum over passes (which is
log p(e)), so that the total is the joint log p(e, d) of everything the road estimates say
about the bridge. It is exact under the passes' sensor-noise model: one Kalman filter over
all the passes' integrator states (each pass's `varying_noise.grid_state_space`, advancing at
its own rate, `multirate_filter`) observes every e_k and d_k; the passes' own filters give
log p(e). The noise model's gains do not depend on the data, so they are computed once.

Passes in different lanes see different roads: `lanes` gives each pass's lane, and the term
joins only the passes of one lane and one direction (one group for each with two passes or
more): a pass the other way has its noise chain running against the others' positions, which
one forward filter cannot follow with a few held values. With free
vehicle parameters the noise factor would change with theta; the term keeps it at the nominal
vehicle (the contrasts themselves use each set's vehicle): an approximation, 0.03 nats from
the exact term at 1 % off in k_s1 (`tests/unit/likelihood/test_cross_pass.py`). Each pass
brings its own sensor noise, held: one white sd, or each channel's noise as the pass's noise
model gives it (the plug-in of noise model 'channels', 'ar1' or a registered one;
`pass_noise` reads it from the pass's likelihood).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse

from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import INTERPOLATION_TAPS
from vbi_bayes.likelihood.base import white_noise_sd
from vbi_bayes.likelihood.noise_hyper import PluginNoiseLikelihood
from vbi_bayes.likelihood.whitened import WhitenedLikelihood
from vbi_bayes.noise.base import ChannelNoise, first_order_channels
from vbi_bayes.noise.multirate import Chain, Schedule
from vbi_bayes.noise.varying import VaryingKalmanNoiseModel, grid_state_space

__all__ = ["CrossPassTerm", "RoadTaps", "pass_noise", "road_taps"]

#: Taps of the interpolation of the reference's mean road at another pass's positions.
ROAD_TAPS = INTERPOLATION_TAPS
#: Positions closer than this are the same grid point (m): speed x dt rounding.
GRID_TOLERANCE = 1e-6


@dataclass(frozen=True)
class RoadTaps:
    """A grid read at target positions: rows (n,) the targets read (of pass k's grid points);
    first (n,) the read grid's point of the first tap (the reference's); weights
    (n, ROAD_TAPS) of first .. first + T - 1."""

    rows: np.ndarray
    first: np.ndarray
    weights: np.ndarray

    def nodes(self, r: int) -> tuple[np.ndarray, np.ndarray]:
        """Row r's points of the read grid and their weights (nonzero ones only)."""
        w = self.weights[r]
        keep = np.flatnonzero(w)
        return self.first[r] + keep, w[keep]

    def matrix(self, n_grid: int) -> scipy.sparse.csr_array:
        """C (rows.size, n_grid): C @ f is f (on the read grid) read at the rows."""
        rows = np.repeat(np.arange(self.rows.size), self.weights.shape[1])
        cols = np.minimum(self.first[:, None] + np.arange(self.weights.shape[1]), n_grid - 1)
        C = scipy.sparse.csr_array((self.weights.ravel(), (rows, cols.ravel())),
                                   shape=(self.rows.size, n_grid))  # fmt: skip
        C.eliminate_zeros()
        return C


def road_taps(x_ref: np.ndarray, x: np.ndarray, n_taps: int = ROAD_TAPS) -> RoadTaps:
    """Where the increasing positions x (the reference's grid) are read at the targets
    x_ref (another pass's grid): one tap at a coincident point, else Lagrange over the n_taps
    points around; targets that x does not surround with n_taps points are left out."""
    j = np.searchsorted(x, x_ref, side="right") - 1  # x[j] <= x_ref < x[j + 1]
    lo, hi = np.clip(j, 0, x.size - 1), np.clip(j + 1, 0, x.size - 1)
    at_lo = (j >= 0) & (np.abs(x[lo] - x_ref) <= GRID_TOLERANCE)
    at_hi = (j + 1 < x.size) & (np.abs(x[hi] - x_ref) <= GRID_TOLERANCE)
    first = j - (n_taps // 2 - 1)
    single = at_lo | at_hi
    keep = single | ((first >= 0) & (first + n_taps <= x.size))
    rows = np.flatnonzero(keep)
    single, first = single[rows], np.where(at_lo, lo, np.where(at_hi, hi, first))[rows]
    weights = np.zeros((rows.size, n_taps))
    weights[single, 0] = 1.0
    f = ~single
    nodes = x[first[f, None] + np.arange(n_taps)]
    target = x_ref[rows[f], None]
    w = np.ones_like(nodes)
    for i in range(n_taps):
        for m in range(n_taps):
            if m != i:
                w[:, i] *= (target[:, 0] - nodes[:, m]) / (nodes[:, i] - nodes[:, m])
    weights[f] = w
    return RoadTaps(rows, first, weights)


def _chain(problem, noise: Sequence[ChannelNoise], memory: int):
    """A pass's noise chain under its sensor noise (one `ChannelNoise` per vehicle channel)
    and its residual rows H."""
    ss = grid_state_space(problem, problem.vehicle, noise=noise)
    mean_road = 0.5 * ss.H
    mean_road[:, ss.n_front :] *= -1.0  # R_bar = (R_1 + rear taps) / 2: the rear part flips
    return Chain(ss.Fs, ss.Ws, ss.steps, ss.P0, mean_road, memory), ss.H


def pass_noise(likelihood) -> tuple[ChannelNoise, ...]:
    """The sensor noise a pass's likelihood holds, one `ChannelNoise` per vehicle channel:
    the plug-in of a noise model with hyper-parameters ('channels', 'ar1', ...), else one
    white sd on every channel (the number given as sigma, or the plug-in
    `likelihood.white_noise_sd`)."""
    base = getattr(likelihood, "base", likelihood)  # under the body equation's wrapper
    n_dof = base.problem.vehicle.n_dof
    if isinstance(base, PluginNoiseLikelihood):
        return base.hyper_likelihood.channel_noise(base.hyper)
    if not isinstance(base, WhitenedLikelihood) or base.sigma == "sample":
        raise ConfigError(f"cross_pass: needs a whitened likelihood with its noise held, got "
                          f"{likelihood.describe()}")  # fmt: skip
    if np.any(base.channel_scales != 1.0):  # the vehicle-free plug-in of white channels
        return first_order_channels(base.channel_scales * float(base.sigma))
    sd = white_noise_sd(likelihood) if base.sigma is None else float(base.sigma)
    return first_order_channels(np.full(n_dof, sd))


class _LaneGroup:
    """log p(d | e) of the passes of one lane.

    The reference is the pass with the most grid points (the densest); every other pass k
    is compared with it at each of its own grid points j: d_k(j) = R_bar_ref(x_k(j)) -
    R_bar_k(j), the reference read there. Each row then holds a value of its own, R_bar_k(j),
    so no row repeats what others say (the other way round, reading a sparser pass at the
    reference's points, gives more rows than the noise has dimensions once three or more
    passes are sparser than the reference)."""

    def __init__(self, problems: Sequence, noises: Sequence) -> None:
        K = len(problems)
        self.ref = ref = int(np.argmax([p.x.size for p in problems]))
        self.others = [k for k in range(K) if k != ref]
        x_ref = problems[ref].x
        # positions along the travel, increasing (the passes of a group go one way)
        travel = [p.measurement.direction * p.x for p in problems]
        self.taps = [road_taps(travel[k], travel[ref]) for k in self.others]
        self._read = [t.matrix(x_ref.size) for t in self.taps]
        for k, t in zip(self.others, self.taps, strict=True):
            if t.rows.size == 0:
                x = problems[k].x
                raise ConfigError(
                    f"cross_pass: pass {k + 1}'s road ({x[0]:.6g} .. {x[-1]:.6g} m) does not "
                    f"overlap pass {ref + 1}'s ({x_ref[0]:.6g} .. {x_ref[-1]:.6g} m)"
                )
        built = [_chain(p, noise, ROAD_TAPS - 1 if k == ref else 0)
                 for k, (p, noise) in enumerate(zip(problems, noises, strict=True))]  # fmt: skip
        chains, rows = [c for c, _ in built], [r for _, r in built]
        n_grid = [r.shape[0] for r in rows]
        self.n_obs = [*n_grid, *(t.rows.size for t in self.taps)]
        starts = np.concatenate([[0], np.cumsum(self.n_obs)]).astype(int)
        sched = Schedule(chains)

        def advance(k: int) -> None:
            g = sched.current[k] + 1
            sched.advance(k, sched.state_columns(k), rows[k][g], starts[k] + g)

        # the contrasts in order of position (the reference advances as they need it)
        where = np.concatenate([travel[k][t.rows] for k, t in zip(self.others, self.taps,
                                                                     strict=True)])  # fmt: skip
        which = np.concatenate([np.full(t.rows.size, i) for i, t in enumerate(self.taps)])
        row = np.concatenate([np.arange(t.rows.size) for t in self.taps])
        for n in np.lexsort((row, which, where)):
            i, r = int(which[n]), int(row[n])
            k, taps = self.others[i], self.taps[i]
            j = int(taps.rows[r])
            while sched.current[k] < j:
                advance(k)
            nodes, w = taps.nodes(r)
            while sched.current[ref] < nodes.max():
                advance(ref)
            cols, vals = [sched.state_columns(k)], [-chains[k].Hbar[j]]
            for node, wt in zip(nodes, w, strict=True):
                if node == sched.current[ref]:
                    cols.append(sched.state_columns(ref))
                    vals.append(wt * chains[ref].Hbar[node])
                else:
                    cols.append([sched.held_column(ref, node)])
                    vals.append([wt])
            sched.observe(np.concatenate(cols), np.concatenate(vals), starts[K + i] + r)
        for k in range(K):
            while sched.current[k] < n_grid[k] - 1:
                advance(k)
        self.joint = sched.filter()
        # each pass's own log p(e_k): the pass's time-varying filter under the same noise
        self.own = [VaryingKalmanNoiseModel(p, p.vehicle, noise=noise)
                    for p, noise in zip(problems, noises, strict=True)]  # fmt: skip

    def contrasts(self, roads: Sequence) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """e_1..e_K and, for each pass but the reference, d_k (each (n_sets, n)) from the
        passes' `RoadEstimate`s."""
        e = [r.residual for r in roads]
        bar = [r.road.mean(axis=1) for r in roads]
        ref = bar[self.ref]
        return e, [(C @ ref.T).T - bar[k][:, t.rows]
                   for k, t, C in zip(self.others, self.taps, self._read, strict=True)]  # fmt: skip

    def log_density(self, e: Sequence[np.ndarray], d: Sequence[np.ndarray]) -> np.ndarray:
        """log p(d | e) per set."""
        obs = np.concatenate([*e, *d], axis=1)
        out = self.joint.log_density(obs)
        for own, ek in zip(self.own, e, strict=True):
            out += 0.5 * (own.mahalanobis(ek) + own.logdet + own.n * np.log(2.0 * np.pi))
        return np.where(np.isfinite(obs).all(axis=1), out, -np.inf)


class CrossPassTerm:
    """log p(d | e) of the passes of each lane (see the module docstring).

    problems: the passes' `InverseProblem`s; sds: each pass's sensor-noise sd (m/s^2), one
    number (every channel) or one per vehicle channel; phis: each pass's AR(1) coefficients
    per channel (default: white noise); or noises instead of sds and phis: each pass's noise,
    one `ChannelNoise` per vehicle channel (what `pass_noise` reads from a pass's
    likelihood, any noise model's); lanes: each pass's lane (default: one lane for all);
    only lanes with two passes or more contribute.
    """

    def __init__(
        self,
        problems: Sequence,
        sds: Sequence | None = None,
        lanes: Sequence | None = None,
        phis: Sequence | None = None,
        *,
        noises: Sequence[Sequence[ChannelNoise]] | None = None,
    ):
        if len(problems) < 2:
            raise ConfigError("cross_pass: needs at least two passes")
        for k, p in enumerate(problems, 1):
            if p.tyre_varies:
                # The contrasts' noise passes each set's tyre filters while the joint filter
                # holds the nominal one: the volume the filters take (n log b0, the single
                # pass's `WhitenedLikelihood._tyre_jacobian`) would be missing from log p(d|e).
                tyre = [n for n in p.space.vehicle_names if n.startswith(("c_u", "k_u"))]
                raise ConfigError(
                    f"cross_pass: pass {k}: the tyre filter changes with {', '.join(tyre)} "
                    "free; the cross-pass term has no Jacobian for it (hold the tyre, or "
                    "sample without cross_pass)"
                )
        self.problems = tuple(problems)
        if (sds is None) == (noises is None):
            raise ConfigError("cross_pass: give each pass's noise as sds (and phis) or noises")
        if noises is not None:
            if len(noises) != len(problems) or any(
                len(n) != p.vehicle.n_dof for n, p in zip(noises, problems, strict=True)
            ):
                raise ConfigError(f"cross_pass: needs the noise of each of the {len(problems)} "
                                  "passes, one per vehicle channel")  # fmt: skip
            self._init(problems, [tuple(n) for n in noises], lanes)
            return
        if len(sds) != len(problems) or (phis is not None and len(phis) != len(problems)):
            raise ConfigError(f"cross_pass: needs the noise of each of the {len(problems)} passes")
        noises = []
        for k, (p, sd) in enumerate(zip(problems, sds, strict=True)):
            n_dof = p.vehicle.n_dof
            scales = np.broadcast_to(np.asarray(sd, dtype=float), (n_dof,))
            phi = np.zeros(n_dof) if phis is None else np.asarray(phis[k], dtype=float)
            if phi.shape != (n_dof,) or not (np.all(scales > 0) and np.all(np.abs(phi) < 1)):
                raise ConfigError(
                    f"cross_pass: pass {k + 1} needs sds > 0 and AR(1) coefficients in (-1, 1) "
                    f"for its {n_dof} channels, got sd {sd} and phi {phis[k] if phis else 0}"
                )
            noises.append(first_order_channels(scales, phi))
        self._init(problems, noises, lanes)

    def _init(self, problems: Sequence, noises: list, lanes: Sequence | None) -> None:
        lanes = [1] * len(problems) if lanes is None else list(lanes)
        if len(lanes) != len(problems):
            raise ConfigError(f"cross_pass: {len(lanes)} lanes for {len(problems)} passes")
        members: dict = {}
        for k, (lane, p) in enumerate(zip(lanes, problems, strict=True)):
            members.setdefault((lane, p.measurement.direction), []).append(k)
        self.lanes = tuple(lanes)
        self.groups = [(idx, _LaneGroup([problems[k] for k in idx], [noises[k] for k in idx]))
                       for idx in members.values() if len(idx) > 1]  # fmt: skip
        if not self.groups:
            raise ConfigError(
                f"cross_pass: no two passes share a lane and a direction (lanes "
                f"{', '.join(map(str, lanes))}); the road consistency needs passes over one "
                "road, one way"
            )
        self.nominal_vehicle = any(p.space.vehicle_names for p in problems)

    def describe(self) -> str:
        """ "cross-pass road term", with its lanes' passes where not every pass is in one."""
        text = "cross-pass road term"
        if len(self.groups) > 1 or len(self.groups[0][0]) < len(self.problems):
            ways = {p.measurement.direction for p in self.problems}
            text += " (" + "; ".join(
                f"lane {self.lanes[idx[0]]}"
                + (f" towards {'+' if self.problems[idx[0]].measurement.direction > 0 else '-'}x"
                   if len(ways) > 1 else "")
                + f": passes {', '.join(str(k + 1) for k in idx)}"
                for idx, _ in self.groups
            ) + ")"  # fmt: skip
        if self.nominal_vehicle:
            text += ", noise factor at the nominal vehicle"
        return text

    def contrasts(self, thetas: Sequence[np.ndarray]) -> list[tuple[list, list]]:
        """Per lane group, (e, d) of `_LaneGroup.contrasts` for each pass's sets."""
        out = []
        for idx, group in self.groups:
            out.append(group.contrasts([self.problems[k].roads(thetas[k]) for k in idx]))
        return out

    def __call__(self, thetas: Sequence[np.ndarray]) -> np.ndarray:
        """log p(d | e) per set; thetas: each pass's parameter columns (n_sets, n_free)."""
        total = 0.0
        for (_, group), (e, d) in zip(self.groups, self.contrasts(thetas), strict=True):
            total = total + group.log_density(e, d)
        return total
