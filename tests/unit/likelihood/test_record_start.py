"""Records that start mid-drive (`[scenario] record_start`, docs/model.md sections 8a, 9a): the
simulator's record window, the inverse map's unknown initial states and their exact
marginalisation in the whitened likelihood against a dense Gaussian reference."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from noise_fixtures import dense_noise_covariance

from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood import make_likelihood
from vbi_bayes.noise.kalman import KalmanNoiseModel
from vbi_bayes.simulation import noise_amplitude, simulate

COARSE = ["scenario.dt=0.004", "scenario.duration=6.0"]


@pytest.fixture(scope="module")
def record():
    """A coarse crossing recorded from -5 m (dt = 4 ms: the dense reference fits in memory),
    with 0.01 % Gaussian noise, and the same drive recorded from x0 (-20 m)."""
    model = load_model("paper2021", [*COARSE, "scenario.record_start=-5.0"])
    sim = simulate(model, warn=False)
    m = dataclasses.replace(model.measurement, noise_percent=0.01, noise_kind="gaussian", seed=3)
    full = simulate(load_model("paper2021", COARSE), warn=False)
    return model, sim, sim.to_dataset(m), full


def problem(ds, model, names=("EI", "rhoA"), **kw):
    meas = Measurement.from_dataset(ds, list(ds["channel"].values))
    return InverseProblem(meas, model, list(names), **kw)


def test_the_record_is_the_drive_from_record_start(record):
    model, sim, ds, full = record
    k0 = int(np.searchsorted(full.axle_position[:, 0], -5.0 - 1e-9))
    assert ds.attrs["x0"] == pytest.approx(full.axle_position[k0, 0])
    assert ds.attrs["x0"] >= -5.0 > full.axle_position[k0 - 1, 0]
    assert ds.attrs["initial_state"] == "unknown" and ds.attrs["record_start"] == -5.0
    assert ds.attrs["record_start_time"] == pytest.approx(k0 * 0.004)
    assert float(ds["time"][0]) == 0.0 and ds.sizes["time"] == full.time.size - k0
    # the same drive, only cut: the vehicle is in motion at the record's first sample
    np.testing.assert_array_equal(ds["acceleration_clean"].values, full.acceleration_clean[k0:])
    np.testing.assert_array_equal(ds["displacement_clean"].values, full.response.z[k0:])
    assert np.max(np.abs(full.response.z_dot[k0])) > 1e-3  # m/s: not at rest
    assert np.all(full.response.y[: k0 + 1] == 0.0)  # the bridge is at rest when it starts


@pytest.mark.parametrize(
    "override, match",
    [
        ("scenario.record_start=0.5", "before the bridge"),
        ("scenario.record_start=-17.0", "taper_length"),
        ("scenario.record_start=-10.0,scenario.duration=0.5", "two samples"),
    ],
)
def test_bad_record_start_is_one_line_naming_the_key(override, match):
    model = load_model("paper2021", [*COARSE, *override.split(",")])
    with pytest.raises(ConfigError, match=match) as err:
        simulate(model, warn=False)
    assert "[scenario] record_start" in str(err.value) and "\n" not in str(err.value)


def test_damped_tyres_are_refused_mid_drive(record):
    model, _, ds, _ = record
    damped = load_model("paper2021", [*COARSE, "vehicle.c_u1=1000", "vehicle.c_u2=1000"])
    with pytest.raises(DataError, match="spring-only tyres"):
        problem(ds, damped)


def test_rigid_states_leave_the_residual_and_the_basis_is_their_complement(record):
    """The lifted vehicle and the vehicle on a tilted road change R_1 - R_2 by nothing (the
    reason they are left out); the data determine each of the other six states (whitened
    columns of full rank, the smallest singular value ~1: each to about its unit or better)."""
    model, sim, ds, _ = record
    sd = noise_amplitude(sim.acceleration_clean, sim.vehicle, 0.01)
    p = problem(ds, model)
    theta = np.array([[1.0, 1.0], [1.3, 0.8]])
    e = p.residual(theta)
    wb, v = sim.vehicle.axle_offsets[1], p.measurement.speed
    for v0, z0 in [(np.zeros(4), np.ones(4)), (v * np.ones(4), -np.array([0.0, wb, 0.0, wb]))]:
        m = dataclasses.replace(p.measurement, initial_motion=(v0, z0))
        change = InverseProblem(m, model, ["EI", "rhoA"]).residual(theta) - e
        assert np.max(np.abs(change)) < 1e-12  # m, against columns of 1e-1..1e1 m
    D = p.initial_state_columns(theta, e)
    assert D.shape == (2, p.x.size, 6) and p.n_unloaded_states == 2
    # the states that move body and wheel of an axle together load no bridge: theta-free
    for q in p._initial_state_problems[:2]:
        assert np.max(np.abs(np.diff(q.residual(theta) - e, axis=0))) < 1e-12
    white = make_likelihood("whitened", p, sigma=float(sd))._nominal.innovations(D[0].T) / sd
    s = np.linalg.svd(white, compute_uv=False)
    assert s[-1] > 0.1, s  # measured: 4.3e6 .. 1.2 (the weakest: about its unit)


def _dense_marginal(p_ref, e, basis_problems, theta, cov):
    """log of the Gaussian N(e + D gamma; 0, cov) integrated over gamma (flat): D from the
    reference solver's map with each basis state added, Schur complement by Cholesky."""
    D = np.stack([q.residual(theta)[0] - e for q in basis_problems], axis=-1)
    L = np.linalg.cholesky(cov)
    w = np.linalg.solve(L, e)
    WD = np.linalg.solve(L, D)
    # Q = w^T w - b^T A^-1 b and log det A, A = WD^T WD, b = WD^T w, through the QR of WD
    # (A's condition number is ~1e13 here: its normal equations lose digits)
    q, R = np.linalg.qr(WD)
    rest = w - q @ (q.T @ w)
    Q = rest @ rest
    logdet = 2 * np.sum(np.log(np.diag(L))) + 2 * np.sum(np.log(np.abs(np.diag(R))))
    return -0.5 * (Q + logdet + (e.size - D.shape[1]) * np.log(2 * np.pi))


