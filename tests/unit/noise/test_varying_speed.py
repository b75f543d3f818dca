"""A varying speed: the speed profile, the simulator and the inverse map on axle positions x_i(t).

The crossing: paper2021 with the speed falling from 12 to 8 m/s at a constant -0.5 m/s^2
(+-20 % about 10 m/s over the record). Figures measured there are quoted at each assertion.
"""

from __future__ import annotations

import numpy as np
import pytest
from noise_fixtures import dense_noise_covariance

from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.physics.kinematics import front_axle_motion
from vbi_bayes.simulation import noise_amplitude, simulate

SLOWING = ["scenario.speed=12", "scenario.acceleration=-0.5"]
#: Past the road's start ramp (x0 + taper_length = -15 m), where the road is smooth: the ramp's
#: jump in curvature is an interpolation error at any degree (J(truth) 3e-19 with it).
WINDOW = (-14.0, 50.0)


@pytest.fixture(scope="module")
def slowing():
    return load_model("paper2021", SLOWING)


@pytest.fixture(scope="module")
def clean(slowing):
    return simulate(slowing).to_dataset()


def problem(ds, model, names, **kw):
    return InverseProblem(Measurement.from_dataset(ds, list(ds["channel"].values)), model, names,
                          **kw)  # fmt: skip


def test_constant_acceleration_is_the_closed_form(slowing):
    x, v = front_axle_motion(slowing.scenario)
    t = slowing.scenario.time
    np.testing.assert_allclose(x, -20.0 + 12.0 * t - 0.25 * t * t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v, 12.0 - 0.5 * t, rtol=0, atol=1e-12)


def test_profile_table_passes_through_its_rows_and_keeps_moving_forwards():
    rows = [[0.0, -20.0], [2.0, 4.0], [4.0, 22.0], [6.0, 46.0], [8.0, 60.0]]
    model = load_model("paper2021", [f"scenario.profile={rows!r}"])
    x, v = front_axle_motion(model.scenario)
    k = (np.array([r[0] for r in rows[:-1]]) / model.scenario.dt).round().astype(int)
    np.testing.assert_allclose(x[k], [r[1] for r in rows[:-1]], rtol=0, atol=1e-12)
    assert np.all(v > 0) and not model.scenario.constant_speed


@pytest.mark.parametrize(
    "overrides, words",
    [
        (["scenario.acceleration=-2.0"], ["[scenario]", "stops at t = 5 s"]),
        (["scenario.profile=[[0.0, -20.0], [4.0, 10.0], [5.0, 9.0], [9.0, 70.0]]"],
         ["positions must increase"]),
        (["scenario.acceleration=0.1", "scenario.profile=[[0.0, -20.0], [9.0, 70.0]]"],
         ["either acceleration or a profile"]),
        (["scenario.profile=[[0.0, -20.0], [5.0, 30.0]]"], ["profile", "before the end"]),
        (["scenario.profile=[[0.0, -19.0], [9.0, 70.0]]"], ["first row", "x0"]),
        (["scenario.profile=[1.0, 2.0]"], ["profile", "[time, position] pairs"]),
    ],
)  # fmt: skip
def test_bad_speed_profiles_are_one_line_config_errors(overrides, words):
    with pytest.raises(ConfigError) as err:
        load_model("paper2021", overrides)
    message = str(err.value)
    assert "\n" not in message
    for word in words:
        assert word in message


def test_simulated_axles_follow_the_profile(clean, slowing):
    t = clean["time"].values
    x = -20.0 + 12.0 * t - 0.25 * t * t
    np.testing.assert_allclose(clean["x_front"].values, x, rtol=0, atol=1e-12)
    l_wheelbase = slowing.vehicle.d1 + slowing.vehicle.d2
    np.testing.assert_allclose(
        clean["axle_position"].values, np.stack([x, x - l_wheelbase], axis=1), atol=1e-12
    )


def test_rear_taps_find_the_time_the_rear_axle_reaches_each_grid_point(clean, slowing):
    p = problem(clean, slowing, ["EI_1"])
    t = p.time
    # Times are a polynomial of degree 1 in the sample index: the stencil reproduces them.
    tau = np.sum(p.sample_weight[1] * t[p.sample_index[1][:, None] + np.arange(10)], axis=-1)
    l_wheelbase = slowing.vehicle.d1 + slowing.vehicle.d2
    # Exact: -20 + 12 tau - tau^2 / 4 = x + l, the smaller root.
    exact = 24.0 - np.sqrt(576.0 - 4.0 * (p.x + l_wheelbase + 20.0))
    np.testing.assert_allclose(tau, exact, rtol=0, atol=1e-12)
    assert np.ptp(np.diff(p.sample_index[1])) >= 1  # the fraction really moves


@pytest.mark.parametrize("name", ["EI_1", "rhoA"])
def test_truth_is_zero_at_a_varying_speed(clean, slowing, name):
    J = problem(clean, slowing, [name], window=WINDOW)(np.array([[1.0], [1.1], [0.9]]))
    # measured: J(1) = 1.2e-29, J(1.1) = 1.2e-10 (EI_1) / 1.8e-9 (rhoA): ratio <= 1e-19
    assert J[0] < 1e-12 * J[1]
    assert J[0] < 1e-12 * J[2]


