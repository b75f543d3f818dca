"""Noise model "sensor" (white noise, offset, random-walk drift per channel): its one-input
state-space form against the covariance of the physical model, and the whitened likelihood
against the dense Gaussian of the written-out noise map."""

from __future__ import annotations

import numpy as np
import pytest
from noise_fixtures import road_noise_maps

from vbi_bayes.config import load_model
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood.noise_hyper import NoiseHyperLikelihood
from vbi_bayes.noise import get_noise_model
from vbi_bayes.noise.sensor import (
    OFFSET_PRIOR_SD,
    SensorNoiseModel,
    sensor_channel,
    sensor_covariance,
)
from vbi_bayes.noise.varying import VaryingKalmanNoiseModel
from vbi_bayes.simulation import simulate

SD = 1e-4 * np.array([1.0, 2.0, 0.5, 1.5])
WALK = 1e-6 * np.array([1.0, 3.0, 0.5, 2.0])


def channel_covariance(noise, n: int) -> np.ndarray:
    """Cov(a_j, a_k) of a `ChannelNoise` over n samples by its own recursion (s_k = A s_{k-1}
    + b w_k from s_0 ~ N(0, P)): Cov(s_j, s_k) = A^(k-j) P_j."""
    P, A, c = noise.P, noise.A, noise.c
    states = [P]
    for _ in range(n - 1):
        states.append(A @ states[-1] @ A.T + np.outer(noise.b, noise.b))
    C = np.empty((n, n))
    for j in range(n):
        M = states[j]
        for k in range(j, n):
            C[k, j] = C[j, k] = c @ M @ c
            M = A @ M
    return C


@pytest.mark.parametrize("walk", [0.0, 1e-6, 3e-4])
def test_innovations_form_has_the_covariance_of_white_plus_offset_plus_random_walk(walk):
    # walk 3e-4 > sigma 1e-4: g near 1, far from the small-drift regime
    n = 60
    exact = sensor_covariance(n, 1e-4, walk, 0.01)
    C = channel_covariance(sensor_channel(1e-4, walk, 0.01), n)
    np.testing.assert_allclose(C, exact, rtol=1e-12, atol=1e-12 * exact.max())
    with pytest.raises(ValueError, match="offset prior sd"):
        sensor_channel(1e-4, 1.0, 1e-4)  # no room for the drift's share under the prior


@pytest.fixture(scope="module")
def coarse():
    """A short, coarse crossing (dt = 4 ms; 9.7 m/s: a fractional wheelbase)."""
    model = load_model(
        "paper2021", ["scenario.speed=9.7", "scenario.duration=5.0", "scenario.dt=0.004"]
    )
    ds = simulate(model, warn=False).to_dataset()
    return InverseProblem(Measurement.from_dataset(ds, list(ds["channel"].values)), model,
                          ["EI", "rhoA"])  # fmt: skip


def dense_loglik(p, e, sd, walk, offset_sd):
    """log N(e; 0, sum_c A_c R_c A_c^T), R_c the physical covariance of channel c."""
    n = p.measurement.n_steps
    cov = sum(A @ sensor_covariance(n, sd[c], walk[c], offset_sd) @ A.T
              for axle in road_noise_maps(p) for c, A in axle)  # fmt: skip
    logdet = np.linalg.slogdet(cov)[1]
    return -0.5 * (e @ np.linalg.solve(cov, e) + logdet + e.size * np.log(2 * np.pi))


def kalman_loglik(p, e, sd, walk, offset_sd):
    noise = [sensor_channel(s, w, offset_sd) for s, w in zip(sd, walk, strict=True)]
    km = VaryingKalmanNoiseModel(p, p.vehicle, noise=noise)
    return -0.5 * (km.mahalanobis(e[None])[0] + km.logdet + km.n * np.log(2 * np.pi))


@pytest.mark.slow
def test_sensor_filter_is_the_dense_gaussian(coarse):
    """An offset prior of sd 1e-3 m/s^2 keeps the dense covariance well enough conditioned
    (1.7e11) for a reference to 1e-9; the filter is the same at any width."""
    p = coarse
    e = p.residual(np.array([[1.1, 0.95]]))[0]
    dense = dense_loglik(p, e, SD, WALK, 1e-3)
    assert kalman_loglik(p, e, SD, WALK, 1e-3) == pytest.approx(dense, rel=1e-9, abs=0)


class NarrowOffsets(SensorNoiseModel):
    """The sensor model with an offset prior of sd 1e-3 m/s^2 (its typical set scaled to fit:
    walk sigma <= offset_sd^2)."""

    offset_sd = 1e-3

    def plugin_start(self, channels, white_sd):
        return super().plugin_start(channels, 1e-4 * white_sd)


