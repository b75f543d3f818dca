"""Noise model "sensor_filtered" (white noise entered before the anti-aliasing filter, offset,
drift) and the simulator's ``noise_stage = "before_filter"``: the one-input state space
against the covariance from the filter's impulse response, the simulator's noise against
both (Monte Carlo, the zero-phase filter's included), and the whitened likelihood against
the dense Gaussian."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal
from noise_fixtures import road_noise_maps
from test_sensor_noise import channel_covariance

from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.likelihood.noise_hyper import NoiseHyperLikelihood
from vbi_bayes.noise import get_noise_model
from vbi_bayes.noise.sensor_filtered import (
    FilteredSensorNoiseModel,
    filtered_autocovariance,
    filtered_sensor_channel,
    filtered_sensor_covariance,
)
from vbi_bayes.noise.varying import VaryingKalmanNoiseModel
from vbi_bayes.sensors import SensorChain, anti_alias_sos, filtered_white
from vbi_bayes.simulation import simulate

SIGMA = 2e-5


@pytest.mark.parametrize("factor", [2, 5, 10])
@pytest.mark.parametrize("walk", [0.0, 1e-7, 1e-2, 0.3])
def test_state_space_has_the_covariance_of_the_filtered_noise_plus_offset_plus_drift(factor, walk):
    # offset prior 10 sigma: the noise's own covariance is not lost beside the offset's
    n, offset_sd = 40, 10 * SIGMA
    exact = filtered_sensor_covariance(n, SIGMA, walk * SIGMA, factor, offset_sd)
    got = channel_covariance(filtered_sensor_channel(SIGMA, walk * SIGMA, factor, offset_sd), n)
    np.testing.assert_allclose(got, exact, rtol=0, atol=1e-10 * SIGMA**2)
    # the noise is coloured: not the white "sensor" model's
    assert abs(exact[0, 1] - offset_sd**2) > 0.2 * SIGMA**2


def test_filtered_noise_sd_and_correlation():
    """sd 0.849 x the density's sd at the output rate, correlations +0.315, -0.159, +0.035 at
    lags 1-3 (factor 5: 200 Hz from 1 ms), by the impulse response."""
    r = filtered_autocovariance(5, 4)
    assert np.sqrt(r[0]) == pytest.approx(0.8486, abs=1e-4)
    np.testing.assert_allclose(r[1:] / r[0], [0.3151, -0.1595, 0.0354], atol=1e-4)


def test_simulated_noise_is_the_zero_phase_filters_and_stationary_from_the_first_sample():
    """Monte Carlo: the simulator's noise (causal |H|^4, started stationary) against the
    impulse-response covariance, from its first sample on (20000 records of 4 samples); and
    a zero-phase filtfilt of white noise (the signal's filter) has the same covariance away
    from its edges (one sequence of 400000 steps)."""
    factor, n = 5, 4
    chain = SensorChain(factor, 1.0, np.ones(2000), np.zeros(2000), np.zeros(2000), 0.0,
                        "before_filter")  # fmt: skip
    rng = np.random.default_rng(1)
    y = np.vstack([filtered_white((n, 2000), chain, rng) for _ in range(10)])  # (40, 2000)
    y = y.reshape(10, n, 2000).transpose(1, 0, 2).reshape(n, -1)
    sd_rate = np.sqrt(0.5 * chain.rate)
    exact = sd_rate**2 * filtered_sensor_covariance(n, 1.0, 0.0, factor, 0.0)
    got = y @ y.T / y.shape[1]
    se = np.sqrt((exact**2 + np.outer(np.diag(exact), np.diag(exact))) / y.shape[1])
    assert np.all(np.abs(got - exact) < 4.5 * se)
    w = np.random.default_rng(2).standard_normal(400_000) * np.sqrt(factor)
    z = scipy.signal.sosfiltfilt(anti_alias_sos(factor), w)[5000:-5000:factor]
    r = filtered_autocovariance(factor, 3)
    lagged = np.array([np.mean(z[: z.size - j] * z[j:]) for j in range(3)])
    np.testing.assert_allclose(lagged, r, atol=4.5 * r[0] * np.sqrt(2.0 / z.size) * 1.5)


@pytest.fixture(scope="module")
def decimated():
    """A short, coarse crossing recorded at 100 Hz from a 2 ms simulation (factor 5)."""
    model = load_model("paper2021", [
        "scenario.speed=9.7", "scenario.duration=3.0", "scenario.dt=0.002",
        "measurement.noise_percent=0", "measurement.noise_density=1e-5",
        "measurement.output_rate=100", "measurement.noise_stage='before_filter'",
    ])  # fmt: skip
    ds = simulate(model, warn=False).to_dataset()
    return InverseProblem(Measurement.from_dataset(ds, list(ds["channel"].values)), model,
                          ["EI", "rhoA"])  # fmt: skip


class NarrowOffsets(FilteredSensorNoiseModel):
    """The model with an offset prior of sd 1e-4 m/s^2 (its typical set scaled to fit)."""

    offset_sd = 1e-4

    def plugin_start(self, channels, white_sd):
        return super().plugin_start(channels, 1e-4 * white_sd)


SD = 1e-4 * np.array([1.0, 2.0, 0.5, 1.5])
WALK = 1e-6 * np.array([1.0, 3.0, 0.5, 2.0])


def dense_loglik(p, e, sd, walk, offset_sd, factor):
    n = p.measurement.n_steps
    cov = sum(A @ filtered_sensor_covariance(n, sd[c], walk[c], factor, offset_sd) @ A.T
              for axle in road_noise_maps(p) for c, A in axle)  # fmt: skip
    logdet = np.linalg.slogdet(cov)[1]
    return -0.5 * (e @ np.linalg.solve(cov, e) + logdet + e.size * np.log(2 * np.pi))


@pytest.mark.slow
def test_filtered_sensor_likelihood_is_the_dense_gaussian(decimated):
    """The exact filter and the batched path (`NoiseHyperLikelihood`) against the dense
    Gaussian of the written-out noise map, to 1e-9. Offset prior sd 1e-4 m/s^2: at 1e-3 the
    dense reference itself loses 3e-9 (the white "sensor" model's filter and it differ so on
    this record); at 1e-4 they agree to 1e-10 and "sensor_filtered" to 7e-11."""
    p = decimated
    assert get_noise_model("sensor_filtered").for_problem(p).factor == 5
    assert get_noise_model("sensor_filtered").factor == 1  # the registered one left alone
    model = NarrowOffsets().for_problem(p)
    theta = np.array([1.1, 0.95])
    e = p.residual(theta[None])[0]
    dense = dense_loglik(p, e, SD, WALK, 1e-4, 5)
    noise = [filtered_sensor_channel(s, w, 5, 1e-4) for s, w in zip(SD, WALK, strict=True)]
    km = VaryingKalmanNoiseModel(p, p.vehicle, noise=noise)
    exact = -0.5 * (km.mahalanobis(e[None])[0] + km.logdet + km.n * np.log(2 * np.pi))
    assert exact == pytest.approx(dense, rel=1e-9, abs=0)
    batched = NoiseHyperLikelihood(p, model)(np.r_[theta, SD, WALK][None])[0]
    assert batched == pytest.approx(dense, rel=1e-9, abs=0)
    # the white model of the same sds misstates it
    white = dense_loglik(p, e, SD, WALK, 1e-4, 1)
    assert abs(white - dense) > 10.0


def test_domain_holds_the_rows_with_a_one_input_form():
    model = get_noise_model("sensor_filtered")
    model = type(model)()
    model.factor = 5
    ch = ("z_u1", "z_u2")
    # walk x sigma above the offsets' prior variance: no such form, outside (not an error)
    rows = np.array([[1e-3, 1e-3, 1e-6, 1e-6], [1e-3, 1e-3, 1e-6, 20.0], [1e-3, 1e-3, 0.0, 1e-6]])
    np.testing.assert_array_equal(model.in_domain(rows, ch), [True, False, False])
    with pytest.raises(ValueError, match="start covariance"):
        filtered_sensor_channel(1e-3, 20.0, 5)


def test_noise_stage_key_and_default_noise_model():
    from vbi_bayes.posterior.settings import InferenceSettings

    keys = ["measurement.noise_percent=0", "measurement.noise_density=1e-5"]
    m = load_model("paper2021", keys + ["measurement.output_rate=200",
                                        "measurement.noise_stage='before_filter'"])  # fmt: skip
    assert InferenceSettings.from_model(m).noise_model == "sensor_filtered"
    assert InferenceSettings.from_model(load_model("paper2021", keys)).noise_model == "sensor"
    with pytest.raises(ConfigError, match="noise_stage"):
        load_model("paper2021", ["measurement.noise_stage='before'"])


@pytest.mark.parametrize("stage", ["after_filter", "before_filter"])
def test_simulated_record_noise_is_white_or_low_passed_by_its_stage(stage):
    """A record at 100 Hz from a 2 ms simulation (1200 noise samples): after the filter the
    noise is white with the density's sd at the output rate; before it, 0.849 of that sd and
    correlated +0.315 at lag 1 (the impulse response's figures for factor 5)."""
    model = load_model("paper2021", [
        "scenario.duration=3.0", "scenario.dt=0.002", "measurement.noise_percent=0",
        "measurement.noise_density=1e-3", "measurement.output_rate=100",
        f"measurement.noise_stage='{stage}'",
    ])  # fmt: skip
    ds = simulate(model, warn=False).to_dataset()
    assert ds.attrs.get("noise_stage", "after_filter") == stage
    noise = (ds["acceleration"] - ds["acceleration_clean"]).values
    ratio = noise.std() / (1e-3 * np.sqrt(50.0))
    rho = np.mean(noise[1:] * noise[:-1]) / np.mean(noise * noise)
    want = (0.849, 0.315) if stage == "before_filter" else (1.0, 0.0)
    assert ratio == pytest.approx(want[0], abs=0.06)
    assert rho == pytest.approx(want[1], abs=0.09)
