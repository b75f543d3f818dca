"""Cross-pass road consistency: every pass rolls over the same road.

Within one pass the likelihood uses e = R_1 - R_2, the front tyre's road minus the rear's.
Passes over one lane also share the road between them: the mean road of pass 1,
R_bar_1 = (R_1 + R_2) / 2, must match that of pass k at the same positions, so
d_k = R_bar_1 - R_bar_k is noise alone at the true bridge; under a wrong one it carries the
difference of the two passes' bridge responses (different speeds, different vehicles).

This module gives log p(d | e): the log-density of the contrasts d_2..d_K given every pass's
own residual e_1..e_K, the term that `MultiPassLikelihood` adds to its sum over passes (which
is log p(e)), so that the total is the joint log p(e, d) of everything the road estimates say
about the bridge. It is exact under the passes' white sensor noise: one Kalman filter over all
the passes' integrator states (the state space of `kalman_reference`, one block per pass)
observes e_1..e_K and d_2..d_K at each grid point, log p(e, d); the passes' own filters give
log p(e). The noise model's gains do not depend on the data, so they are computed once.

Conditions (each a one-line error otherwise): the passes sample the road at the same
positions (one spatial grid: the same start and speed x dt, as distance-triggered logging
gives, or `simulate --dx`), every vehicle is held fixed (no free vehicle parameter: the noise
factor of each pass must not change with theta) and the noise model is white with one sd per
pass, plugged in at the nominal parameters (the maximum-likelihood sd of each pass's own
residual there, `likelihood.white_noise_sd`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.linalg
from numba import njit

from ..errors import ConfigError, DataError
from .kalman_reference import _kalman_gains, noise_state_space, sparse_rows
from .noise_layout import NoiseLayout, axle_coefficients

__all__ = ["CrossPassTerm", "check_shared_grid"]

# The passes' grids may differ by rounding of speed x dt only (m).
GRID_TOLERANCE = 1e-6


@njit(cache=True)
def _mahalanobis(obs, f_ptr, f_col, f_val, M, K, s):
    """sum over grid points and rows of nu^2 / s for observations obs (n_grid, m, n_sets);
    F in CSR form (it is mostly zeros). The sets run innermost, side by side (the loops
    over them vectorise), and zero entries of M are skipped."""
    n_grid, m, n_sets = obs.shape
    n = M.shape[1]
    Q = np.zeros(n_sets)
    x = np.zeros((n, n_sets))
    xp = np.empty((n, n_sets))
    nu = np.empty(n_sets)
    for g in range(n_grid):
        if g > 0:
            for i in range(n):
                xp[i, :] = 0.0
                for p in range(f_ptr[i], f_ptr[i + 1]):
                    c, col = f_val[p], f_col[p]
                    for b in range(n_sets):
                        xp[i, b] += c * x[col, b]
            x, xp = xp, x
        for j in range(m):
            nu[:] = obs[g, j]
            for i in range(n):
                h = M[j, i]
                if h != 0.0:
                    for b in range(n_sets):
                        nu[b] -= h * x[i, b]
            inv = 1.0 / s[g, j]
            for b in range(n_sets):
                Q[b] += nu[b] * nu[b] * inv
            for i in range(n):
                k = K[g, j, i]
                for b in range(n_sets):
                    x[i, b] += k * nu[b]
    return Q


class _Filter:
    """A filter of fixed gains over the observation rows M of a state space (F, GGt, P0)."""

    def __init__(self, F, GGt, M, P0, n_grid: int) -> None:
        self.M = np.ascontiguousarray(M)
        self.K, self.s = _kalman_gains(F, GGt, self.M, P0, n_grid)
        if not np.all(self.s > 0):
            raise DataError("cross-pass term: singular noise covariance of the road contrasts")
        self.csr = sparse_rows(F)
        self.logdet = float(np.sum(np.log(self.s)))

    def log_density(self, obs: np.ndarray) -> np.ndarray:
        """log N(obs; 0, Cov) per set, obs (n_sets, n_grid, m)."""
        lanes = np.ascontiguousarray(np.transpose(obs, (1, 2, 0)))
        q = _mahalanobis(lanes, *self.csr, self.M, self.K, self.s)
        return -0.5 * (q + self.logdet + self.s.size * np.log(2.0 * np.pi))


def check_shared_grid(problems: Sequence) -> None:
    """ConfigError unless every pass samples the road at pass 1's positions."""
    x1 = problems[0].x
    for k, problem in enumerate(problems[1:], 2):
        x = problem.x
        if x.shape != x1.shape or not np.allclose(x, x1, rtol=0.0, atol=GRID_TOLERANCE):
            dx = [
                float(p.x[1] - p.x[0]) if p.x.size > 1 else float("nan")
                for p in (problems[0], problem)
            ]
            raise ConfigError(
                f"cross_pass: pass {k} samples the road at other positions than pass 1 "
                f"({x.size} points from {x[0]:.6g} m every {dx[1]:.6g} m, against {x1.size} "
                f"from {x1[0]:.6g} m every {dx[0]:.6g} m); the term needs one spatial grid "
                "(the same start and speed x dt: simulate --dx, or distance-triggered logging)"
            )


