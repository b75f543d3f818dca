"""Likelihoods of the roughness mismatch e = R_1 - R_2 (issue 4; MODEL.md sections 9-10).

Each likelihood reduces a batch of parameter sets to a Mahalanobis term Q(theta) and a fixed
log-determinant over the n residual samples, so that with a noise scale sigma

    log L = -Q / (2 sigma^2) - n log sigma - logdet / 2 - (n / 2) log(2 pi).

sigma is given, sampled as the extra parameter `sigma`, or marginalised analytically under
Jeffreys' prior p(sigma) ~ 1/sigma, which gives log L = -(n/2) log Q - logdet/2 + const.

- `iid`: Q = J, the paper's objective as independent Gaussian samples with standard deviation
  sigma (m). Over-confident: the residual is dominated by the drift of double-integrated noise.
- `highpass`: the same on the residual after a zero-phase spatial high-pass filter.
- `whitened` (default): the measurement-noise model itself. Sensor noise, independent per
  sample and channel with standard deviation sigma (m/s^2), enters the inverse map linearly:
  each axle's input profile is u_i = row_ci(M a + C v + K z) / k_i with v, z the Newmark
  integrals of the noisy accelerations a. The residual noise is therefore the output of a
  linear state-space model driven by white noise (integrator states of each channel, the rear
  axle delayed by the wheelbase), and its exact Gaussian likelihood follows from a Kalman
  filter's prediction-error decomposition: Q = sum_g nu_g^2 / s_g, logdet = sum_g log s_g.
  The covariance depends on the vehicle only: the bridge's share of the noise (noise in the
  contact force through the bridge response) is neglected; `tests/test_likelihood.py` checks
  that it is below 1e-6 of the total.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..errors import ConfigError, DataError
from ..identify.inverse import InverseProblem
from ..physics.vehicle import VehicleModel

LIKELIHOODS = ("whitened", "iid", "highpass")


# ------------------------------------------------------------------ the noise state space


@dataclass(frozen=True)
class NoiseStateSpace:
    """Residual noise as X_{g+1} = F X_g + G w_{g+1}, e_g = H X_g, w ~ N(0, I), X_0 ~ N(0, P0).

    State: [front channels' (a, v, z)] + [rear channels' (a, v, z) one sample ahead] + [rear
    input profile at the current sample]; grid point g advances both axles by one sample.
    """

    F: np.ndarray
    G: np.ndarray
    H: np.ndarray
    P0: np.ndarray


def _channel_transition(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Newmark integration of one channel: state (a_k, v_k, z_k), input the new noise w_k."""
    F = np.array([[0.0, 0.0, 0.0], [0.5 * dt, 1.0, 0.0], [0.25 * dt * dt, dt, 1.0]])
    G = np.array([1.0, 0.5 * dt, 0.25 * dt * dt])
    return F, G


def _axle_channels(vehicle: VehicleModel, axle: int) -> tuple[np.ndarray, np.ndarray]:
    """Channels that enter axle's input profile, and h with u = h . (a, v, z per channel)."""
    j = vehicle.contact_dof[axle]
    k = vehicle.contact_k[axle]
    coef = np.stack([vehicle.M[j], vehicle.C[j], vehicle.K[j]], axis=-1) / k  # (n_dof, 3)
    channels = np.flatnonzero(np.any(coef != 0.0, axis=1))
    return channels, coef[channels].ravel()