@pytest.mark.slow  # the reference solver's 7 maps and a dense 1044 x 1044 Cholesky: ~6 s
def test_marginal_likelihood_is_the_dense_gaussian_with_the_states_integrated_out(record):
    model, _, ds, _ = record
    p = problem(ds, model)
    lik = make_likelihood("whitened", p, sigma=1.0)
    ref = problem(ds, model, solver="reference")
    n_dof = p.vehicle.n_dof
    basis = [
        InverseProblem(dataclasses.replace(ref.measurement, initial_state="rest",
                                           initial_motion=(b[:n_dof], b[n_dof:])),
                       model, ["EI", "rhoA"], solver="reference")
        for b in p.initial_state_basis.T
    ]  # fmt: skip
    cov = dense_noise_covariance(p)
    for theta in ([1.0, 1.0], [1.05, 0.97]):
        th = np.array([theta])
        e = ref.residual(th)[0]
        dense = _dense_marginal(ref, e, basis, th, cov)
        ours = float(lik(th)[0])
        # measured: 1e-15 relative (log L = 3715 with sigma = 1 m/s^2)
        assert ours == pytest.approx(dense, rel=1e-8, abs=1e-8 * abs(dense))


def test_kalman_reference_innovations_whiten_like_the_banded_factor(record):
    model, _, ds, _ = record
    p = problem(ds, model)
    lik = make_likelihood("whitened", p, sigma=1.0)
    e = np.random.default_rng(0).standard_normal((2, p.x.size))
    kal = KalmanNoiseModel(p, p.vehicle)
    a, b = kal.innovations(e), lik._nominal.innovations(e)
    np.testing.assert_allclose(np.sum(a**2, 1), kal.mahalanobis(e), rtol=1e-10)
    np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-7 * np.max(np.abs(a)))


def test_ignoring_the_initial_state_misfits_and_marginalising_it_whitens(record):
    """On the noisy record, Q / (n sigma^2) at the truth: ~1 with the states marginalised,
    orders of magnitude above 1 when the map integrates from rest (today's map)."""
    model, sim, ds, _ = record
    sd = noise_amplitude(sim.acceleration_clean, sim.vehicle, 0.01)
    th = np.ones((1, 2))
    p = problem(ds, model)
    Q, _, n = make_likelihood("whitened", p, sigma=float(sd)).terms(th)
    rest = InverseProblem(dataclasses.replace(p.measurement, initial_state="rest"), model,
                          ["EI", "rhoA"])  # fmt: skip
    Q0, _, n0 = make_likelihood("whitened", rest, sigma=float(sd)).terms(th)
    assert n == n0 - 6
    # measured (seed 3): 1.02 and 1.5e5; chi^2_n / n with n ~ 1000 has sd 0.045
    assert abs(Q[0] / n / sd**2 - 1.0) < 0.2
    assert Q0[0] / n0 / sd**2 > 1e3


def test_posterior_marginalises_by_default_and_refuses_what_does_not(record):
    from vbi_bayes.posterior.build import build_posterior
    from vbi_bayes.posterior.settings import InferenceSettings

    model, _, ds, _ = record
    post = build_posterior(ds, model, InferenceSettings(free=("EI", "rhoA")))
    assert post.likelihood.initial_state_unknown
    for bad in ({"likelihood": "iid"}, {"noise_model": "channels"}):
        with pytest.raises(ConfigError, match="starts mid-drive") as err:
            build_posterior(ds, model, InferenceSettings(free=("EI", "rhoA"), **bad))
        assert "\n" not in str(err.value)


@pytest.mark.slow  # plain-numpy innovations of the time-varying filter: 10..45 s here
def test_a_varying_speed_record_mid_drive_whitens_the_noise():
    """12 -> 8 m/s, recorded from -5 m: the time-varying filter's innovations, 7 states (only
    the lift leaves R_1 - R_2 alone), Q / (n sd^2) at the truth near 1."""
    model = load_model("paper2021", [*COARSE, "scenario.speed=12", "scenario.acceleration=-0.5",
                                     "scenario.record_start=-5.0"])  # fmt: skip
    sim = simulate(model, warn=False)
    m = dataclasses.replace(model.measurement, noise_percent=0.01, noise_kind="gaussian", seed=2)
    ds = sim.to_dataset(m)
    assert "x_front" in ds and float(ds["x_front"][0]) == ds.attrs["x0"] >= -5.0
    sd = noise_amplitude(sim.acceleration_clean, sim.vehicle, 0.01)
    p = problem(ds, model)
    assert p.initial_state_basis.shape == (8, 7) and p.n_unloaded_states == 3
    Q, _, n = make_likelihood("whitened", p, sigma=float(sd)).terms(np.ones((1, 2)))
    # measured: 0.954 with n = 1084 (chi^2_n / n has sd 0.043)
    assert abs(Q[0] / n / sd**2 - 1.0) < 0.2
