"""The forward VBI simulation against independent references.

- A constant force crossing an undamped simply supported beam vs Fryba's modal series
  w(x, t) = -sum_n 2P / (rhoA L (w_n^2 - W_n^2)) [sin W_n t - (W_n / w_n) sin w_n t]
  sin(n pi x / L), w_n = (n pi / L)^2 sqrt(EI / rhoA), W_n = n pi v / L (displacement up, P down).
- Iterated and monolithic coupling agree (docs/model.md section 5).
- A vehicle at rest on a smooth road over a rigid bridge: no motion, contact forces = weight,
  split by the lever rule (and by the statics of the vehicle's own stiffness matrix).
- Loss of contact, the time-step warning and the measurement noise model (docs/model.md section 10).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from vbi_bayes.config import MeasurementConfig, load_model, model_to_dict, parse_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.physics.vehicle import GRAVITY, build_vehicle
from vbi_bayes.simulation import (
    ADXL355_NOISE_DENSITY,
    measurement_noise,
    noise_amplitude,
    noise_percent_for_density,
    simulate,
    time_step_warnings,
)

PAPER = model_to_dict(load_model("paper2021"))
L, EI, RHOA = 30.0, 1.56e11, 3000.0
HALF_CAR = PAPER["vehicle"]
QUARTER_CAR = dict(type="quarter_car", m_s=4500.0, m_u=500.0, c_s=2e3, k_s=4.5e3, k_u=6e4)
SPRUNG_MASS = dict(type="sprung_mass", m=5000.0, k=1e5, c=5e3)
MOVING_FORCE = dict(type="moving_force", P=1e5)
RIGID_EI = 1e6 * EI


def make_model(vehicle=None, **sections):
    """The paper model with some keys replaced (vehicle: a whole new section)."""
    d = {name: dict(table) for name, table in PAPER.items()}
    if vehicle is not None:
        d["vehicle"] = dict(vehicle)
    for name, updates in sections.items():
        d[name].update(updates)
    return parse_model(d, source="<test>")


def relative_max_error(a, b, scale=None):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / (np.max(np.abs(b)) if scale is None else scale))


# --------------------------------------------------------------------------- moving force


def fryba_midspan(t, P, v, n_modes=200, length=L, ei=EI, rhoa=RHOA):
    """Fryba's modal series for the midspan deflection (up positive) under a moving force."""
    w = np.zeros_like(t)
    for n in range(1, n_modes + 1):
        omega = (n * np.pi / length) ** 2 * np.sqrt(ei / rhoa)
        Omega = n * np.pi * v / length
        q = 2 * P / (rhoa * length * (omega**2 - Omega**2))
        w -= q * (np.sin(Omega * t) - Omega / omega * np.sin(omega * t)) * np.sin(n * np.pi / 2)
    return w


@pytest.mark.parametrize(("speed", "dt"), [(10.0, 2e-4), (40.0, 1e-4)])
def test_moving_force_vs_fryba(speed, dt):
    P, x0 = 1e5, -1.0
    model = make_model(
        MOVING_FORCE | {"P": P},
        scenario=dict(speed=speed, x0=x0, duration=(L - x0) / speed + 0.05, dt=dt),
        bridge=dict(n_elements=20, EI=EI, rhoA=RHOA, damping_ratio=0.0),
        road={"class": "smooth"},
    )
    sim = simulate(model, warn=False)
    t_on = sim.time + x0 / speed  # time since the force entered the bridge
    on = (t_on >= 0) & (t_on <= L / speed)
    ref = fryba_midspan(t_on[on], P, speed)
    err = relative_max_error(sim.midspan_displacement[on], ref)
    dynamic = ref.min() / (-P * L**3 / (48 * EI))
    print(
        f"\n[forward] moving force v = {speed:g} m/s, 20 elements, dt = {dt:g} s: "
        f"max midspan error / peak = {err:.1e} (peak / static = {dynamic:.3f})"
    )
    assert err < 1e-2  # the requirement
    assert err < 5e-4  # what this mesh and time step achieve (the error falls as dt^2)


# --------------------------------------------------------------------------- coupling


def with_coupling(model, coupling):
    return dataclasses.replace(
        model, scenario=dataclasses.replace(model.scenario, coupling=coupling)
    )


def both_couplings(model):
    return tuple(simulate(with_coupling(model, c), warn=False) for c in ("monolithic", "iterative"))


@pytest.fixture(scope="module")
def paper_pair():
    return both_couplings(make_model())