def noise_state_space(
    vehicle: VehicleModel, dt: float, front_start: int, rear_start: int, rear_weight: float
) -> NoiseStateSpace:
    """State-space model of the residual noise on the grid (unit noise variance).

    front_start, rear_start: sample index of each axle at the first grid point; rear_weight:
    the rear value is (1 - w) u_2[rear_start + g] + w u_2[rear_start + g + 1].
    """
    ch_f, h_f = _axle_channels(vehicle, 0)
    ch_r, h_r = _axle_channels(vehicle, 1)
    if np.intersect1d(ch_f, ch_r).size:
        raise DataError("whitened likelihood: front and rear profiles share a channel")
    Fc, Gc = _channel_transition(dt)
    nf, nr = 3 * ch_f.size, 3 * ch_r.size
    n = nf + nr + 1
    F = np.zeros((n, n))
    G = np.zeros((n, ch_f.size + ch_r.size))
    for c in range(ch_f.size + ch_r.size):
        sl = slice(3 * c, 3 * c + 3)
        F[sl, sl] = Fc
        G[sl, c] = Gc
    F[n - 1, nf : nf + nr] = h_r  # next rear value = rear profile of the chain state
    H = np.zeros(n)
    H[:nf] = h_f
    H[nf : nf + nr] = -rear_weight * h_r
    H[n - 1] = -(1.0 - rear_weight)

    def chain_cov(n_ch: int, steps: int) -> np.ndarray:
        """Covariance of n_ch integration chains `steps` samples after k = 0 (a_0 = w_0)."""
        P = np.diag(np.tile([1.0, 0.0, 0.0], n_ch))
        Fb = np.kron(np.eye(n_ch), Fc)
        Gb = np.kron(np.eye(n_ch), Gc[:, None])
        for _ in range(steps):
            P = Fb @ P @ Fb.T + Gb @ Gb.T
        return P, Fb, Gb

    P0 = np.zeros((n, n))
    P0[:nf, :nf] = chain_cov(ch_f.size, front_start)[0]
    Pr, Fb, Gb = chain_cov(ch_r.size, rear_start)
    A = np.vstack([Fb, h_r[None, :]])
    B = np.vstack([Gb, np.zeros((1, Gb.shape[1]))])
    P0[nf:, nf:] = A @ Pr @ A.T + B @ B.T
    return NoiseStateSpace(F, G, H, P0)


@njit(cache=True)
def _kalman_gains(F, GGt, H, P0, n_grid):
    """Gains K_g (n_grid, n) and innovation variances s_g of the filter (data-independent)."""
    n = F.shape[0]
    K = np.empty((n_grid, n))
    s = np.empty(n_grid)
    P = P0.copy()
    for g in range(n_grid):
        if g > 0:
            P = F @ P @ F.T + GGt
        PH = P @ H
        sg = H @ PH
        s[g] = sg
        Kg = PH / sg
        K[g] = Kg
        P = P - np.outer(Kg, PH)
        P = 0.5 * (P + P.T)
    return K, s


@njit(cache=True)
def _filter(e, f_ptr, f_col, f_val, H, K, s, x_prior, g0, g1):
    """Run the filter over grid points g0..g1-1 for a batch of residuals e (n_sets, n_grid).

    F is given in CSR form (f_ptr, f_col, f_val): it is mostly zeros. x_prior: (n_sets, n)
    posterior state at g0 - 1 (zeros with g0 = 0: the prior mean). Returns sum nu^2 / s over
    the range and the posterior state at g1 - 1.
    """
    n_sets = e.shape[0]
    n = H.size
    Q = np.zeros(n_sets)
    X = x_prior.copy()
    xp = np.empty(n)
    for b in range(n_sets):
        x = X[b]
        for g in range(g0, g1):
            if g > 0:
                for i in range(n):
                    acc = 0.0
                    for p in range(f_ptr[i], f_ptr[i + 1]):
                        acc += f_val[p] * x[f_col[p]]
                    xp[i] = acc
            else:
                xp[:] = x
            nu = e[b, g]
            for i in range(n):
                nu -= H[i] * xp[i]
            Q[b] += nu * nu / s[g]
            for i in range(n):
                x[i] = xp[i] + K[g, i] * nu
    return Q, X