@pytest.mark.slow
def test_sampled_sensor_hyper_parameters_are_the_dense_gaussian(coarse):
    """The batched path (`hyper_filter`, gain frozen once steady) against the dense Gaussian
    (offset prior sd 1e-3) at two sets, with a set outside the domain (walk = 0); at the
    model's own offset prior against the exact filter of each set (they differ by round-off,
    up to 1.1e-8, 1.5e-4 in log L: the offsets' variance against the noise's)."""
    p = coarse
    lik = NoiseHyperLikelihood(p, NarrowOffsets())
    assert lik.noise_names == ("sigma_z_s1", "sigma_z_s2", "sigma_z_u1", "sigma_z_u2",
                               "walk_z_s1", "walk_z_s2", "walk_z_u1", "walk_z_u2")  # fmt: skip
    rows = [np.r_[1.1, 0.95, SD, WALK], np.r_[0.97, 1.04, 3 * SD[::-1], 0.1 * WALK]]
    outside = np.r_[rows[0][:-1], 0.0]
    out = lik(np.array([rows[0], outside, rows[1]]))
    assert out[1] == -np.inf
    default = NoiseHyperLikelihood(p, "sensor")(np.array(rows))
    for got, own, theta in zip(out[[0, 2]], default, rows, strict=True):
        e = p.residual(theta[None, :2])[0]
        dense = dense_loglik(p, e, theta[2:6], theta[6:], 1e-3)
        assert got == pytest.approx(dense, rel=1e-9, abs=0)
        exact = kalman_loglik(p, e, theta[2:6], theta[6:], OFFSET_PRIOR_SD)
        assert own == pytest.approx(exact, rel=3e-8, abs=0)


def test_offset_prior_width_leaves_the_likelihood_ratio_alone(coarse):
    """Between two parameter sets (log L apart by 68.5), the difference changes by 2e-3 when
    the offset prior is 3 times narrower or wider than the model's (log L itself changes by
    about 3 log 3 per step: the three offset combinations the residual sees). The change grows
    with the width (7e-4, then 1.3e-3): round-off of the covariance filter, not the prior."""
    p = coarse
    e = p.residual(np.array([[1.1, 0.95], [1.0, 1.0]]))
    ratios = [kalman_loglik(p, e[0], SD, WALK, w) - kalman_loglik(p, e[1], SD, WALK, w)
              for w in (OFFSET_PRIOR_SD / 3, OFFSET_PRIOR_SD, 3 * OFFSET_PRIOR_SD)]  # fmt: skip
    assert abs(ratios[0]) > 1.0  # the sets differ
    assert np.ptp(ratios) < 4e-3


def test_sensor_model_is_registered_with_priors_and_plugin_coordinates():
    model = get_noise_model("sensor")
    ch = ("z_u1", "z_u2")
    assert model.parameter_names(ch) == ("sigma_z_u1", "sigma_z_u2", "walk_z_u1", "walk_z_u2")
    priors = model.default_priors(ch, 2e-3)
    assert set(priors) == set(model.parameter_names(ch))
    u = model.plugin_start(ch, 2e-3)
    np.testing.assert_allclose(model.from_search(u, ch), [2e-3, 2e-3, 2e-6, 2e-6])
    assert len(model.plugin_bounds(ch, 2e-3)) == 4
    # walk x sigma above the offsets' prior variance (about): outside the domain
    rows = np.array([[1e-3, 1e-3, 1e-6, 1e-6], [1e-3, 1e-3, 1e-6, 20.0]])
    np.testing.assert_array_equal(model.in_domain(rows, ch), [True, False])


def test_a_model_that_states_a_sensor_defaults_to_the_sensor_noise_model():
    from vbi_bayes.posterior.settings import InferenceSettings

    plain = load_model("paper2021")
    assert InferenceSettings.from_model(plain).noise_model == "white"
    for key in ("noise_density=1e-5", "offset=1e-3", "drift=1e-5"):
        m = load_model("paper2021", ["measurement.noise_percent=0", f"measurement.{key}"])
        assert InferenceSettings.from_model(m).noise_model == "sensor"
    m = load_model("paper2021", ["measurement.noise_percent=0", "measurement.offset=1e-3",
                                 "inference.noise_model='white'"])  # fmt: skip
    assert InferenceSettings.from_model(m).noise_model == "white"  # stated: kept


@pytest.mark.slow
def test_sampled_sensor_posterior_knows_the_true_hyper_parameters():
    """A simulated sensor's record: sampled "sensor" hyper-parameters get their truths from the
    dataset (sigma = the white sd with the rounding's, walk = drift density x sqrt(dt))."""
    import dataclasses

    from vbi_bayes.posterior.build import build_posterior
    from vbi_bayes.posterior.settings import InferenceSettings

    keys = [
        "scenario.duration=4.0",
        "scenario.dt=0.002",
        "measurement.noise_percent=0",
        "measurement.noise_density=1e-5",
        "measurement.output_rate=250",
        "measurement.drift=[1e-5, 2e-5, 3e-5, 4e-5]",
        "measurement.quantisation=3.9e-5",
    ]
    model = load_model("paper2021", keys)  # fmt: skip
    ds = simulate(model, warn=False).to_dataset()
    settings = dataclasses.replace(InferenceSettings.from_model(model), noise_hyper="sample")
    post = build_posterior(ds, model, settings)
    sigma = np.hypot(1e-5 * np.sqrt(125.0), 3.9e-5 / np.sqrt(12.0))
    assert post.truths["sigma_z_u1"] == pytest.approx(sigma, rel=1e-12)
    assert post.truths["walk_z_u2"] == pytest.approx(4e-5 * np.sqrt(4e-3), rel=1e-12)
    assert post.truths["EI"] == 1.0