def test_fast_solver_equals_reference_at_a_varying_speed(clean, slowing):
    names = [f"EI_{i}" for i in range(1, 7)] + ["rhoA"]
    rng = np.random.default_rng(5)
    theta = rng.uniform(0.7, 1.3, size=(4, len(names)))
    fast = problem(clean, slowing, names)(theta)
    ref = problem(clean, slowing, names, solver="reference")(theta)
    np.testing.assert_allclose(fast, ref, rtol=1e-9, atol=0)


def test_highpass_needs_a_constant_speed(clean, slowing):
    with pytest.raises(DataError, match="constant speed"):
        problem(clean, slowing, ["EI_1"], highpass=0.05)


def test_positions_must_increase():
    acc = np.zeros((10, 4))
    with pytest.raises(DataError, match="increase"):
        Measurement.from_positions(acc, 0.01, np.r_[np.arange(5.0), np.arange(5.0)])


# --------------------------------------------------------------------------- whitened likelihood


@pytest.fixture(scope="module")
def coarse():
    """A short, coarse crossing (dt = 4 ms) whose residual covariance can be formed densely."""
    model = load_model("paper2021", [*SLOWING, "scenario.duration=6.0", "scenario.dt=0.004"])
    return model, simulate(model, warn=False).to_dataset()


def test_varying_kalman_equals_the_dense_gaussian(coarse):
    import scipy.linalg

    from vbi_bayes.noise.varying import VaryingKalmanNoiseModel

    model, ds = coarse
    p = problem(ds, model, ["EI"])
    assert np.ptp(np.diff(p.sample_index[1])) >= 1
    L = np.linalg.cholesky(dense_noise_covariance(p))
    e = np.random.default_rng(1).standard_normal((3, p.x.size)) @ L.T
    Q_dense = np.sum(scipy.linalg.solve_triangular(L, e.T, lower=True) ** 2, axis=0)
    kalman = VaryingKalmanNoiseModel(p, p.vehicle)
    # measured: agreement to ~1e-13 relative in Q and 1e-15 in logdet
    np.testing.assert_allclose(kalman.mahalanobis(e), Q_dense, rtol=1e-9)
    assert abs(kalman.logdet - 2 * np.sum(np.log(np.diag(L)))) < 1e-8 * abs(kalman.logdet)


def test_whitened_likelihood_at_a_varying_speed_whitens_the_noise(coarse):
    """Noise-only residuals from the simulator's own noise: Q(truth) / n near 1 per draw."""
    import dataclasses

    from vbi_bayes.likelihood import make_likelihood

    model, _ = coarse
    sim = simulate(model, warn=False)
    ratios = []
    for seed in range(4):
        m = dataclasses.replace(model.measurement, noise_percent=0.01, noise_kind="gaussian",
                                seed=seed)  # fmt: skip
        ds = sim.to_dataset(m)
        sd = noise_amplitude(sim.acceleration_clean, sim.vehicle, 0.01)
        lik = make_likelihood("whitened", problem(ds, model, ["EI"]), sigma=float(sd))
        Q, _, n = lik.terms(np.ones((1, 1)))
        ratios.append(Q[0] / n / float(sd) ** 2)
    # measured: 1.002, 1.044, 1.004, 0.995 (chi^2_n / n with n ~ 1500 has sd 0.037)
    assert np.all(np.abs(np.array(ratios) - 1.0) < 0.15), ratios


# --------------------------------------------------------------------------- CSV with x_front


def write_logger_csv(path, ds, extra=""):
    channels = list(ds["channel"].values)
    acc = ds["acceleration"].values
    lines = ["time," + ",".join(channels) + ",x_front" + extra]
    for k, t in enumerate(ds["time"].values):
        row = [repr(float(t)), *[repr(float(a)) for a in acc[k]], repr(float(ds["x_front"][k]))]
        lines.append(",".join(row) + (",10.0" if extra else ""))
    path.write_text("\n".join(lines) + "\n")


def test_csv_position_column_gives_the_same_problem(tmp_path, clean, slowing):
    from vbi_bayes.io import read_csv_measurement

    path = tmp_path / "logger.csv"
    write_logger_csv(path, clean)
    ds = read_csv_measurement(path, list(clean["channel"].values))
    np.testing.assert_array_equal(ds["x_front"].values, clean["x_front"].values)
    theta = np.array([[1.0], [1.1]])
    J_csv = problem(ds, slowing, ["EI_1"], window=WINDOW)(theta)
    J_sim = problem(clean, slowing, ["EI_1"], window=WINDOW)(theta)
    np.testing.assert_allclose(J_csv, J_sim, rtol=1e-12, atol=1e-30)


def test_csv_position_column_with_a_speed_is_a_data_error(tmp_path, clean):
    from vbi_bayes.io import read_csv_measurement

    path = tmp_path / "both.csv"
    write_logger_csv(path, clean.isel(time=slice(0, 50)), extra=",speed")
    with pytest.raises(DataError, match="x_front.*drop speed"):
        read_csv_measurement(path, list(clean["channel"].values))