class WhitenedNoiseModel:
    """Exact Gaussian likelihood of the residual under white sensor noise, for one vehicle.

    With `fixed` (the residual at the grid points that no bridge parameter changes), only the
    bridge-dependent stretch [g0, g1) is filtered per evaluation: the filter state entering it
    is fixed, and the innovations after it are affine in the state leaving it, so their sum of
    squares is a precomputed quadratic form in that state.
    """

    def __init__(self, problem: InverseProblem, vehicle: VehicleModel):
        idx = problem.sample_index
        w = problem.sample_weight
        if not (np.all(np.diff(idx, axis=1) == 1) and np.allclose(w[0, :, 1], 0.0)):
            raise DataError("whitened likelihood needs the uniform grid of the default map")
        rear_w = float(np.median(w[1, :, 1]))
        if not np.allclose(w[1, :, 1], rear_w, atol=1e-9):
            raise DataError("whitened likelihood needs a constant rear-axle interpolation weight")
        dt = problem.measurement.dt
        self.ss = noise_state_space(vehicle, dt, int(idx[0, 0]), int(idx[1, 0]), rear_w)
        n_grid = idx.shape[1]
        ss = self.ss
        self.K, self.s = _kalman_gains(ss.F, ss.G @ ss.G.T, ss.H, ss.P0, n_grid)
        if not np.all(self.s > 0):
            raise DataError("whitened likelihood: singular residual noise covariance")
        nz = ss.F != 0.0
        self._csr = (
            np.concatenate([[0], np.cumsum(nz.sum(axis=1))]).astype(np.int64),
            np.nonzero(nz)[1].astype(np.int64),
            ss.F[nz],
        )
        self.n = n_grid
        self.logdet = float(np.sum(np.log(self.s)))
        self._split = None

    def _run(self, e, x_prior, g0, g1):
        return _filter(e, *self._csr, self.ss.H, self.K, self.s, x_prior, g0, g1)

    def condition_on(self, fixed: np.ndarray, g0: int, g1: int) -> None:
        """Precompute everything outside the bridge-dependent stretch [g0, g1) of the grid."""
        n = self.ss.H.size
        e = np.ascontiguousarray(np.atleast_2d(fixed), dtype=float)
        q_before, x_before = self._run(e, np.zeros((1, n)), 0, g0)
        # Innovations after g1 for the fixed data from a zero state, and their response to
        # each unit state leaving the stretch: nu = nu0 + B x.
        F, H = self.ss.F, self.ss.H
        m = self.n - g1
        nu0 = np.empty(m)
        B = np.empty((m, n))
        x = np.zeros(n)
        D = np.eye(n)
        for r, g in enumerate(range(g1, self.n)):
            xp = F @ x
            Dp = F @ D
            nu0[r] = e[0, g] - H @ xp
            B[r] = -H @ Dp
            x = xp + self.K[g] * nu0[r]
            D = Dp + np.outer(self.K[g], B[r])
        inv_s = 1.0 / self.s[g1:]
        self._split = (
            g0, g1, float(q_before[0]), x_before,
            float(np.sum(nu0**2 * inv_s)), B.T @ (nu0 * inv_s), (B.T * inv_s) @ B,
        )  # fmt: skip

    def mahalanobis(self, e: np.ndarray) -> np.ndarray:
        """sum_g nu_g^2 / s_g for residuals e (n_sets, n_grid)."""
        e = np.ascontiguousarray(np.atleast_2d(e), dtype=float)
        n = self.ss.H.size
        if self._split is None:
            return self._run(e, np.zeros((e.shape[0], n)), 0, self.n)[0]
        g0, g1, q_before, x_before, c0, b, Qm = self._split
        x0 = np.repeat(x_before, e.shape[0], axis=0)
        q, x = self._run(e, x0, g0, g1)
        return q_before + q + c0 + 2.0 * x @ b + np.einsum("si,ij,sj->s", x, Qm, x)


# ------------------------------------------------------------------ likelihoods


