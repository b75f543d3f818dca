"""The vehicle body's own equation of motion as a second residual (vehicle parameters free).

The inverse map uses the vehicle's contact rows (one per axle) and its first body row, which
gives the unknown engine force f. A half car has a second body row (pitch), whose right-hand
side is d_3 f: the combination

    b(t) = row_1(M z'' + C z' + K z) - d_3 row_0(M z'' + C z' + K z)

is zero for the true vehicle whatever the road and the engine force, and under white sensor
noise it is Gaussian with a covariance of the same form as the roughness mismatch's: each
channel's (a, v, z) enters linearly, so its second difference is a moving average of the
noise (bandwidth 2) and `noise_model.whitened_mahalanobis_batch` whitens it exactly, one
factor per vehicle. It does not depend on the bridge.

Why it is there: with suspension parameters free, the likelihood of e = R_1 - R_2 alone is a
partial one (the road and f are eliminated without their Jacobian, and the body rows, which
carry most of what the data say about the suspension, are not used) and biases k_s low. The
body equation brings that information back. Its noise is treated as independent of the
mismatch's (they share the body channels' noise, which reaches e only through the suspension
terms c_s v / k_u and k_s z / k_u, small against the unsprung accelerations); the calibration
benchmark (`benchmarks/verify_vehicle_free.py --body-equation on`) measures the result.

It assumes the rigid body of the model, with the engine force at d_3 as the only force on the
body besides the suspension: turn it off (`[inference] body_equation = "off"`) where that is
not a fair model of the vehicle.
"""

from __future__ import annotations

import numpy as np

from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.identify.vehicle_batch import VehicleRows
from vbi_bayes.likelihood.base import Likelihood
from vbi_bayes.noise.banded import STEADY_TOLERANCE, NoiseGram, whitened_mahalanobis_batch
from vbi_bayes.noise.layout import NoiseLayout
from vbi_bayes.physics.vehicle import VehicleModel, build_vehicle

#: Values of `[inference] body_equation`.
BODY_EQUATION = ("auto", "on", "off")


def body_constraint_rows(vehicle: VehicleModel) -> tuple[np.ndarray]:
    """((1, 3 n_dof),): the rows [M | C | K] of the body combination free of the engine force.

    The body DOFs are those without a contact spring; with two of them (the half car) the
    engine force f_v = engine_vector f leaves one combination, e_0 row_1 - e_1 row_0.
    DataError for a vehicle without one (quarter car, sprung mass, moving force).
    """
    contact = set(int(j) for j in vehicle.contact_dof if j >= 0)
    body = [j for j in range(vehicle.n_dof) if j not in contact]
    if len(body) != 2:
        raise DataError(
            f"body equation: a {vehicle.kind} has {len(body)} body DOF(s); it needs two (a "
            "half car)"
        )
    e0, e1 = vehicle.engine_vector[body]
    weights = np.array([-e1, e0])
    rows = np.hstack([vehicle.M[body], vehicle.C[body], vehicle.K[body]])
    return ((weights @ rows)[None, :],)


def _body_rows(problem) -> VehicleRows:
    """The body combination's rows for the problem's free vehicle values, by linearity
    (DataError unless a half car; ConfigError for a value that does not enter linearly)."""
    space = problem.space
    body_constraint_rows(problem.vehicle)
    try:
        return VehicleRows(
            lambda values: build_vehicle(space.vehicle_config(values)),
            {n: getattr(problem.model.vehicle, n) for n in space.vehicle_names},
            rows=body_constraint_rows,
        )
    except ValueError as exc:
        raise ConfigError(f"body equation: {exc}; set [inference] body_equation = 'off'") from None


def _entering(rows: VehicleRows) -> list[str]:
    """The free values whose change moves the body combination."""
    return [n for n in rows.names if np.any(rows.slopes[n][0] != 0.0)]


def body_parameters(problem) -> tuple[str, ...]:
    """The free vehicle parameters that enter the body combination (empty when none do)."""
    if not problem.space.vehicle_names:
        return ()
    try:
        return tuple(_entering(_body_rows(problem)))
    except DataError:
        return ()


