"""The body equation's residual: zero at the true vehicle, its noise likelihood against a dense
Gaussian, the held factor against the exact one, and when it is on."""

from __future__ import annotations

import numpy as np
import pytest

from vbi_bayes.config import QuarterCarConfig, load_model, model_to_dict, parse_model
from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood.body_equation import (
    BodyEquation,
    WithBodyEquation,
    body_constraint_rows,
    body_parameters,
)
from vbi_bayes.likelihood.whitened import WhitenedLikelihood
from vbi_bayes.physics.vehicle import build_vehicle
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.simulation import simulate

SUSPENSION = ("k_s1", "k_s2", "c_s1", "c_s2")


def _model(noise_percent: float, **vehicle: float):
    d = model_to_dict(load_model("paper2021"))
    d["scenario"].update(dt=0.01, duration=6.0)
    d["measurement"]["noise_percent"] = noise_percent
    d["vehicle"].update(vehicle)
    return parse_model(d)


def _problem(noise_percent: float, free=("EI", "rhoA", *SUSPENSION), **vehicle: float):
    """A short crossing (600 samples) whose data come from a vehicle with `vehicle` values,
    analysed under the nominal vehicle."""
    sim = simulate(_model(noise_percent, **vehicle), warn=False)
    meas = Measurement.from_dataset(sim.to_dataset(), sim.vehicle.dof_names)
    return InverseProblem(meas, _model(noise_percent), list(free))


def _physical(problem: InverseProblem, factors: np.ndarray) -> dict[str, np.ndarray]:
    theta = np.ones((factors.shape[0], len(problem.space.names)))
    for j, name in enumerate(SUSPENSION):
        theta[:, problem.space.names.index(name)] = factors[:, j]
    return problem.space.physical(theta).vehicle


def _dense_body_density(problem: InverseProblem, b: np.ndarray, coef: np.ndarray):
    """(Q, logdet) of b under unit white noise on every channel, from the dense covariance:
    b = sum_c M_c a_c + C_c v_c + K_c z_c with (v, z) the trapezoid integrals from rest."""
    nt, dt = problem.measurement.n_steps, problem.measurement.dt
    T = np.zeros((nt, nt))
    for k in range(1, nt):
        T[k] = T[k - 1]
        T[k, k - 1] += dt / 2
        T[k, k] += dt / 2
    n_dof = problem.vehicle.n_dof
    A = np.hstack([
        coef[c] * np.eye(nt) + coef[n_dof + c] * T + coef[2 * n_dof + c] * T @ T
        for c in range(n_dof)
    ])  # fmt: skip
    L = np.linalg.cholesky(A @ A.T)
    Q = np.sum(np.linalg.solve(L, b.T) ** 2, axis=0)
    return Q, 2.0 * np.sum(np.log(np.diag(L)))


def test_body_residual_is_zero_at_the_true_vehicle_only():
    """Clean data from a vehicle 8 % softer at the front: b vanishes (to round-off) for that
    vehicle, not for the nominal one, whatever the road and the engine force."""
    problem = _problem(0.0, k_s1=4500.0 * 0.92)
    body = BodyEquation(problem, exact=True)
    w_true = body._weights(_physical(problem, np.array([[0.92, 1, 1, 1]])), 1)
    w_nominal = body._weights(_physical(problem, np.ones((1, 4))), 1)
    b_true, b_nominal = w_true @ body._signals, w_nominal @ body._signals
    assert np.max(np.abs(b_true)) < 1e-9 * np.max(np.abs(b_nominal))
    assert np.max(np.abs(b_nominal)) > 1.0  # N: the front suspension's 8 % error
    # The body equation alone finds the suspension (its own least-squares estimate).
    assert body.reference["k_s1"] == pytest.approx(4500.0 * 0.92, rel=1e-8)
    assert body.reference["c_s2"] == pytest.approx(2000.0, rel=1e-8)


@pytest.mark.slow
def test_body_likelihood_equals_a_dense_gaussian():
    """Q and logdet of the body residual of noisy data, per vehicle, against the dense
    covariance of the noise through the integrators."""
    problem = _problem(0.01)
    body = BodyEquation(problem, exact=True)
    factors = np.array([[1, 1, 1, 1], [0.9, 1.1, 1.05, 0.95], [1.1, 0.9, 0.8, 1.2]])
    values = _physical(problem, factors)
    Q, logdet = body.terms(values, 3)
    b = body._weights(values, 3) @ body._signals
    h = body._h(values, 3)
    for s in range(3):
        coef = h[s].T.ravel()  # back to [M | C | K] columns
        Qd, ld = _dense_body_density(problem, b[s : s + 1], coef)
        assert Q[s] == pytest.approx(Qd[0], rel=1e-7)
        assert logdet[s] == pytest.approx(ld, abs=1e-6 * abs(ld))


def test_held_factor_is_exact_where_the_posterior_is():
    """The factor held at the body equation's own estimate: log L within a few hundredths
    of the per-set factorisation for suspensions within 0.1 % of it, against a log L that
    moves by tens there (600 samples)."""
    problem = _problem(0.01)
    held, exact = BodyEquation(problem), BodyEquation(problem, exact=True)
    ref = np.array([[held.reference[n] / getattr(problem.model.vehicle, n) for n in SUSPENSION]])
    factors = ref * (1 + 1e-3 * np.random.default_rng(3).standard_normal((32, 4)))
    values = _physical(problem, factors)
    n = held.n

    def log_l(q, ld):
        return -0.5 * n * np.log(q) - 0.5 * ld

    a, b = log_l(*held.terms(values, 32)), log_l(*exact.terms(values, 32))
    d = a - b
    print(
        f"held factor: log L within {np.max(np.abs(d - d.mean())):.1e} (after a constant "
        f"{d.mean():.1e}) over a spread of {np.ptp(b):.0f}"
    )
    assert np.max(np.abs(d - d.mean())) < 0.03
    assert np.ptp(b) > 30.0


def test_body_equation_is_on_where_it_informs_the_posterior():
    """auto: on with a suspension parameter free, off with the bridge only or only the tyres
    and unsprung masses free (they do not enter the body); 'on' needs the whitened
    likelihood; a vehicle without two body DOFs has no body equation."""
    problem = _problem(0.01)
    assert body_parameters(problem) == SUSPENSION
    assert body_parameters(_problem(0.01, free=("EI", "rhoA", "k_u1", "m_u2"))) == ()
    sim = simulate(_model(0.01), warn=False)
    ds = sim.to_dataset()
    model = _model(0.01)

    def kind(**kw):
        return type(build_posterior(ds, model, InferenceSettings(**kw)).likelihood)

    assert kind(free=("EI", "rhoA")) is WhitenedLikelihood
    assert kind(free=("EI", "rhoA", "k_s1")) is WithBodyEquation
    assert kind(free=("EI", "rhoA", "k_s1"), body_equation="off") is WhitenedLikelihood
    assert kind(free=("EI", "rhoA"), body_equation="on") is WithBodyEquation
    with pytest.raises(ConfigError, match="body_equation = 'on' needs the whitened"):
        InferenceSettings(likelihood="iid", body_equation="on").validate()
    with pytest.raises(ConfigError, match="body_equation: unknown 'yes'"):
        InferenceSettings(body_equation="yes").validate()
    # Only a vehicle with two body DOFs has a combination free of the engine force.
    quarter = build_vehicle(QuarterCarConfig(m_s=9e3, m_u=500.0, c_s=2e3, k_s=4.5e3, k_u=6e4))
    with pytest.raises(DataError, match="quarter_car has 1 body DOF"):
        body_constraint_rows(quarter)
