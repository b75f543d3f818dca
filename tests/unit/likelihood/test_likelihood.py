"""The likelihoods against independent references: a dense Gaussian built from the inverse
map's linear algebra, Monte Carlo through the real map, and grid posteriors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from vbi_bayes.config import load_model, model_to_dict, parse_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood import make_likelihood
from vbi_bayes.likelihood.whitened import WhitenedLikelihood, WhitenedNoiseModel
from vbi_bayes.noise.banded import STEADY_TOLERANCE, whitened_mahalanobis_batch
from vbi_bayes.noise.kalman import KalmanNoiseModel
from vbi_bayes.posterior.build import build_posterior
from vbi_bayes.posterior.calibration import coverage_study
from vbi_bayes.posterior.settings import InferenceSettings
from vbi_bayes.simulation import simulate


@pytest.fixture(scope="module", params=[10.0, 9.7], ids=["whole-wheelbase", "fractional"])
def short_problem(request):
    """The paper scenario at dt = 10 ms: small enough for a dense covariance. At 9.7 m/s the
    wheelbase is 30.93 samples: the rear axle's road is interpolated (Lagrange taps)."""
    d = model_to_dict(load_model("paper2021"))
    d["scenario"].update(dt=0.01, duration=6.0, speed=request.param)
    m = parse_model(d)
    sim = simulate(m, warn=False)
    meas = Measurement.from_dataset(sim.to_dataset(), sim.vehicle.dof_names)
    return m, meas, InverseProblem(meas, m, ["EI", "rhoA"])


def dense_noise_map(problem: InverseProblem) -> np.ndarray:
    """L with residual noise = L (stacked channel noises): trapezoid matrices, no recursion."""
    meas, veh = problem.measurement, problem.vehicle
    nt, dt = meas.n_steps, meas.dt
    T = np.zeros((nt, nt))
    for k in range(1, nt):
        T[k] = T[k - 1]
        T[k, k - 1] += dt / 2
        T[k, k] += dt / 2
    L = np.zeros((problem.x.size, 4 * nt))
    for i, sign in ((0, 1.0), (1, -1.0)):
        j, k = veh.contact_dof[i], veh.contact_k[i]
        U = np.hstack(
            [veh.M[j, c] / k * np.eye(nt) + veh.C[j, c] / k * T + veh.K[j, c] / k * T @ T
             for c in range(4)]
        )  # fmt: skip
        idx, w = problem.sample_index[i], problem.sample_weight[i]
        for t in range(w.shape[1]):
            L += sign * w[:, t : t + 1] * U[np.minimum(idx + t, nt - 1)]
    return L


def test_kalman_equals_dense_gaussian(short_problem):
    _, _, problem = short_problem
    S = dense_noise_map(problem) @ dense_noise_map(problem).T
    rng = np.random.default_rng(1)
    e = rng.normal(size=(3, S.shape[0])) @ np.linalg.cholesky(S).T
    model = WhitenedNoiseModel(problem, problem.vehicle)
    mine = -0.5 * model.mahalanobis(e) - 0.5 * model.logdet - 0.5 * S.shape[0] * np.log(2 * np.pi)
    ref = multivariate_normal(np.zeros(S.shape[0]), S).logpdf(e)
    np.testing.assert_allclose(mine, ref, rtol=1e-10)


def test_conditioning_on_fixed_part_is_exact(short_problem):
    _, _, problem = short_problem
    model = WhitenedNoiseModel(problem, problem.vehicle)
    rng = np.random.default_rng(2)
    e = rng.normal(size=(4, problem.x.size)) * 1e-6
    pts = problem.bridge_points
    fixed = e[0]
    e[:, : pts[0]] = fixed[: pts[0]]
    e[:, pts[-1] + 1 :] = fixed[pts[-1] + 1 :]
    full = model.mahalanobis(e)
    model.condition_on(fixed, int(pts[0]), int(pts[-1]) + 1)
    np.testing.assert_allclose(model.mahalanobis(e), full, rtol=1e-9)