class BodyEquation:
    """Q and logdet of the body residual b for a batch of parameter sets (unit noise).

    b is linear in the free values, b = S^T w with w = (1, changes from nominal): so is its
    whitened form, and with the noise factor held at one reference vehicle Q = w^T G w with
    G the Gram matrix of the whitened signals, a few multiply-adds per set. The reference is
    the body equation's own estimate of the suspension (generalised least squares, refined
    twice), where the posterior concentrates; `exact=True` refactorises for every set.
    """

    def __init__(self, problem, exact: bool = False, channel_scales: np.ndarray | None = None):
        """channel_scales: the noise sd of each vehicle channel relative to sigma (default
        ones: the same white noise on every channel)."""
        self._rows = _body_rows(problem)
        motion = problem._motion  # (3 n_dof, n_steps): [z''; z'; z] by channel
        self.n_dof = problem.vehicle.n_dof
        self.n = motion.shape[1]
        scales = np.ones(self.n_dof) if channel_scales is None else channel_scales
        self._scales = np.asarray(scales, float)[None, :, None]
        self.exact = exact
        # Only the free values that enter b move it: the nominal signal plus one per unit
        # change of each of them.
        self._names = _entering(self._rows)
        coefs = [self._rows.base[0][0]] + [self._rows.slopes[n][0][0] for n in self._names]
        self._signals = np.ascontiguousarray(np.stack([c @ motion for c in coefs]))
        layout = NoiseLayout(float(problem.measurement.dt), 0, 0, np.ones(1), self.n)
        self._gram = NoiseGram.build(layout)
        self.reference = dict(self._rows.nominal)
        for _ in range(3):
            self._G, self._logdet = self._whitened_gram(self.reference)
            self.reference = self._estimate()

    def _h(self, values: dict[str, np.ndarray], n_sets: int) -> np.ndarray:
        """Each set's coefficients of every channel's (a, v, z) in b, (n_sets, n_dof, 3)."""
        if values:
            (coef,) = self._rows({n: np.asarray(v, float) for n, v in values.items()})
        else:
            coef = np.broadcast_to(self._rows.base[0], (n_sets,) + self._rows.base[0].shape)
        # Channel c's coefficients on (a, v, z): columns c, n_dof + c, 2 n_dof + c; a channel
        # with noise sd s enters like unit noise through s times them.
        h = coef[:, 0].reshape(n_sets, 3, self.n_dof).transpose(0, 2, 1) * self._scales
        return np.ascontiguousarray(h)

    def _weights(self, values: dict[str, np.ndarray], n_sets: int) -> np.ndarray:
        w = np.ones((n_sets, 1 + len(self._names)))
        for j, name in enumerate(self._names):
            w[:, 1 + j] = np.asarray(values[name], float) - self._rows.nominal[name]
        return w

    def _mahalanobis(self, b: np.ndarray, h: np.ndarray):
        zeros = np.zeros((b.shape[0], 1, 3))
        Q, logdet, _ = whitened_mahalanobis_batch(self._gram, b, h, zeros, tol=STEADY_TOLERANCE)
        return Q, logdet

    def _whitened_gram(self, reference: dict[str, float]) -> tuple[np.ndarray, float]:
        """G (1 + k, 1 + k) of the signals whitened with the reference's factor (from the
        Mahalanobis terms of the signals and of their pairwise sums), and its logdet."""
        S = self._signals
        k = S.shape[0]
        pairs = [(i, j) for i in range(k) for j in range(i + 1, k)]
        batch = np.vstack([S] + [S[i] + S[j] for i, j in pairs]) if pairs else S
        values = {n: np.full(batch.shape[0], v) for n, v in reference.items()}
        Q, logdet = self._mahalanobis(batch, self._h(values, batch.shape[0]))
        G = np.diag(Q[:k])
        for (i, j), q in zip(pairs, Q[k:], strict=True):
            G[i, j] = G[j, i] = 0.5 * (q - Q[i] - Q[j])
        return G, float(logdet[0])

    def _estimate(self) -> dict[str, float]:
        """The free values that minimise w^T G w (the body equation alone), or the current
        reference where that is not a physical vehicle."""
        out = dict(self.reference)
        if not self._names:
            return out
        G = self._G
        try:
            change = np.linalg.solve(G[1:, 1:], -G[1:, 0])
        except np.linalg.LinAlgError:  # b does not separate the free values: keep the reference
            return out
        for name, d in zip(self._names, change, strict=True):
            out[name] = self._rows.nominal[name] + float(d)
        return out if all(v > 0 for v in out.values()) else dict(self.reference)

    def log_density(self, values: dict[str, float], channel_scales: np.ndarray) -> float:
        """log L of b for one vehicle (physical values of the free ones) under the given
        noise sd per channel (m/s^2), by the exact factorisation (for estimating the sds)."""
        one = {n: np.array([float(values[n])]) for n in self._rows.names}
        h = self._h(one, 1) * np.asarray(channel_scales, float)[None, :, None]
        Q, logdet = self._mahalanobis(self._weights(one, 1) @ self._signals, h)
        return float(-0.5 * (Q[0] + logdet[0] + self.n * np.log(2.0 * np.pi)))

    def terms(self, physical_vehicle: dict[str, np.ndarray], n_sets: int):
        """(Q, logdet) of b for the physical vehicle values of a batch (n_sets each)."""
        values = {n: physical_vehicle[n] for n in self._rows.names}
        w = self._weights(values, n_sets)
        if self.exact:
            return self._mahalanobis(w @ self._signals, self._h(values, n_sets))
        Q = np.einsum("si,ij,sj->s", w, self._G, w)
        return Q, np.full(n_sets, self._logdet)


class WithBodyEquation(Likelihood):
    """A whitened likelihood times that of the body residual, under one noise scale sigma."""

    def __init__(self, base: Likelihood, problem):
        if base.kind != "whitened":
            raise ConfigError(
                f"body equation: needs the whitened likelihood (got {base.kind!r}); set "
                "[inference] body_equation = 'off'"
            )
        super().__init__(problem, base.sigma)
        self.base = base
        self.kind = base.kind
        self.sigma_units = base.sigma_units
        self.body = BodyEquation(problem, channel_scales=getattr(base, "channel_scales", None))

    def terms(self, theta):
        theta = np.atleast_2d(theta)
        Q, logdet, n = self.base.terms(theta)
        phys = self.problem.space.physical(theta)
        Qb, logdet_b = self.body.terms(phys.vehicle, theta.shape[0])
        Qb[~phys.valid] = np.inf
        return Q + Qb, logdet + logdet_b, n + self.body.n

    def describe(self) -> str:
        return f"{self.base.describe()}, with the body equation"


def with_body_equation(likelihood: Likelihood, problem, mode: str) -> Likelihood:
    """The likelihood with the body residual where `mode` (`BODY_EQUATION`) asks for it:
    'auto' adds it when the likelihood is whitened and a free parameter enters the body."""
    if mode == "off" or (
        mode == "auto" and (likelihood.kind != "whitened" or not body_parameters(problem))
    ):
        return likelihood
    return WithBodyEquation(likelihood, problem)
