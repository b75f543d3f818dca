"""Sensor errors (gains, speed_scale, delay_body) and free support springs (issue 19 item 1;
docs/model.md sections 4, 9, 10).

- The keys parse with today's model as default; a gain of a channel the vehicle lacks is a
  ConfigError naming it.
- The simulator records gain x the true acceleration, the body channels band-limited-delayed
  (against a closed-form delayed signal), and the recorded speed speed / speed_scale.
- Per key: our simulator + the inverse map with the key at its true value (assumed, or free at
  the truth) give J at round-off (the fractional delay: below 1e-4 of the nominal model's),
  where the nominal model does not.
- The whitened likelihood sees the noise of channel c at 1/gain_c of the recorded one: the
  Kalman noise model equals the dense Gaussian of the map's noise with those scales, and the
  real map's response to a noise on the record is that of the dense map with them; with the
  gain free, Q is that of the model that assumes its value.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from tests.noise_fixtures import dense_noise_covariance, road_noise_maps
from vbi_bayes.config import load_model, model_to_dict, parse_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.identify.parameters import ParameterSpace
from vbi_bayes.likelihood.whitened import WhitenedLikelihood, WhitenedNoiseModel
from vbi_bayes.physics.sensor_errors import band_limited_delay
from vbi_bayes.posterior.settings import default_prior
from vbi_bayes.simulation import simulate


def short_model(dt=0.0025, **measurement):
    d = model_to_dict(load_model("paper2021"))
    d["scenario"].update(dt=dt, duration=6.0)
    d["measurement"].update(measurement)
    return parse_model(d)


def clean_record(model):
    sim = simulate(model, warn=False)
    ds = sim.to_dataset()
    meas = Measurement.from_dataset(ds, list(sim.vehicle.dof_names))
    return sim, ds, dataclasses.replace(meas, acceleration=ds["acceleration_clean"].values)


def J(meas, model, free=("EI",), theta=(1.0,), **kw):
    return float(InverseProblem(meas, model, list(free), **kw).objective(np.array([theta]))[0])


def test_keys_parse_and_foreign_gain_is_refused():
    m = short_model()
    assert (m.measurement.gain_z_s1, m.measurement.speed_scale, m.measurement.delay_body) == (
        1.0, 1.0, 0.0)  # fmt: skip
    assert short_model(gain_z_u2=1.03).measurement.gain_z_u2 == 1.03
    with pytest.raises(ConfigError, match=r"\[measurement\] gain_z_s: the half_car has no"):
        short_model(gain_z_s=1.1)
    with pytest.raises(ConfigError, match="speed_scale: must be > 0"):
        short_model(speed_scale=0.0)
    space = ParameterSpace(m, ["gain_z_s1", "speed_scale", "delay_body", "k_rot1"])
    assert space.own_unit == (False, False, True, True)
    assert space.bridge_names == ("k_rot1",)
    assert space.sensor_names == ("gain_z_s1", "speed_scale", "delay_body")
    assert (default_prior(m, "gain_z_s1").lower, default_prior(m, "speed_scale").upper) == (
        0.8, 1.1)  # fmt: skip
    assert (default_prior(m, "delay_body").lower, default_prior(m, "k_rot2").upper) == (
        0.0, 1e10)  # fmt: skip
    # a lead of the body channels is refused: the record would lack their first motion
    with pytest.raises(ConfigError, match="delay_body"):
        short_model(delay_body=-0.005)
    assert not ParameterSpace(m, ["delay_body"]).physical(np.array([[-0.001]])).valid[0]


def test_band_limited_delay_of_a_smooth_pulse():
    """A Gaussian pulse (band-limited to round-off at 1 kHz) delayed by 3.4 samples equals
    the pulse centred 3.4 samples later."""
    t = np.arange(400.0)
    pulse = lambda c: np.exp(-0.5 * ((t - c) / 12.0) ** 2)  # noqa: E731
    np.testing.assert_allclose(band_limited_delay(pulse(150.0), 3.4), pulse(153.4), atol=1e-12)
    np.testing.assert_allclose(band_limited_delay(pulse(150.0), -7.0), pulse(143.0), atol=1e-12)


@pytest.fixture(scope="module")
def nominal():
    return short_model()


def test_gain_records_gain_times_truth_and_is_undone(nominal):
    true = short_model(gain_z_s1=1.02, gain_z_u2=0.97)
    sim, ds, meas = clean_record(true)
    gains = np.array([1.02, 1.0, 1.0, 0.97])
    np.testing.assert_array_equal(ds["acceleration_clean"].values, sim.acceleration_clean * gains)
    j_true, j_nominal = J(meas, true), J(meas, nominal)
    j_free = J(meas, nominal, ["gain_z_s1", "gain_z_u2"], [1.02, 0.97])
    print(f"gains: J(true) {j_true:.3g}, free at truth {j_free:.3g}, nominal {j_nominal:.3g}")
    assert j_true < 1e-26 and j_free < 1e-26 and j_nominal > 1e-9


def test_speed_scale_records_the_slower_speed_and_is_undone(nominal):
    true = short_model(speed_scale=1.01)
    _, ds, meas = clean_record(true)
    assert ds.attrs["speed"] == pytest.approx(10.0 / 1.01, rel=1e-15)
    j_true, j_nominal = J(meas, true), J(meas, nominal)
    j_free = J(meas, nominal, ["speed_scale"], [1.01])
    j_off = J(meas, nominal, ["speed_scale"], [1.011])
    print(f"speed: J(true) {j_true:.3g}, free {j_free:.3g} (1.011: {j_off:.3g}), nominal "
          f"{j_nominal:.3g}")  # fmt: skip
    assert j_true < 1e-26 and j_free < 1e-26 and j_off > 1e-9 and j_nominal > 1e-7


@pytest.mark.slow
def test_speed_scale_at_a_varying_speed():
    """Accelerating at 0.3 m/s^2: the recorded positions are x0 + (x - x0) / speed_scale, and
    the map that assumes speed_scale = 1.01 gives the J of the same crossing recorded without
    the error (8.5e-18: the varying-speed stencil's at dt = 2.5 ms), 3e-13 of the nominal's."""
    d = model_to_dict(short_model(speed_scale=1.01))
    d["scenario"]["acceleration"] = 0.3
    true = parse_model(d)
    sim, ds, meas = clean_record(true)
    x_true = sim.axle_position[:, 0] + sim.vehicle.axle_offsets[0]
    np.testing.assert_allclose(ds["x_front"].values, -20.0 + (x_true + 20.0) / 1.01, rtol=1e-14)
    d["measurement"]["speed_scale"] = 1.0
    j_true, j_nominal = J(meas, true), J(meas, parse_model(d))
    exact = parse_model(d)  # the same crossing recorded without the speed error
    _, _, meas_exact = clean_record(exact)
    j_exact = J(meas_exact, exact)  # the varying-speed stencil's own error at dt = 2.5 ms
    print(f"varying speed: J(true) {j_true:.3g} (no speed error: {j_exact:.3g}), nominal "
          f"{j_nominal:.3g}")  # fmt: skip
    assert j_true == pytest.approx(j_exact, rel=1e-6) and j_nominal > 1e6 * j_true


@pytest.mark.parametrize("delay, bound", [(0.005, 1e-26), (0.0056, 1e-4)],
                         ids=["whole-samples", "fractional"])  # fmt: skip
def test_delay_body_is_undone(nominal, delay, bound):
    """5 ms is 2 samples: the shift back is exact (J at round-off); 5.6 ms is 2.24 samples:
    the quintic Lagrange shift against the simulator's band-limited one leaves J below 1e-4
    of the nominal model's. The last |delay| of the record has no later body samples to read
    (the window ends a metre before the record's last grid point)."""
    true = short_model(delay_body=delay)
    sim, ds, meas = clean_record(true)
    k = int(delay / 0.0025)
    if delay == 0.005:
        np.testing.assert_allclose(ds["acceleration_clean"].values[k:, :2],
                                   sim.acceleration_clean[:-k, :2], rtol=0, atol=1e-12)  # fmt: skip
    p = InverseProblem(meas, nominal, ["EI"])
    window = (float(p.x[0]), float(p.x[-1]) - 1.0)
    j_true = J(meas, true, window=window)
    j_free = J(meas, nominal, ["delay_body"], [delay], window=window)
    j_nominal = J(meas, nominal, window=window)
    print(f"delay {delay}: J(true) {j_true:.3g}, free {j_free:.3g}, nominal {j_nominal:.3g}")
    assert j_free == pytest.approx(j_true, rel=1e-9, abs=1e-28)
    assert j_true < bound * (j_nominal if bound > 1e-20 else 1.0) and j_nominal > 1e-8


def test_support_springs_free(nominal):
    """Records of a beam with k_rot = 1e9 N m/rad at both supports: k_rot1, k_rot2 free in
    their own unit give J at round-off at the truth, with both bridge solvers."""
    d = model_to_dict(nominal)
    d["bridge"].update(k_rot1=1e9, k_rot2=1e9)
    _, _, meas = clean_record(parse_model(d))
    theta = np.array([[1e9, 1e9], [0.0, 0.0], [1.1e9, 1e9]])
    fast = InverseProblem(meas, nominal, ["k_rot1", "k_rot2"]).objective(theta)
    ref = InverseProblem(meas, nominal, ["k_rot1", "k_rot2"], solver="reference").objective(theta)
    print(f"k_rot: J {fast}")
    assert fast[0] < 1e-26 and fast[1] > 1e-9 and fast[2] > 1e-12
    np.testing.assert_allclose(ref[1:], fast[1:], rtol=1e-8)


@pytest.fixture(scope="module")
def gained():
    """dt = 10 ms: small enough for a dense covariance; gains on a body and a wheel channel."""
    model = short_model(dt=0.01, gain_z_s1=1.05, gain_z_u2=0.9)
    _, _, meas = clean_record(model)
    return model, meas, InverseProblem(meas, model, ["EI", "rhoA"])


@pytest.mark.slow
def test_whitened_noise_is_scaled_by_one_over_gain(gained):
    _, _, problem = gained
    scales = np.array([1 / 1.05, 1.0, 1.0, 1 / 0.9])
    np.testing.assert_allclose(problem.channel_noise_scale, scales, rtol=1e-15)
    S = dense_noise_covariance(problem, scales)
    rng = np.random.default_rng(4)
    e = rng.normal(size=(3, S.shape[0])) @ np.linalg.cholesky(S).T
    model = WhitenedNoiseModel(problem, problem.vehicle)
    mine = -0.5 * model.mahalanobis(e) - 0.5 * model.logdet - 0.5 * S.shape[0] * np.log(2 * np.pi)
    np.testing.assert_allclose(mine, multivariate_normal(np.zeros(S.shape[0]), S).logpdf(e),
                               rtol=1e-10)  # fmt: skip
    # The real map: a noise d on the recorded channels moves the residual by the dense maps of
    # d / gain (the direction of the scale).
    model_cfg, meas, _ = gained
    d = 1e-3 * rng.standard_normal(meas.acceleration.shape)
    noisy = dataclasses.replace(meas, acceleration=meas.acceleration + d)
    moved = (InverseProblem(noisy, model_cfg, ["EI"]).residual(np.array([[1.0]]))
             - InverseProblem(meas, model_cfg, ["EI"]).residual(np.array([[1.0]])))[0]  # fmt: skip
    sign = (1.0, -1.0)
    want = sum(
        s * A @ (d[:, c] * scales[c])
        for s, maps in zip(sign, road_noise_maps(problem), strict=True)
        for c, A in maps
    )
    # Exact off the bridge; on it the bridge's response to the noise in the contact forces
    # adds what the likelihood neglects (2e-5 of it here).
    off = np.setdiff1d(np.arange(want.size), problem.bridge_points)
    np.testing.assert_allclose(moved[off], want[off], rtol=0, atol=1e-9 * np.max(np.abs(want)))
    np.testing.assert_allclose(moved, want, rtol=0, atol=1e-4 * np.max(np.abs(want)))


def test_free_gain_likelihood_is_the_assumed_one(gained):
    """gain_z_s1 free at 1.05 gives the Q of the model that assumes 1.05; the log-determinant
    is held at the nominal sensor values' (the correction's Jacobian)."""
    model, meas, _ = gained
    base = dataclasses.replace(model, measurement=dataclasses.replace(
        model.measurement, gain_z_s1=1.0))  # fmt: skip
    free = WhitenedLikelihood(InverseProblem(meas, base, ["gain_z_s1", "EI"]), 1e-4,
                              sensor_path="reference")  # fmt: skip
    assumed = WhitenedLikelihood(InverseProblem(meas, model, ["EI"]), 1e-4)
    nominal = WhitenedLikelihood(InverseProblem(meas, base, ["EI"]), 1e-4)
    theta = np.array([[1.05, 1.0], [1.05, 1.01]])
    Q, logdet, n = free.terms(theta)
    Qa, _, na = assumed.terms(np.array([[1.0], [1.01]]))
    _, ldn, _ = nominal.terms(np.array([[1.0]]))
    np.testing.assert_allclose(Q, Qa, rtol=1e-12)
    np.testing.assert_allclose(logdet, ldn[0], rtol=1e-12)
    assert n == na
    # The fast path (`likelihood.sensor_gains`): the same, to round-off of the residual's
    # terms at the truth of clean data (Q 1e-27 there, 3e-21 on it: 3e-13 noise variances)
    fast = WhitenedLikelihood(InverseProblem(meas, base, ["gain_z_s1", "EI"]), 1e-4)
    Qf, logdet_f, _ = fast.terms(theta)
    np.testing.assert_allclose(Qf, Qa, rtol=1e-9, atol=1e-12 * Qa[1])
    np.testing.assert_allclose(logdet_f, ldn[0], rtol=1e-12)


def _quadratic_mode(lik, centre: float, h: float) -> tuple[float, float]:
    """Mode and sd of a 1-D log-likelihood from a parabola through centre - h, centre, centre
    + h (exact for a Gaussian posterior)."""
    lp = lik(np.array([[centre - h], [centre], [centre + h]]))
    curv = (lp[0] - 2 * lp[1] + lp[2]) / h**2
    assert curv < 0
    return centre - (lp[2] - lp[0]) / (2 * h * curv), float(np.sqrt(-1.0 / curv))


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, value, key",
    [("gain_z_s1", 1.02, "measurement"), ("gain_z_u1", 0.97, "measurement"),
     ("speed_scale", 1.01, "measurement"), ("delay_body", 0.005, "measurement"),
     ("k_rot1", 1e9, "bridge")],
)  # fmt: skip
def test_free_parameter_recovered_on_noisy_data(nominal, name, value, key):
    """0.01 % uniform noise (seed 3): the whitened likelihood's mode of the one free parameter
    (the rest at the truth) is within 3 sd of the truth, its sd far inside the default prior.
    The mode from a parabola about a first estimate, refined once about its own mode."""
    d = model_to_dict(nominal)
    d[key][name] = value
    d["measurement"].update(noise_percent=0.01, seed=3)
    sim = simulate(parse_model(d), warn=False)
    ds = sim.to_dataset()
    meas = Measurement.from_dataset(ds, list(sim.vehicle.dof_names))
    sigma = float(ds.attrs["noise_amplitude"]) / np.sqrt(3.0)
    lik = WhitenedLikelihood(InverseProblem(meas, nominal, [name]), sigma)
    prior = default_prior(nominal, name)
    mode, sd = _quadratic_mode(lik, value, 1e-3 * (prior.upper - prior.lower))
    mode, sd = _quadratic_mode(lik, mode, 2 * sd)
    print(f"{name}: mode {mode:.6g} sd {sd:.3g} z {(mode - value) / sd:+.2f}")
    assert abs(mode - value) < 3 * sd and sd < 0.01 * (prior.upper - prior.lower)
