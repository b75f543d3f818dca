"""The inverse map and its objective J on simulated paper data (docs/model.md section 9).

Numbers measured on the paper scenario (paper2021: 8000 samples, 6 elements, road class A,
seed 2021; noise 0.01 % uniform, seed 7) are quoted next to each assertion.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.signal

from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.simulation import simulate

SEVEN = [f"EI_{i}" for i in range(1, 7)] + ["rhoA"]


@pytest.fixture(scope="module")
def clean(sim):
    return sim.to_dataset()


@pytest.fixture(scope="module")
def noisy(sim, model):
    return sim.to_dataset(dataclasses.replace(model.measurement, noise_percent=0.01, seed=7))


def problem(ds, model, names, **kw):
    return InverseProblem(Measurement.from_dataset(ds, list(ds["channel"].values)), model, names,
                          **kw)  # fmt: skip


def at(*rows):
    return np.array(rows, dtype=float)


# --------------------------------------------------------------------------- J(truth) = 0


@pytest.mark.parametrize("name", ["EI_1", "rhoA"])
def test_truth_is_zero_with_monolithic_coupling(clean, model, name):
    J = problem(clean, model, [name])(at([1.0], [1.1], [0.9]))
    # measured: J(1) = 6.7e-30, J(1.1) = 1.3e-10 (EI_1) / 1.2e-9 (rhoA): ratio <= 5e-20
    assert J[0] < 1e-17 * J[1]
    assert J[0] < 1e-17 * J[2]


def test_truth_is_zero_with_iterative_coupling(model):
    sc = dataclasses.replace(model.scenario, coupling="iterative", tolerance=1e-10)
    it_model = dataclasses.replace(model, scenario=sc)
    ds = simulate(it_model).to_dataset()
    assert ds.attrs["coupling"] == "iterative"
    J = problem(ds, model, ["EI_1", "rhoA"])(at([1, 1], [1.1, 1], [1, 1.1]))
    # measured: J(1) = 2.4e-29, ratios 1.8e-19 and 2.0e-20
    assert J[0] < 1e-16 * J[1]
    assert J[0] < 1e-16 * J[2]


@pytest.fixture(scope="module")
def springs():
    """The paper model with partly fixed supports (k_rot1 = k_rot2 = 1e9 N m/rad, issue 19) and
    its noise-free simulation."""
    sprung = load_model("paper2021", ["bridge.k_rot1=1e9", "bridge.k_rot2=1e9"])
    return sprung, simulate(sprung).to_dataset()


@pytest.mark.parametrize("solver", ["fast", "reference"])
def test_truth_is_zero_with_support_springs(springs, solver):
    sprung, ds = springs
    J = problem(ds, sprung, ["EI"], solver=solver)(at([1.0], [1.01], [0.99]))
    # measured: J(1) = 5.1e-29 (fast), 5.1e-29 (reference); J(1.01) = 3.3e-10: ratio 1.6e-19
    assert J[0] < 1e-17 * J[1]
    assert J[0] < 1e-17 * J[2]


def test_springs_left_out_of_the_model_read_as_a_stiffer_beam(springs, model):
    """The same records identified as simply supported: J(truth) is no longer round-off and
    J falls towards a stiffer EI (measured: J(1) = 2.0e-8, J(1.08) = 2.5e-10)."""
    _, ds = springs
    J = problem(ds, model, ["EI"])(at([1.0], [1.08]))
    assert J[1] < 0.05 * J[0]
    assert J[0] > 1e9 * 5.1e-29


# --------------------------------------------------------------------------- bridge solvers


def test_fast_solver_equals_reference_on_random_sets(clean, model):
    rng = np.random.default_rng(3)
    theta = rng.uniform(0.6, 1.4, size=(6, len(SEVEN)))
    theta[0] = 1.0
    fast = problem(clean, model, SEVEN)(theta)
    ref = problem(clean, model, SEVEN, solver="reference")(theta)
    assert np.all(np.isfinite(ref))
    # measured: <= 3e-11 relative on the non-trivial sets (the truth is ~1e-30 absolute)
    np.testing.assert_allclose(fast[1:], ref[1:], rtol=1e-9, atol=0)
    assert abs(fast[0] - ref[0]) < 1e-9 * ref[1:].min()


def test_fast_solver_equals_reference_with_vehicle_parameters(clean, model):
    names = ["EI_2", "rhoA", "k_s1", "m_u2", "c_s2"]
    rng = np.random.default_rng(5)
    theta = rng.uniform(0.8, 1.2, size=(4, len(names)))
    fast = problem(clean, model, names)(theta)
    ref = problem(clean, model, names, solver="reference")(theta)
    np.testing.assert_allclose(fast, ref, rtol=1e-9, atol=0)
    # The vehicle parameters matter: a wrong suspension stiffness alone raises J.
    J = problem(clean, model, ["k_s1"])(at([1.0], [1.2]))
    assert J[0] < 1e-15 * J[1]


@pytest.mark.parametrize("solver", ["fast", "reference"])
def test_non_physical_sets_give_inf_without_exception(clean, model, solver):
    names = ["EI_1", "rhoA", "damping_ratio", "k_s1"]
    p = problem(clean, model, names, solver=solver)
    theta = at(
        [1.0, 1.0, 1.0, 1.0],
        [-0.5, 1.0, 1.0, 1.0],  # negative stiffness
        [1.0, 0.0, 1.0, 1.0],  # zero mass
        [1.0, 1.0, 60.0, 1.0],  # damping ratio 1.2
        [np.nan, 1.0, 1.0, 1.0],
        [1.0, 1.0, 1.0, -1.0],  # negative suspension stiffness
        [1.1, 1.0, 1.0, 1.0],
    )
    J = p(theta)
    assert np.all(np.isinf(J[1:6])) and np.all(J[1:6] > 0)
    assert np.isfinite(J[0]) and np.isfinite(J[6])
    # The bad rows do not disturb the good ones.
    np.testing.assert_allclose(J[[0, 6]], p(theta[[0, 6]]), rtol=1e-12, atol=1e-40)


def test_unknown_parameter_name_lists_the_valid_names(clean, model):
    with pytest.raises(ConfigError) as err:
        problem(clean, model, ["EI_7"])
    msg = str(err.value)
    assert "EI_7" in msg
    for valid in ("EI", "EI_6", "rhoA_1", "damping_ratio", "k_s1", "m_u2"):
        assert valid in msg
    with pytest.raises(ConfigError, match="axle geometry"):
        problem(clean, model, ["d1"])


# --------------------------------------------------------------------------- roads


def test_roads_at_the_truth_are_the_true_road(clean, model):
    p = problem(clean, model, ["EI_1", "rhoA"])
    est = p.roads(at([1.0, 1.0], [1.1, 1.0]))
    true = p.resample(np.asarray(clean["road_profile"].values).T)  # (n_axles, n_grid)
    assert np.abs(true).max() > 1e-3  # a real road (class A: ~1 cm)
    # measured: 2.4e-16 m
    np.testing.assert_allclose(est.road[0], true, rtol=0, atol=1e-13)
    assert np.abs(est.road[1] - true).max() > 1e-7  # 10 % error in EI_1: ~0.1 mm off
    np.testing.assert_allclose(est.residual[0], 0.0, atol=1e-13)
    np.testing.assert_allclose(est.objective, p(at([1.0, 1.0], [1.1, 1.0])), rtol=1e-9, atol=1e-25)
    # The estimated engine force is the simulated one (measured 9e-13 N of 1000 N).
    np.testing.assert_allclose(est.engine_force[0], clean["engine_force"].values, atol=1e-9)
    # The grid is what both axles covered.
    assert est.x[0] >= clean.attrs["x0"] - 1e-9
    assert est.road.shape == (2, 2, est.x.size)


# --------------------------------------------------------------------------- noise remedies


@pytest.mark.parametrize("cutoff", [0.02, 0.05, 0.1])
def test_highpass_keeps_the_truth_at_zero_on_clean_data(clean, model, cutoff):
    J = problem(clean, model, ["EI_1"], highpass=cutoff)(at([1.0], [1.1]))
    # measured: ratios 3e-20 .. 1.3e-19
    assert J[0] < 1e-17 * J[1]


def test_highpass_moves_the_noisy_EI_minimum_back_to_the_truth(noisy, model):
    grid = np.linspace(0.5, 1.5, 101)[:, None]
    plain = problem(noisy, model, ["EI_1"])(grid)
    filtered = problem(noisy, model, ["EI_1"], highpass=0.05)(grid)
    # measured: 1.50 (the edge) without, 1.03 with the 0.05 cycles/m high-pass
    assert grid[np.argmin(plain), 0] == pytest.approx(1.5)
    assert abs(grid[np.argmin(filtered), 0] - 1.0) <= 0.035


def test_detrending_each_channel_breaks_the_zero_at_the_truth(clean, model):
    """Why detrending is not offered: each integrated channel carries long-wavelength road
    content of its own, so removing a trend per channel makes R_1 and R_2 differ even at the
    true parameters. (Done by hand on the integrated kinematics.)"""
    reference = problem(clean, model, ["EI_1"])(at([1.1]))[0]
    p = problem(clean, model, ["EI_1"])
    p.z = scipy.signal.detrend(p.z, axis=0)
    p.z_dot = scipy.signal.detrend(p.z_dot, axis=0)
    J = p(at([1.0], [1.1]))
    # measured: J(truth) = 2.5e-4 m^2, 1.9e6 times J at a 10 % error without detrending
    assert J[0] > 1e5 * reference
    assert abs(J[0] - J[1]) < 1e-3 * J[0]  # and the parameters hardly matter any more


def test_bridge_part_of_the_noise_is_negligible(noisy, model):
    """The map is affine in the accelerations. Noise alone, through the full map (minus the
    static-load part), equals noise through the vehicle terms alone (u_1 - u_2 without y~)."""
    channels = list(noisy["channel"].values)
    noise = noisy["acceleration"].values - noisy["acceleration_clean"].values
    base = Measurement.from_dataset(noisy, channels)
    with_noise = InverseProblem(dataclasses.replace(base, acceleration=noise), model, ["EI_1"])
    silent = InverseProblem(dataclasses.replace(base, acceleration=np.zeros_like(noise)), model,
                            ["EI_1"])  # fmt: skip
    truth = at([1.0])
    e_full = with_noise.residual(truth)[0] - silent.residual(truth)[0]
    u, _, _ = with_noise.vehicle_terms([with_noise.vehicle])
    u_grid = with_noise.resample(u)[0]
    e_vehicle = u_grid[0] - u_grid[1]
    rel = np.linalg.norm(e_full - e_vehicle) / np.linalg.norm(e_vehicle)
    # measured: 1.4e-5
    assert rel < 1e-4
    # And J of the noisy data at the truth is the noise's J (the clean part is zero there).
    J_noisy = problem(noisy, model, ["EI_1"])(truth)[0]
    assert J_noisy == pytest.approx(np.sum(e_full**2), rel=1e-6)


def test_vehicle_rows_by_linearity_equal_a_model_per_set(model):
    """The batch path's contact rows, tyre stiffnesses and static loads (nominal plus one
    slope per free value) against a VehicleModel built for each set."""
    from vbi_bayes.identify.parameters import ParameterSpace
    from vbi_bayes.identify.vehicle_batch import VehicleRows, contact_rows
    from vbi_bayes.physics.vehicle import build_vehicle

    names = ["m_s", "m_u1", "c_s1", "k_s2", "k_u2"]
    space = ParameterSpace(model, names)
    rows = VehicleRows(
        lambda v: build_vehicle(space.vehicle_config(v)),
        {n: getattr(model.vehicle, n) for n in names},
    )
    theta = np.random.default_rng(8).uniform(0.5, 1.5, size=(7, len(names)))
    values = space.physical(theta).vehicle
    batch = rows(values)
    for s in range(theta.shape[0]):
        one = contact_rows(
            build_vehicle(space.vehicle_config({k: v[s] for k, v in values.items()}))
        )
        for got, want in zip(batch, one, strict=True):
            np.testing.assert_allclose(got[s], want, rtol=1e-13, atol=1e-13 * np.abs(want).max())