def test_banded_filter_equals_kalman_reference(short_problem):
    """The banded recursion on second differences gives the Kalman filter's Q and logdet to
    round-off, for whole and partial groups of sets, with and without the conditioning."""
    _, _, problem = short_problem
    rng = np.random.default_rng(3)
    e = problem.residual(1.0 + 0.02 * rng.standard_normal((19, 2)))
    e += 1e-6 * rng.standard_normal(e.shape)
    ref, new = (
        KalmanNoiseModel(problem, problem.vehicle),
        WhitenedNoiseModel(problem, problem.vehicle),
    )
    assert abs(new.logdet / ref.logdet - 1.0) < 1e-12
    q_ref = ref.mahalanobis(e)
    rel = np.max(np.abs(new.mahalanobis(e) / q_ref - 1.0))
    pts = problem.bridge_points
    g0, g1 = int(pts[0]), int(pts[-1]) + 1
    fixed = e[0].copy()
    e[:, :g0], e[:, g1:] = fixed[:g0], fixed[g1:]
    new.condition_on(fixed, g0, g1)
    rel_split = np.max(np.abs(new.stretch_mahalanobis(e[:, g0:g1]) / ref.mahalanobis(e) - 1.0))
    print(f"banded vs Kalman: Q {rel:.1e}, conditioned {rel_split:.1e} (relative)")
    assert rel < 1e-10 and rel_split < 1e-9


def test_whitened_likelihood_equals_kalman_on_the_paper_grid():
    """End to end on the paper problem (dt = 1 ms, 7700 grid points): the fast path (bridge
    residual only, conditioned banded filter) against the full residual through the Kalman
    filter."""
    d = model_to_dict(load_model("paper2021"))
    d["measurement"]["noise_percent"] = 0.01
    m = parse_model(d)
    sim = simulate(m, warn=False)
    problem = InverseProblem(Measurement.from_dataset(sim.to_dataset(), sim.vehicle.dof_names),
                             m, ["EI", "rhoA"])  # fmt: skip
    theta = 1.0 + 0.01 * np.random.default_rng(4).standard_normal((20, 2))
    theta[3] = [-1.0, 1.0]  # non-physical: -inf
    lik = make_likelihood("whitened", problem, sigma=2e-5)
    ref = KalmanNoiseModel(problem, problem.vehicle)
    e = problem.residual(theta)
    n = problem.x.size
    q = ref.mahalanobis(np.nan_to_num(e))
    expected = (
        -0.5 * q / 2e-5**2 - n * np.log(2e-5) - 0.5 * ref.logdet - 0.5 * n * np.log(2 * np.pi)
    )
    got = lik(theta)
    assert got[3] == -np.inf
    ok = np.arange(20) != 3
    diff = np.max(np.abs(got[ok] - expected[ok]))
    print(
        f"whitened log-likelihood vs Kalman on the full residual: {diff:.1e} of "
        f"{np.abs(expected[ok]).max():.3g}"
    )
    assert diff < 1e-10 * np.abs(expected[ok]).max()


@pytest.mark.parametrize("speed", [10.0, 9.7])
def test_vehicle_free_noise_factor_against_a_kalman_filter_per_vehicle(speed):
    """Vehicle parameters free: the per-set banded factorisation (frozen in its steady state)
    against an exact Kalman filter built for each vehicle, on the paper grid."""
    d = model_to_dict(load_model("paper2021"))
    d["scenario"]["speed"] = speed
    d["measurement"]["noise_percent"] = 0.01
    m = parse_model(d)
    sim = simulate(m, warn=False)
    meas = Measurement.from_dataset(sim.to_dataset(), sim.vehicle.dof_names)
    problem = InverseProblem(meas, m, ["EI", "rhoA", "k_s1", "c_s2", "m_u2", "k_u1"])
    theta = np.random.default_rng(6).uniform(0.9, 1.1, size=(10, 6))
    theta[2, 3] = -1.0  # a negative damping: -inf
    fast = WhitenedLikelihood(problem)(theta)
    exact = WhitenedLikelihood(problem, exact_vehicle_noise=True)(theta)
    assert fast[2] == exact[2] == -np.inf
    ok = np.isfinite(exact)
    diff = np.max(np.abs(fast[ok] - exact[ok]))
    print(
        f"v = {speed}: vehicle-free log-likelihood, banded (tol {STEADY_TOLERANCE:g}) vs "
        f"Kalman per vehicle: {diff:.1e} of {np.abs(exact[ok]).max():.3g}"
    )
    assert diff < 1e-2
    # The vehicle matters far more than that.
    nominal = problem.space.nominal()
    shifted = WhitenedLikelihood(problem)(np.vstack([nominal, nominal * [1, 1, 1.1, 1, 1, 1]]))
    assert abs(shifted[1] - shifted[0]) > 1e3 * 1e-2