class Likelihood:
    """log L(theta) for a batch of parameter sets of an `InverseProblem`.

    sigma: a number (fixed noise scale), None (marginalised analytically), or "sample" (the
    last column of theta is sigma).
    """

    kind = "base"
    sigma_units = ""

    def __init__(self, problem: InverseProblem, sigma: float | str | None = None):
        if isinstance(sigma, str) and sigma != "sample":
            raise ConfigError(f"sigma must be a number, 'sample' or None; got {sigma!r}")
        if isinstance(sigma, int | float) and not (np.isfinite(sigma) and sigma > 0):
            raise ConfigError(f"sigma must be > 0, got {sigma}")
        self.problem = problem
        self.sigma = sigma

    @property
    def names(self) -> tuple[str, ...]:
        extra = ("sigma",) if self.sigma == "sample" else ()
        return self.problem.space.names + extra

    def terms(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """(Q, logdet, n) for parameter sets without the sigma column."""
        raise NotImplementedError

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        if self.sigma == "sample":
            theta, sigma = theta[:, :-1], theta[:, -1]
        else:
            sigma = self.sigma
        Q, logdet, n = self.terms(theta)
        with np.errstate(divide="ignore", invalid="ignore"):
            if sigma is None:
                out = -0.5 * n * np.log(Q) - 0.5 * logdet
            else:
                sigma = np.asarray(sigma, dtype=float)
                out = -0.5 * Q / sigma**2 - n * np.log(sigma) - 0.5 * logdet
            out = out - 0.5 * n * np.log(2 * np.pi)
        return np.where(np.isfinite(out), out, -np.inf)

    def describe(self) -> str:
        s = "marginalised (Jeffreys)" if self.sigma is None else str(self.sigma)
        return f"{self.kind} (sigma: {s} {self.sigma_units})".strip()


class IIDLikelihood(Likelihood):
    """Independent Gaussian residual samples: Q = J (the paper's objective)."""

    kind = "iid"
    sigma_units = "m"

    def terms(self, theta):
        J = self.problem.objective(theta)
        return J, np.zeros(J.shape), self.problem.x.size


class HighpassLikelihood(IIDLikelihood):
    """`iid` on the spatially high-pass filtered residual (the problem carries the filter)."""

    kind = "highpass"

    def __init__(self, problem: InverseProblem, sigma: float | str | None = None):
        if problem.highpass is None:
            raise ConfigError("the highpass likelihood needs a high-pass cut-off (--highpass)")
        super().__init__(problem, sigma)


class WhitenedLikelihood(Likelihood):
    """Gaussian residual with the covariance implied by white sensor noise (the default)."""

    kind = "whitened"
    sigma_units = "m/s^2"

    def __init__(self, problem: InverseProblem, sigma: float | str | None = None):
        if problem.highpass is not None:
            raise ConfigError(
                "the whitened likelihood models the noise drift itself: use it without a "
                "high-pass filter"
            )
        super().__init__(problem, sigma)
        self._models: dict[tuple, WhitenedNoiseModel] = {}
        self._nominal = WhitenedNoiseModel(problem, problem.vehicle)
        if not problem.space.vehicle_names:
            pts = problem.bridge_points
            fixed = problem.residual(problem.space.nominal()[None, :])[0]
            self._nominal.condition_on(fixed, int(pts[0]), int(pts[-1]) + 1)

    def _model_for(self, vehicle: VehicleModel) -> WhitenedNoiseModel:
        """The noise model of a vehicle, cached by its matrices (samplers revisit sets)."""
        key = (vehicle.M.tobytes(), vehicle.C.tobytes(), vehicle.K.tobytes())
        if key not in self._models:
            if len(self._models) > 256:
                self._models.clear()
            self._models[key] = WhitenedNoiseModel(self.problem, vehicle)
        return self._models[key]

    def terms(self, theta):
        e = self.problem.residual(theta)
        space = self.problem.space
        if not space.vehicle_names:
            Q = self._nominal.mahalanobis(np.nan_to_num(e, nan=0.0))
            logdet = np.full(Q.shape, self._nominal.logdet)
        else:
            phys = space.physical(theta)
            Q = np.empty(e.shape[0])
            logdet = np.empty(e.shape[0])
            for b, veh in enumerate(self.problem._vehicles(phys.vehicle, e.shape[0])):
                if not phys.valid[b]:
                    Q[b], logdet[b] = np.inf, 0.0
                    continue
                model = self._model_for(veh)
                Q[b] = model.mahalanobis(e[b : b + 1])[0]
                logdet[b] = model.logdet
        bad = ~np.all(np.isfinite(e), axis=1)
        Q[bad] = np.inf
        return Q, logdet, self._nominal.n


def make_likelihood(
    kind: str, problem: InverseProblem, sigma: float | str | None = None
) -> Likelihood:
    """The likelihood called `kind` ('whitened', 'iid', 'highpass')."""
    classes = {"whitened": WhitenedLikelihood, "iid": IIDLikelihood, "highpass": HighpassLikelihood}
    if kind not in classes:
        raise ConfigError(f"unknown likelihood '{kind}' (valid: {', '.join(LIKELIHOODS)})")
    return classes[kind](problem, sigma)
