"""The whitened likelihood through a damped tyre (docs/model.md section 9): exact.

The sensor noise reaches each input profile through the tyre filter (IIR), whose state joins
the Kalman state space of the residual's noise (`noise.kalman`); the likelihood runs the
time-varying filter of `noise.varying`. The reference is brute force: unit noise on each
channel and sample pushed through the inverse map's own steps (Newmark integration, contact
rows, tyre filter, resampling onto the grid) numerically, one impulse at a time, gives the
matrix L of the residual's noise, and the log-density under L L^T must match to 1e-8 (relative).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from vbi_bayes.config import load_model, model_to_dict, parse_model
from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood import make_likelihood
from vbi_bayes.likelihood.whitened import WhitenedLikelihood
from vbi_bayes.noise.banded import BandedNoiseModel
from vbi_bayes.noise.varying import VaryingKalmanNoiseModel
from vbi_bayes.physics.newmark import integrate_acceleration, tyre_filter
from vbi_bayes.simulation import simulate


def damped_model(speed=10.0, c1=1000.0, c2=1500.0, dt=0.01, duration=6.0, noise=0.0):
    d = model_to_dict(load_model("paper2021"))
    d["scenario"].update(dt=dt, duration=duration, speed=speed)
    d["vehicle"].update(c_u1=c1, c_u2=c2)
    d["measurement"]["noise_percent"] = noise
    return parse_model(d)


@pytest.fixture(scope="module", params=[10.0, 9.7], ids=["whole-wheelbase", "fractional"])
def short_problem(request):
    """dt = 10 ms (tau = 16.7 and 25 ms: the tyre filters' largest poles 0.55 and 0.67), small
    enough for a dense covariance; at 9.7 m/s the rear axle's road is interpolated."""
    m = damped_model(speed=request.param)
    sim = simulate(m, warn=False)
    meas = Measurement.from_dataset(sim.to_dataset(), sim.vehicle.dof_names)
    return m, meas, InverseProblem(meas, m, ["EI", "rhoA"])


def brute_force_noise_map(problem: InverseProblem) -> np.ndarray:
    """L (n_grid, n_ch n_steps): column c n_steps + m is the grid residual's response to unit
    noise on channel c at sample m, through the inverse map's steps."""
    meas, veh = problem.measurement, problem.vehicle
    nt, dt = meas.n_steps, meas.dt
    tau = veh.tyre_time_constants
    L = np.zeros((problem.x.size, veh.n_dof * nt))
    for c in range(veh.n_dof):
        a = np.eye(nt)  # row m: unit noise at sample m
        v, z = integrate_acceleration(a, dt, axis=-1)
        u = np.stack([
            tyre_filter((veh.M[j, c] * a + veh.C[j, c] * v + veh.K[j, c] * z) / k, t, dt)
            for j, k, t in zip(veh.contact_dof, veh.contact_k, tau, strict=True)
        ], axis=1)  # fmt: skip
        grid = problem.resample(u)  # (impulse, axle, grid)
        L[:, c * nt : (c + 1) * nt] = (grid[:, 0] - grid[:, 1]).T
    return L


def test_brute_force_map_is_the_inverse_maps_own(short_problem):
    """A few columns of L against the whole InverseProblem run on impulse data."""
    m, meas, problem = short_problem
    L = brute_force_noise_map(problem)
    nt = meas.n_steps
    for c, k in ((0, 5), (2, 40), (3, 333)):
        acc = np.zeros_like(meas.acceleration)
        acc[k, c] = 1.0
        impulse = InverseProblem(Measurement(acc, meas.dt, meas.speed, meas.x0), m, ["EI"])
        e0 = impulse.bridge_inputs([impulse.vehicle])[0][0]
        np.testing.assert_allclose(L[:, c * nt + k], e0, rtol=0, atol=1e-12 * np.abs(e0).max())


def dense_log_density(L: np.ndarray, e: np.ndarray) -> np.ndarray:
    """log N(e; 0, L L^T) from the QR factor of L^T (L L^T = R^T R): L L^T has a condition
    number of 9e7 here (the tyre filter damps the noise's high frequencies), R of its square
    root, whose digits its own Cholesky factor would not keep as well."""
    R = scipy.linalg.qr(L.T, mode="economic")[1]
    w = scipy.linalg.solve_triangular(R, e.T, trans="T")
    logdet = 2.0 * np.sum(np.log(np.abs(np.diag(R))))
    return -0.5 * np.sum(w * w, axis=0) - 0.5 * logdet - 0.5 * e.shape[1] * np.log(2 * np.pi)


def test_kalman_with_tyre_state_equals_dense_gaussian(short_problem):
    _, _, problem = short_problem
    L = brute_force_noise_map(problem)
    n = L.shape[0]
    rng = np.random.default_rng(1)
    e = rng.normal(size=(3, L.shape[1])) @ L.T  # noise realisations through the map
    model = VaryingKalmanNoiseModel(problem, problem.vehicle)
    mine = -0.5 * model.mahalanobis(e) - 0.5 * model.logdet - 0.5 * n * np.log(2 * np.pi)
    ref = dense_log_density(L, e)
    print(f"\n[tyre likelihood] Kalman vs dense: {np.max(np.abs(mine / ref - 1)):.1e} (relative)")
    np.testing.assert_allclose(mine, ref, rtol=1e-8)
    # Without the tyre's state the noise model is wrong by far more than that.
    undamped = InverseProblem(problem.measurement, damped_model(problem.measurement.speed, 0, 0),
                              ["EI"])  # fmt: skip
    wrong = VaryingKalmanNoiseModel(undamped, undamped.vehicle)
    assert abs(wrong.logdet - model.logdet) > 1e-3 * abs(model.logdet)
    with pytest.raises(DataError, match="finite support"):
        BandedNoiseModel(problem, problem.vehicle)


def test_whitened_likelihood_routes_to_the_time_varying_filter(short_problem):
    _, _, problem = short_problem
    lik = make_likelihood("whitened", problem, sigma=2e-5)
    assert lik.damped_tyres and lik.varying
    theta = 1.0 + 0.01 * np.random.default_rng(4).standard_normal((6, 2))
    theta[2] = [-1.0, 1.0]
    ref = VaryingKalmanNoiseModel(problem, problem.vehicle)
    e = problem.residual(theta)
    n = problem.x.size
    q = ref.mahalanobis(np.nan_to_num(e))
    sigma = 2e-5
    expected = -0.5 * q / sigma**2 - n * np.log(sigma) - 0.5 * (ref.logdet + n * np.log(2 * np.pi))
    got = lik(theta)
    assert got[2] == -np.inf
    ok = np.arange(6) != 2
    np.testing.assert_allclose(got[ok], expected[ok], rtol=1e-12)
    # Tyre damping free (in its own unit at 0 nominal, or a multiplier here): with the Kalman
    # filter per vehicle, at the nominal values the same as held.
    free = InverseProblem(problem.measurement, problem.model, ["EI", "rhoA", "c_u1", "c_u2"])
    exact = WhitenedLikelihood(free, sigma=2e-5, exact_vehicle_noise=True)
    # (to the rounding of the profiles: the per-vehicle filter sums the rows in another order)
    np.testing.assert_allclose(exact(np.c_[theta[ok], np.ones((5, 2))]), got[ok], rtol=1e-10)
    # The default: each set banded through its own filters (`noise.tyre_banded`), the density
    # of the residual less its first grid points; differences of log L between sets as the
    # exact filter's to the information of those points (0.3 % here: 4 of 570 points).
    lik_free = make_likelihood("whitened", free, sigma=2e-5)
    assert lik_free._tyre_gram is not None
    sets = np.c_[theta[ok], 1.0 + 0.05 * np.random.default_rng(5).standard_normal((5, 2))]
    a, b = lik_free(sets), exact(sets)
    np.testing.assert_allclose(a - a[0], b - b[0], rtol=0, atol=3e-3 * np.ptp(b))


@pytest.mark.parametrize("c1, c2", [(300.0, 3000.0), (0.0, 800.0)])
def test_tyre_banded_density_equals_dense_gaussian(short_problem, c1, c2):
    """Each set's own tyre filters, banded (`noise.tyre_banded`): the density of s = (A_1 A_2
    e)[d:] against log N(s; 0, M L L^T M^T) with L the brute-force noise map of that vehicle,
    to 1e-9 (relative; measured 5e-13..2e-12), whole and fractional wheelbase, a spring-only
    front tyre among them."""
    from vbi_bayes.noise.layout import NoiseLayout, axle_coefficients
    from vbi_bayes.noise.tyre_banded import (
        TyreBandedGram,
        transformed_residual,
        tyre_banded_terms,
        tyre_taps,
    )

    _, meas, _ = short_problem
    m = damped_model(speed=meas.speed, c1=c1, c2=c2)
    sim = simulate(m, warn=False)
    meas = Measurement.from_dataset(sim.to_dataset(), sim.vehicle.dof_names)
    problem = InverseProblem(meas, m, ["EI", "rhoA"])
    L = brute_force_noise_map(problem)
    e = np.random.default_rng(2).normal(size=(3, L.shape[1])) @ L.T
    veh = problem.vehicle
    gram = TyreBandedGram.build(NoiseLayout.from_problem(problem))
    tau = np.repeat(veh.tyre_time_constants[None], 3, axis=0)
    rho, _ = tyre_taps(tau, meas.dt)
    Ls = transformed_residual(L.T, np.repeat(rho[:1], L.shape[1], axis=0), gram.dropped).T
    s = transformed_residual(e, rho, gram.dropped)
    ref = dense_log_density(Ls, s)
    _, hf, _, hr = axle_coefficients(veh)
    Q, logdet, _ = tyre_banded_terms(gram, e, np.repeat(hf[None], 3, axis=0),
                                     np.repeat(hr[None], 3, axis=0), tau, meas.dt)  # fmt: skip
    mine = -0.5 * Q - 0.5 * logdet - 0.5 * s.shape[1] * np.log(2 * np.pi)
    print(f"\n[tyre banded] c_u {c1:g}/{c2:g}: {np.max(np.abs(mine / ref - 1)):.1e} (relative)")
    np.testing.assert_allclose(mine, ref, rtol=1e-9)


@pytest.mark.slow
def test_free_tyre_damping_carries_the_filters_jacobian(monkeypatch):
    """c_u1, c_u2 free (in their own unit, the paper's spring-only nominal) on our own record
    with c_u = 1000 N s/m at 0.01 % noise: along c_u1 = c_u2 the whitened log-likelihood peaks
    within 2 % of the truth. Its log-determinant alone falls by 2 n log b0 as c_u grows (the
    map's volume, which the data's own likelihood cancels): without the Jacobian the peak runs
    past 1300."""

    d = model_to_dict(load_model("paper2021"))
    d["engine"]["amplitude"] = 0.0
    nominal = parse_model(d)
    d["vehicle"].update(c_u1=1000.0, c_u2=1000.0)
    d["measurement"].update(noise_percent=0.01, seed=11)
    sim = simulate(parse_model(d), warn=False)
    meas = Measurement.from_dataset(sim.to_dataset(), sim.vehicle.dof_names)
    problem = InverseProblem(meas, nominal, ["EI", "rhoA", "c_u1", "c_u2"])
    assert problem.space.own_unit == (False, False, True, True)
    lik = WhitenedLikelihood(problem)
    c = np.linspace(800.0, 1300.0, 21)
    theta = np.c_[np.ones((c.size, 2)), c, c]
    with_jacobian = lik(theta)
    monkeypatch.setattr(WhitenedLikelihood, "_tyre_jacobian", lambda self, vehicle: 0.0)
    without = lik(theta)
    peak, runaway = c[np.argmax(with_jacobian)], c[np.argmax(without)]
    print(f"\n[tyre likelihood] c_u free: log L peaks at {peak:.0f} N s/m (truth 1000), without "
          f"the Jacobian at {runaway:.0f}")  # fmt: skip
    assert abs(peak - 1000.0) <= 20.0
    assert runaway >= 1300.0


@pytest.mark.slow
def test_laplace_fit_with_the_tyre_damping_free_measures_the_common_damping():
    """c_u1, c_u2 free (the record of the test above): the residual pins c_u1 - c_u2 and
    hardly their common value. The Laplace fit's conditional sd of the common shift (EI, rhoA
    and the difference held) against log L measured along that shift (a quadratic over +-15
    N s/m, 31 evaluations: 6.75 N s/m, the same over +-5 and +-30): within 4 % (measured 6.54,
    3.1 %; 1.8 % before the tyre Jacobian took B's outer zero, `tyre_filter_gain`), where
    coordinate differences alone gave 0.28 (`laplace._principal_hessian`)."""
    from vbi_bayes.samplers.laplace import laplace_fit

    d = model_to_dict(load_model("paper2021"))
    d["engine"]["amplitude"] = 0.0
    nominal = parse_model(d)
    d["vehicle"].update(c_u1=1000.0, c_u2=1000.0)
    d["measurement"].update(noise_percent=0.01, seed=11)
    sim = simulate(parse_model(d), warn=False)
    meas = Measurement.from_dataset(sim.to_dataset(), sim.vehicle.dof_names)
    lik = WhitenedLikelihood(InverseProblem(meas, nominal, ["EI", "rhoA", "c_u1", "c_u2"]))
    x = np.array([1.0, 1.0, 1000.0, 1000.0])
    t = np.linspace(-15.0, 15.0, 31)
    curvature = np.polyfit(t, lik(x + np.outer(t, [0.0, 0.0, 1.0, 1.0])), 2)[0]
    measured = np.sqrt(-0.5 / curvature)
    fit = laplace_fit(lik, x, polish=False)
    v = np.array([0.0, 0.0, 1.0, 1.0])
    conditional = 1.0 / np.sqrt(v @ np.linalg.inv(fit.covariance) @ v)
    print(f"\n[tyre laplace] common c_u: conditional sd {conditional:.3f} (measured "
          f"{measured:.3f}) N s/m; marginal sd {np.sqrt(fit.covariance[2, 2]):.2f}")  # fmt: skip
    assert conditional == pytest.approx(measured, rel=0.04)


def test_multipass_carries_each_pass_tyre_jacobian_and_cross_pass_refuses(monkeypatch):
    """Two short passes (dt 10 ms) with c_u1, c_u2 free per pass: the multi-pass sum is each
    pass's whitened likelihood, its tyre filters' Jacobian included (dropping the Jacobian
    moves the sum by half the two passes' n sum_i log(b0_i / b0_i,nominal), n = 570 grid
    points less the 4 `noise.tyre_banded` leaves out: tens of nats); the cross-pass term,
    which has no such Jacobian, refuses."""
    from vbi_bayes.likelihood.cross_pass import CrossPassTerm
    from vbi_bayes.likelihood.multipass import MultiPassLikelihood
    from vbi_bayes.physics.newmark import tyre_filter_gain

    problems = []
    for speed in (10.0, 12.0):
        m = damped_model(speed=speed, c1=1000.0, c2=1000.0, noise=0.01)
        sim = simulate(m, warn=False)
        meas = Measurement.from_dataset(sim.to_dataset(), sim.vehicle.dof_names)
        problems.append(InverseProblem(meas, m, ["EI", "rhoA", "c_u1", "c_u2"]))
    mp = MultiPassLikelihood.from_problems(problems)
    assert mp.names == ("EI", "rhoA", "c_u1@1", "c_u2@1", "c_u1@2", "c_u2@2")
    # c_u1, c_u2 are multipliers here (their nominal is 1000 N s/m, not 0)
    theta = np.array([[1.0, 1.0, 1.0, 1.0, 1.0, 1.0], [1.0, 1.0, 1.2, 1.1, 0.9, 1.3]])
    alone = [WhitenedLikelihood(p)(theta[:, [0, 1, 2 + 2 * k, 3 + 2 * k]])
             for k, p in enumerate(problems)]  # fmt: skip
    np.testing.assert_allclose(mp(theta), alone[0] + alone[1], rtol=1e-12)
    with_jacobian = mp(theta)
    monkeypatch.setattr(WhitenedLikelihood, "_tyre_jacobian", lambda self, vehicle: 0.0)
    without = mp(theta)
    expected = 0.0
    for k, p in enumerate(problems):  # each pass's n sum_i log(b0_i / b0_i,nominal), halved
        n, dt = WhitenedLikelihood(p)._tyre_gram.layout.n_grid, p.measurement.dt
        tau0 = 1000.0 / p.model.vehicle.k_u1  # k_u1 = k_u2
        for h in theta[1, 2 + 2 * k : 4 + 2 * k]:
            gain = tyre_filter_gain(h * tau0, dt) / tyre_filter_gain(tau0, dt)
            expected += 0.5 * n * np.log(gain)
    assert with_jacobian[0] == pytest.approx(without[0], abs=1e-9)  # at the nominal tyre: 0
    assert with_jacobian[1] - without[1] == pytest.approx(expected, rel=1e-9)
    assert abs(expected) > 20.0
    with pytest.raises(ConfigError, match=r"cross_pass: pass 1: the tyre filter changes with "
                       r"c_u1, c_u2 free; the cross-pass term has no Jacobian"):  # fmt: skip
        CrossPassTerm(problems, [1e-4, 1e-4])


def test_tyre_jacobian_is_flat_from_small_to_large_damping():
    """The exact residual log-determinant (Kalman filter with the tyre states) less 2 n log m,
    m = `tyre_filter_gain` (the Mahler measure of the filter's numerator), is nearly the same
    from c_u = 5 to 3000 N s/m (measured: within 30 nats on 570 points, dt = 10 ms); with b0
    alone it drifts by 950, as B's cubic gets a zero near -2.3 outside the unit circle (the
    correction that let a spring-only nominal's posterior take c_u = 14 N s/m over 1000)."""
    from vbi_bayes.physics.newmark import tyre_filter_coefficients, tyre_filter_gain

    sim = simulate(damped_model(c1=1000.0, c2=1000.0), warn=False)
    meas = Measurement.from_dataset(sim.to_dataset(), sim.vehicle.dof_names)
    with_m, with_b0 = [], []
    for c in (5.0, 300.0, 3000.0):
        m = damped_model(c1=c, c2=c)
        p = InverseProblem(meas, m, ["EI"])
        logdet, n = VaryingKalmanNoiseModel(p, p.vehicle).logdet, p.x.size
        tau = c / m.vehicle.k_u1
        with_m.append(logdet - 2 * n * np.log(tyre_filter_gain(tau, meas.dt)))
        with_b0.append(logdet - 2 * n * np.log(tyre_filter_coefficients(tau, meas.dt)[0][0]))
    print(f"\n[tyre jacobian] spread over c_u 5..3000: {np.ptp(with_m):.1f} nats with m, "
          f"{np.ptp(with_b0):.1f} with b0")  # fmt: skip
    assert np.ptp(with_m) < 40.0
    assert np.ptp(with_b0) > 900.0


def test_negative_tyre_damping_is_outside_the_model_not_an_error(short_problem):
    """A set with c_u < 0 (a difference step or a proposal past the prior's bound at 0) gets
    log L = -inf like any non-physical set; it used to raise OverflowError in the tyre
    Jacobian (exp(-dt/tau) of a negative time constant). The physical sets beside it keep
    their values."""
    m, meas, _ = short_problem
    lik = WhitenedLikelihood(InverseProblem(meas, m, ["EI", "rhoA", "c_u1"]), None)
    theta = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, -1e-9], [1.0, 1.0, 0.5]])  # -1e-6 N s/m
    out = lik(theta)
    assert out[1] == -np.inf
    assert np.all(np.isfinite(out[[0, 2]]))
    # (to round-off: a batch's lane groups differ with its composition)
    np.testing.assert_allclose(out[[0, 2]], lik(theta[[0, 2]]), rtol=1e-9)