def test_vehicle_free_residual_off_the_bridge_is_formed_in_the_kernel():
    """The vehicle-free filter forms the residual off the bridge from the vehicle terms
    (`InverseProblem.vehicle_free_residual`): Q and logdet bit for bit those of the same
    kernel on the whole residual of `InverseProblem.residual`, and the likelihood's log L;
    a non-physical vehicle gives -inf."""
    d = model_to_dict(load_model("paper2021"))
    d["measurement"]["noise_percent"] = 0.01
    m = parse_model(d)
    meas = Measurement.from_dataset(simulate(m, warn=False).to_dataset(), ["z_s1", "z_s2",
                                    "z_u1", "z_u2"])  # fmt: skip
    problem = InverseProblem(meas, m, ["EI", "rhoA", "c_s1", "k_u2"])
    theta = np.random.default_rng(3).uniform(0.95, 1.05, size=(5, 4))
    theta[4, 2] = -0.5  # a negative damping
    lik = WhitenedLikelihood(problem)
    phys, e_bridge, road = problem.vehicle_free_residual(theta)
    full = problem.residual(theta)
    assert np.array_equal(e_bridge[:4], full[:4, problem.bridge_points])
    coef, k, _ = problem._vehicle_rows(phys.vehicle)
    h = [coef[:4, i][:, cols] / k[:4, i, None, None] for i, cols in enumerate(lik._h_columns)]
    Q_full, ld_full, _ = whitened_mahalanobis_batch(lik._gram, full[:4], *h)
    Q, ld, frozen = whitened_mahalanobis_batch(
        lik._gram, e_bridge[:4], *h, off_bridge=(problem.bridge_column, road[:4],
                                                 problem._grid_signals),
    )  # fmt: skip
    assert np.array_equal(Q, Q_full) and np.array_equal(ld, ld_full)
    assert np.all(frozen < problem.x.size)  # the factor reached its steady state
    n = problem.x.size
    got = lik(theta)
    assert got[4] == -np.inf
    # To the freezing tolerance: the factor freezes for 8 sets together (here 5 vs 4 sets;
    # measured 3.6e-4 of 4.6e4, against 2e-3 from the exact filter).
    expected = -0.5 * n * np.log(Q) - 0.5 * ld - 0.5 * n * np.log(2 * np.pi)
    assert np.max(np.abs(got[:4] - expected)) < 1e-3


def test_noise_through_the_real_map_is_white_after_filtering(short_problem):
    """Monte Carlo: sensor noise through InverseProblem (bridge term included) whitens to unit
    variance, so the neglected bridge share of the noise is invisible."""
    m, meas, problem = short_problem
    clean = problem.residual(np.ones((1, 2)))[0]
    rng = np.random.default_rng(5)
    scale = 1e-3
    reps = []
    for _ in range(120):
        noisy = dataclasses.replace(
            meas, acceleration=meas.acceleration + scale * rng.normal(size=meas.acceleration.shape)
        )
        p = InverseProblem(noisy, m, ["EI", "rhoA"])
        reps.append((p.residual(np.ones((1, 2)))[0] - clean) / scale)
    q = WhitenedNoiseModel(problem, problem.vehicle).mahalanobis(np.array(reps)) / clean.size
    # Each q is chi^2_n / n: mean 1, sd sqrt(2/n); the mean of 120 has sd ~0.005.
    assert abs(q.mean() - 1.0) < 0.02
    assert abs(q.std() - np.sqrt(2 / clean.size)) < 0.3 * np.sqrt(2 / clean.size)