def test_iterative_equals_monolithic_on_the_paper_scenario(paper_pair):
    mono, it = paper_pair
    e_p = relative_max_error(it.contact_force, mono.contact_force)
    dyn = np.max(np.abs(mono.contact_force - mono.vehicle.static_loads))
    e_pd = relative_max_error(it.contact_force, mono.contact_force, scale=dyn)
    e_y = relative_max_error(it.midspan_displacement, mono.midspan_displacement)
    e_a = relative_max_error(it.acceleration_clean, mono.acceleration_clean)
    iters = it.response.iterations
    print(
        f"\n[forward] iterative vs monolithic (paper): contact force {e_p:.1e} "
        f"(of its dynamic part {e_pd:.1e}), midspan {e_y:.1e}, accelerations {e_a:.1e}; "
        f"iterations mean {iters.mean():.2f}, max {iters.max()}"
    )
    assert e_p < 1e-9 and e_pd < 1e-9 and e_y < 1e-9 and e_a < 1e-9
    assert np.all(mono.response.iterations == 1)
    assert 2 <= iters.max() <= model_iterations(it)
    assert mono.midspan_displacement.min() < -3e-4  # the vehicle does load the bridge


def model_iterations(sim):
    return sim.model.scenario.max_iterations


def test_iterative_equals_monolithic_on_a_flexible_bridge():
    """A bridge 100 times softer (midspan deflection ~ 37 mm) couples much more strongly."""
    mono, it = both_couplings(make_model(bridge=dict(EI=EI / 100)))
    e_p = relative_max_error(it.contact_force, mono.contact_force)
    e_y = relative_max_error(it.midspan_displacement, mono.midspan_displacement)
    assert mono.midspan_displacement.min() < -0.03
    assert e_p < 1e-9 and e_y < 1e-9


@pytest.mark.parametrize(
    "vehicle", [QUARTER_CAR, SPRUNG_MASS, MOVING_FORCE], ids=lambda v: v["type"]
)
def test_other_vehicles_agree_in_both_couplings(vehicle):
    mono, it = both_couplings(make_model(vehicle))
    assert mono.vehicle.kind == vehicle["type"]
    assert relative_max_error(it.contact_force, mono.contact_force) < 1e-9
    assert relative_max_error(it.midspan_displacement, mono.midspan_displacement) < 1e-9
    if mono.vehicle.n_dof:
        assert relative_max_error(it.acceleration_clean, mono.acceleration_clean) < 1e-9
        assert np.max(np.abs(mono.acceleration_clean)) > 1e-2  # the road does excite it
    assert mono.midspan_displacement.min() < -1e-4


def test_iteration_that_cannot_converge_fails_clearly():
    from vbi_bayes.errors import ConvergenceError

    model = make_model(scenario=dict(coupling="iterative", max_iterations=1))
    with pytest.raises(ConvergenceError, match="did not converge at step 0"):
        simulate(model, warn=False)


# --------------------------------------------------------------------------- statics


def at_rest_model(vehicle, coupling):
    return make_model(
        vehicle,
        road={"class": "smooth"},
        engine={"amplitude": 0.0},
        bridge={"EI": RIGID_EI},
        scenario={"coupling": coupling},
    )


@pytest.mark.parametrize("coupling", ["monolithic", "iterative"])
def test_half_car_at_rest_on_a_rigid_bridge(coupling):
    m_s, m_u1, m_u2, d1, d2 = 9000.0, 400.0, 600.0, 1.0, 2.0  # unequal axle split
    vehicle = HALF_CAR | dict(m_s=m_s, m_u1=m_u1, m_u2=m_u2, d1=d1, d2=d2, I_s=m_s * d1 * d2)
    sim = simulate(at_rest_model(vehicle, coupling), warn=False)
    g, l = GRAVITY, d1 + d2  # noqa: E741
    weight = (m_s + m_u1 + m_u2) * g
    split = np.array([m_u1 + m_s * d2 / l, m_u2 + m_s * d1 / l]) * g
    P = sim.contact_force
    acc, disp = np.max(np.abs(sim.acceleration_clean)), np.max(np.abs(sim.response.z))
    dev = np.max(np.abs(P.sum(axis=1) / weight - 1))
    print(
        f"\n[forward] half-car at rest ({coupling}): max |z''| {acc:.1e} m/s^2, "
        f"max |z| {disp:.1e} m, max |sum P / weight - 1| {dev:.1e}"
    )
    assert np.max(np.abs(sim.acceleration_clean)) < 1e-7
    assert np.max(np.abs(sim.response.z)) < 1e-8
    np.testing.assert_allclose(P.sum(axis=1), weight, rtol=1e-9)
    np.testing.assert_allclose(P, np.broadcast_to(split, P.shape), rtol=1e-9)
    assert not sim.loss_of_contact.any()