class CrossPassTerm:
    """log p(d_2..d_K | e_1..e_K) of passes on one spatial grid (see the module docstring).

    problems: the passes' `InverseProblem`s (same grid, no free vehicle parameter); sds: each
    pass's white sensor-noise sd (m/s^2 on every channel).
    """

    def __init__(self, problems: Sequence, sds: Sequence[float]) -> None:
        if len(problems) < 2:
            raise ConfigError("cross_pass: needs at least two passes")
        for k, problem in enumerate(problems, 1):
            if problem.space.vehicle_names:
                raise ConfigError(
                    f"cross_pass: pass {k} has free vehicle parameters "
                    f"({', '.join(problem.space.vehicle_names)}); the term needs every vehicle "
                    "held fixed"
                )
        check_shared_grid(problems)
        self.problems = tuple(problems)
        self.sds = np.asarray(sds, dtype=float)
        if self.sds.shape != (len(problems),) or not np.all(self.sds > 0):
            raise ConfigError(f"cross_pass: needs one sd > 0 per pass, got {list(self.sds)}")
        blocks, own = [], []
        layouts = [NoiseLayout.from_problem(problem) for problem in problems]
        for problem, layout, sd in zip(problems, layouts, self.sds, strict=True):
            ss = noise_state_space(problem.vehicle, layout)
            front = 3 * axle_coefficients(problem.vehicle)[1].shape[0]
            mean_road = ss.H.copy()
            mean_road[front:] *= -1.0  # R_bar = (R_1 + rear taps) / 2: the rear part flips
            blocks.append((ss, sd * ss.H, 0.5 * sd * mean_road))
            own.append(_Filter(ss.F, ss.G @ ss.G.T, (sd * ss.H)[None, :], ss.P0, layout.n_grid))
        self.n_grid = layouts[0].n_grid
        sizes = [b[0].F.shape[0] for b in blocks]
        starts = np.concatenate([[0], np.cumsum(sizes)])
        K = len(problems)
        M = np.zeros((2 * K - 1, starts[-1]))
        for k, (_, h, hbar) in enumerate(blocks):
            M[k, starts[k] : starts[k + 1]] = h  # e_k
            if k:
                M[K + k - 1, : starts[1]] = blocks[0][2]  # d_k = R_bar_1 - R_bar_k
                M[K + k - 1, starts[k] : starts[k + 1]] = -hbar
        F = scipy.linalg.block_diag(*(b[0].F for b in blocks))
        GGt = scipy.linalg.block_diag(*(b[0].G @ b[0].G.T for b in blocks))
        P0 = scipy.linalg.block_diag(*(b[0].P0 for b in blocks))
        self._joint = _Filter(F, GGt, M, P0, self.n_grid)
        self._own = own

    def contrasts(self, thetas: Sequence[np.ndarray]) -> np.ndarray:
        """Observations (n_sets, n_grid, 2K - 1): e_1..e_K, then d_2..d_K (m)."""
        roads = [p.roads(t) for p, t in zip(self.problems, thetas, strict=True)]
        e = [r.residual for r in roads]
        bar = [r.road.mean(axis=1) for r in roads]
        return np.stack([*e, *(bar[0] - b for b in bar[1:])], axis=-1)

    def __call__(self, thetas: Sequence[np.ndarray]) -> np.ndarray:
        """log p(d | e) per set; thetas: each pass's parameter columns (n_sets, n_free)."""
        obs = self.contrasts(thetas)
        out = self._joint.log_density(obs)
        for k, own in enumerate(self._own):
            out -= own.log_density(obs[:, :, k : k + 1])
        return np.where(np.isfinite(obs).all(axis=(1, 2)), out, -np.inf)