@pytest.mark.parametrize("speed", [5.3, 9.7, 12.3, 17.1, 23.9, 29.3])
def test_clean_residual_is_far_below_the_noise_at_any_speed(speed):
    """Issue 10.1: with the wheelbase a fraction of a sample, the rear road's interpolation
    error (linear: Q(truth)/n = 29 % of the 0.01 % noise variance at 9.7 m/s, 1150 % at
    23.9 m/s) stays below 1 % of that variance on clean data."""
    d = model_to_dict(load_model("paper2021"))
    d["scenario"].update(speed=speed, duration=round(60.0 / speed, 3))
    m = parse_model(d)
    sim = simulate(m, warn=False)
    ds = sim.to_dataset()
    problem = InverseProblem(Measurement.from_dataset(ds, sim.vehicle.dof_names), m, ["EI", "rhoA"])
    assert problem.sample_weight.shape[-1] > 1  # the rear axle is between samples
    Q, _, n = make_likelihood("whitened", problem).terms(np.ones((1, 2)))
    A = 1e-4 * np.abs(ds["acceleration_clean"].sel(channel=["z_u1", "z_u2"]).values).max()
    ratio = Q[0] / n / (A * A / 3.0)  # uniform noise on [-A, A] has variance A^2 / 3
    print(f"v = {speed} m/s: Q(truth)/n = {Q[0] / n:.2e} = {ratio:.1e} of the noise variance")
    assert ratio < 0.01


def test_sigma_treatments_agree_where_they_must(short_problem):
    _, _, problem = short_problem
    theta = np.array([[1.0, 1.0], [1.01, 1.0]])
    fixed = make_likelihood("iid", problem, sigma=2e-4)
    J = problem.objective(theta)
    n = problem.x.size
    expected = -J / (2 * 2e-4**2) - n * np.log(2e-4) - 0.5 * n * np.log(2 * np.pi)
    np.testing.assert_allclose(fixed(theta), expected, rtol=1e-12)
    sampled = make_likelihood("iid", problem, sigma="sample")
    np.testing.assert_allclose(sampled(np.c_[theta, [2e-4, 2e-4]]), fixed(theta), rtol=1e-12)
    marginal = make_likelihood("iid", problem, sigma=None)
    np.testing.assert_allclose(
        marginal(theta) - marginal(theta)[0], -0.5 * n * np.log(J / J[0]), rtol=1e-9
    )
    with pytest.raises(ConfigError, match="sigma"):
        make_likelihood("iid", problem, sigma=-1.0)
    with pytest.raises(ConfigError, match="unknown likelihood"):
        make_likelihood("gauss", problem)


def test_noise_free_posterior_concentrates_at_truth():
    m = load_model("paper2021")
    ds = simulate(m, warn=False).to_dataset()
    free = ("EI_1", "EI_2", "EI_3", "EI_4", "EI_5", "EI_6", "rhoA")
    post = build_posterior(ds, m, InferenceSettings(free=free, sigma=1e-9, init="prior"))
    truth = np.ones((1, 7))
    lp0 = post.log_posterior(truth)[0]
    rng = np.random.default_rng(0)
    off = truth * (1 + 0.002 * rng.standard_normal((32, 7)))
    assert np.all(post.log_posterior(off) < lp0 - 1e3)


@pytest.mark.slow
@pytest.mark.parametrize(("kind", "minimum", "maximum"), [("whitened", 16, 20), ("iid", 0, 12)])
def test_calibration_of_90_percent_intervals(kind, minimum, maximum):
    """20 replicates (new road and noise each) at 0.01 % noise, exact 2-D grid posterior of
    (EI, rhoA): the whitened intervals cover the truth in >= 16/20, iid's do not."""
    settings = InferenceSettings(
        free=("EI", "rhoA"), likelihood=kind,
        priors={"EI": "uniform:0.5:1.5", "rhoA": "uniform:0.5:1.5"},
    )  # fmt: skip
    hits, summaries = coverage_study(load_model("paper2021"), settings, n_replicates=20)
    print(f"{kind}: 90 % intervals covered the truth in {hits.tolist()} of 20 (EI, rhoA)")
    assert np.all(hits >= minimum) and np.all(hits <= maximum)
    if kind == "whitened":
        corr = [
            np.cov(np.stack([s.grids[0].ravel(), s.grids[1].ravel()]), aweights=s.density.ravel())
            for s in summaries
        ]
        corr = [c[0, 1] / np.sqrt(c[0, 0] * c[1, 1]) for c in corr]
        print(f"median posterior correlation of EI and rhoA: {np.median(corr):.3f}")
        assert np.median(corr) > 0.9