def test_static_loads_are_the_statics_of_the_vehicle_matrices():
    """Solve K_v z = gravity loads of the half-car: the tyre compressions carry W_i."""
    m_s, m_u1, m_u2, d1, d2 = 9000.0, 400.0, 600.0, 1.0, 2.0
    cfg = make_model(HALF_CAR | dict(m_s=m_s, m_u1=m_u1, m_u2=m_u2, d1=d1, d2=d2)).vehicle
    veh = build_vehicle(cfg)
    g = GRAVITY
    # Rows: vertical force on the body, pitch moment about the centre of gravity, unsprung masses.
    z = np.linalg.solve(veh.K, np.array([-m_s * g, 0.0, -m_u1 * g, -m_u2 * g]))
    tyre = -np.array([cfg.k_u1, cfg.k_u2]) * z[2:]
    np.testing.assert_allclose(tyre, veh.static_loads, rtol=1e-12)
    np.testing.assert_allclose(veh.total_weight, (m_s + m_u1 + m_u2) * g, rtol=1e-15)


@pytest.mark.parametrize(
    ("vehicle", "weight"),
    [
        (QUARTER_CAR, (4500.0 + 500.0) * GRAVITY),
        (SPRUNG_MASS, 5000.0 * GRAVITY),
        (MOVING_FORCE, 1e5),
    ],
    ids=["quarter_car", "sprung_mass", "moving_force"],
)
def test_other_vehicles_at_rest(vehicle, weight):
    sim = simulate(at_rest_model(vehicle, "monolithic"), warn=False)
    np.testing.assert_allclose(sim.contact_force[:, 0], weight, rtol=1e-9)
    if sim.vehicle.n_dof:
        assert np.max(np.abs(sim.acceleration_clean)) < 1e-7


# --------------------------------------------------------------------------- warnings, contact


def test_loss_of_contact_on_a_rough_road(paper_pair):
    light = dict(type="quarter_car", m_s=100.0, m_u=20.0, c_s=500.0, k_s=1e4, k_u=2e5)
    sim = simulate(make_model(light, road={"class": "E"}), warn=False)
    ds = sim.to_dataset()
    lost = sim.loss_of_contact
    assert lost.any()
    assert ds.attrs["loss_of_contact_steps"] == int(lost.any(axis=1).sum()) > 100
    assert sim.contact_force.min() < 0
    # The paper vehicle on its class-A road keeps contact.
    assert not paper_pair[0].loss_of_contact.any()
    assert paper_pair[0].to_dataset().attrs["loss_of_contact_steps"] == 0


