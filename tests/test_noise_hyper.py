"""Unknown noise: per-channel sds and AR(1) coefficients in the simulator and as the whitened
likelihood's hyper-parameters, against the dense Gaussian of the written-out noise map."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from noise_fixtures import dense_noise_covariance

from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.inference.noise_hyper import (
    NoiseHyperLikelihood,
    PluginNoiseLikelihood,
    noise_parameter_names,
)
from vbi_bayes.inference.varying_noise import VaryingKalmanNoiseModel
from vbi_bayes.physics.vehicle import build_vehicle
from vbi_bayes.simulate import measurement_noise, simulate

SCALES = np.array([1.0, 2.0, 0.5, 1.5])
PHI = np.array([0.9, 0.5, 0.8, 0.3])


@pytest.fixture(scope="module")
def coarse():
    """A short, coarse crossing (dt = 4 ms; 9.7 m/s: a fractional wheelbase)."""
    model = load_model(
        "paper2021", ["scenario.speed=9.7", "scenario.duration=5.0", "scenario.dt=0.004"]
    )
    ds = simulate(model, warn=False).to_dataset()
    return InverseProblem(Measurement.from_dataset(ds, list(ds["channel"].values)), model,
                          ["EI", "rhoA"])  # fmt: skip


@pytest.mark.parametrize("phi", [None, PHI])
def test_channel_and_ar1_noise_filter_equals_the_dense_gaussian(coarse, phi):
    p = coarse
    L = np.linalg.cholesky(dense_noise_covariance(p, SCALES, phi))
    e = np.random.default_rng(2).standard_normal((3, p.x.size)) @ L.T
    Q_dense = np.sum(scipy.linalg.solve_triangular(L, e.T, lower=True) ** 2, axis=0)
    kalman = VaryingKalmanNoiseModel(p, p.vehicle, SCALES, phi)
    np.testing.assert_allclose(kalman.mahalanobis(e), Q_dense, rtol=1e-8)
    assert abs(kalman.logdet - 2 * np.sum(np.log(np.diag(L)))) < 1e-8 * abs(kalman.logdet)


def test_hyper_likelihood_is_the_dense_log_density(coarse):
    p = coarse
    lik = NoiseHyperLikelihood(p, "ar1")
    assert lik.names == ("EI", "rhoA", *noise_parameter_names(p.vehicle, "ar1"))
    assert lik.noise_names[:2] == ("sigma_z_s1", "sigma_z_s2")
    sd = 1e-4 * SCALES
    theta = np.r_[1.1, 0.95, sd, PHI]
    e = p.residual(theta[None, :2])[0]
    C = dense_noise_covariance(p, sd, PHI)
    sign, logdet = np.linalg.slogdet(C)
    dense = -0.5 * (e @ np.linalg.solve(C, e) + logdet + e.size * np.log(2 * np.pi))
    out = lik(np.stack([theta, np.r_[theta[:-1], 1.0]]))
    assert out[0] == pytest.approx(dense, rel=1e-9)
    assert out[1] == -np.inf  # phi = 1 is outside the domain
    plugin = PluginNoiseLikelihood(lik, theta[2:])
    assert plugin.names == ("EI", "rhoA")
    assert plugin(theta[None, :2])[0] == out[0]


def test_simulated_noise_has_the_asked_scales_and_memory():
    model = load_model("paper2021")
    vehicle = build_vehicle(model.vehicle)
    clean = np.zeros((200_000, 4))
    clean[0, 2] = 100.0  # A = 1 % of this at 1 % noise
    w = measurement_noise(clean, vehicle, 1.0, "gaussian", 3, tuple(SCALES), 0.9)
    np.testing.assert_allclose(w.std(axis=0), SCALES, rtol=0.03)
    lag1 = np.sum(w[1:] * w[:-1], axis=0) / np.sum(w * w, axis=0)
    np.testing.assert_allclose(lag1, 0.9, atol=0.01)


def test_bad_noise_options_are_config_errors():
    with pytest.raises(ConfigError, match="ar_phi"):
        load_model("paper2021", ["measurement.ar_phi=1.0"])
    with pytest.raises(ConfigError, match="channel_scales"):
        load_model("paper2021", ["measurement.channel_scales=[1.0, -2.0]"])
    model = load_model("paper2021", ["measurement.channel_scales=[1.0, 2.0]"])
    with pytest.raises(ConfigError, match="channel_scales: 2 values"):
        simulate(model, warn=False).measure()


def test_inference_noise_model_builds_the_plugin_posterior():
    import dataclasses

    from vbi_bayes.inference.posterior import InferenceSettings, build_posterior

    model = load_model(
        "paper2021",
        ["scenario.duration=5.0", "scenario.dt=0.004", "measurement.noise_percent=0.01",
         "measurement.channel_scales=[1.0, 2.0, 0.5, 1.5]"],
    )  # fmt: skip
    ds = simulate(model, warn=False).to_dataset()
    post = build_posterior(ds, dataclasses.replace(model, inference={"noise_model": "channels"}))
    assert isinstance(post.likelihood, PluginNoiseLikelihood)
    assert post.names == ("EI", "rhoA")
    hyper = post.likelihood.hyper_likelihood
    at_estimate = post.likelihood(np.ones((1, 2)))[0]
    at_start = hyper(np.r_[1.0, 1.0, np.full(4, 1e-4)][None])[0]
    assert np.isfinite(at_estimate) and at_estimate > at_start  # the estimate is an optimum
    with pytest.raises(ConfigError, match="noise_model"):
        InferenceSettings(likelihood="iid", noise_model="ar1").validate()
    with pytest.raises(ConfigError, match="noise_model: unknown"):
        InferenceSettings(noise_model="pink").validate()