def test_coarse_time_step_warns():
    with pytest.warns(UserWarning) as record:
        simulate(make_model(scenario=dict(dt=0.01, duration=1.0)))
    messages = [str(w.message) for w in record]
    assert any(m.startswith("[scenario] dt = 0.01 s resolves bridge mode 1") for m in messages)
    model = make_model()
    msgs = time_step_warnings(build_vehicle(model.vehicle), _bridge(model), 0.01)
    assert msgs and all(m.startswith("[scenario] dt = 0.01 s") for m in msgs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the paper's 1 ms resolves every checked mode
        assert time_step_warnings(build_vehicle(model.vehicle), _bridge(model), 1e-3) == []


def _bridge(model):
    from vbi_bayes.physics.bridge import Bridge

    return Bridge(model.bridge)


# --------------------------------------------------------------------------- noise


@pytest.mark.parametrize("kind", ["uniform", "gaussian"])
def test_noise_percent_for_a_density_gives_its_sd(paper_pair, kind):
    """ADXL355 (2.2e-4 m/s^2/sqrt(Hz)) at 1 kHz: white over 0..500 Hz, sd = density x
    sqrt(500) = 4.93e-3 m/s^2, the sd of the noise the percent level makes."""
    sim = paper_pair[0]
    peak = noise_amplitude(sim.acceleration_clean, sim.vehicle, 100.0)
    p = noise_percent_for_density(ADXL355_NOISE_DENSITY, 1e-3, peak, kind)
    assert ADXL355_NOISE_DENSITY == pytest.approx(2.2065e-4, rel=1e-4)
    noise = sim.measure(MeasurementConfig(p, kind, 5)) - sim.acceleration_clean
    # 4 x 8000 samples: the sample sd within 1.5 % (its own sd is 0.4-0.6 % of the sd)
    assert np.std(noise) == pytest.approx(2.2065e-4 * np.sqrt(500.0), rel=0.015)
    with pytest.raises(ConfigError, match="noise kind 'ar1'"):
        noise_percent_for_density(2e-4, 1e-3, peak, "ar1")


def test_uniform_noise_bounded_by_A(paper_pair):
    sim = paper_pair[0]
    clean = sim.acceleration_clean
    A = 0.01 * np.max(np.abs(clean[:, 2:4]))  # 1 % of the largest unsprung acceleration
    assert noise_amplitude(clean, sim.vehicle, 1.0) == pytest.approx(A, rel=1e-15)
    noise = sim.measure(MeasurementConfig(1.0, "uniform", 3)) - clean
    assert np.max(np.abs(noise)) <= A
    assert np.max(np.abs(noise)) > 0.999 * A
    for j in range(4):  # the same amplitude on every channel, std A / sqrt(3)
        assert np.max(np.abs(noise[:, j])) > 0.99 * A
        assert np.std(noise[:, j]) == pytest.approx(A / np.sqrt(3), rel=0.03)
    assert abs(np.mean(noise)) < 5 * A / np.sqrt(3 * noise.size)
    # Independent per sample and channel.
    assert abs(np.corrcoef(noise[1:, 0], noise[:-1, 0])[0, 1]) < 0.05
    assert abs(np.corrcoef(noise[:, 0], noise[:, 1])[0, 1]) < 0.05


def test_gaussian_noise_std_A_and_seeded(paper_pair):
    sim = paper_pair[0]
    clean = sim.acceleration_clean
    A = 0.01 * np.max(np.abs(clean[:, 2:4]))
    noise = measurement_noise(clean, sim.vehicle, 1.0, "gaussian", 11)
    assert np.std(noise) == pytest.approx(A, rel=0.02)
    np.testing.assert_array_equal(noise, measurement_noise(clean, sim.vehicle, 1.0, "gaussian", 11))
    assert not np.array_equal(noise, measurement_noise(clean, sim.vehicle, 1.0, "gaussian", 12))
    np.testing.assert_array_equal(sim.measure(MeasurementConfig(0.0, "gaussian", 1)), clean)
    a = sim.measure(MeasurementConfig(0.01, "uniform", 7))
    np.testing.assert_array_equal(a, sim.measure(MeasurementConfig(0.01, "uniform", 7)))


def test_simulation_is_deterministic(paper_pair):
    again = simulate(make_model(measurement=dict(noise_percent=0.01)), warn=False)
    np.testing.assert_array_equal(again.acceleration_clean, paper_pair[0].acceleration_clean)
    np.testing.assert_array_equal(again.road_profile, paper_pair[0].road_profile)


def test_contact_forces_obey_newtons_law_on_the_vehicle(paper_pair):
    """docs/model.md section 3: the dynamic tyre force from the unsprung-mass equation, and the
    vertical force balance of the whole vehicle, sum_i (P_i - W_i) = m_s z_G'' + m_u1 z_u1''
    + m_u2 z_u2'' - f (engine force f upward on the body, P downward on the road)."""
    sim = paper_pair[0]
    p, r = sim.model.vehicle, sim.response
    z, zd, zdd = r.z, r.z_dot, r.z_ddot
    dyn = sim.contact_force - sim.vehicle.static_loads
    scale = np.max(np.abs(dyn))
    for i, (m_u, c_s, k_s) in enumerate([(p.m_u1, p.c_s1, p.k_s1), (p.m_u2, p.c_s2, p.k_s2)]):
        tyre = m_u * zdd[:, 2 + i] + c_s * (zd[:, 2 + i] - zd[:, i]) + k_s * (z[:, 2 + i] - z[:, i])
        assert np.max(np.abs(dyn[:, i] - tyre)) < 1e-12 * scale
    l = p.d1 + p.d2  # noqa: E741
    z_g = (p.d2 * zdd[:, 0] + p.d1 * zdd[:, 1]) / l
    total = p.m_s * z_g + p.m_u1 * zdd[:, 2] + p.m_u2 * zdd[:, 3] - sim.engine_force
    assert np.max(np.abs(dyn.sum(axis=1) - total)) < 1e-12 * scale
    assert np.max(np.abs(sim.engine_force)) == pytest.approx(1000.0, rel=1e-3)
