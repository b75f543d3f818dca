"""Tyre damping c_u (docs/model.md sections 2 and 3) in the simulator against a slow reference.

The vehicle rides a rigid road that is smooth at the start and rough after the taper (no
bridge under it: it stops short of the span). The reference integrates the vehicle ODE
M z'' + C z' + K z = B (k_u u + c_u u') with scipy's DOP853 at tight tolerances, with the
road input u = R(x(t)) and its rate u' = v R'(x(t)) evaluated exactly; the simulator's
Newmark at dt = 0.2 ms agrees to 2.6e-6 of the peak acceleration (the scheme's O(dt^2)
error), where the damper changes it by 37-100 %. A rigid bridge crossed
by the half car gives the same answer (the bridge profile is ~1e-9 of the road).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from vbi_bayes.config import load_model, model_to_dict, parse_model
from vbi_bayes.errors import ConfigError
from vbi_bayes.physics.vehicle import build_vehicle
from vbi_bayes.simulation import build_road, simulate

PAPER = model_to_dict(load_model("paper2021"))
QUARTER = dict(type="quarter_car", m_s=4500.0, m_u=500.0, c_s=2e3, k_s=4.5e3, k_u=6e4)
DT = 2e-4


def model(vehicle: dict, x0: float = -200.0, duration: float = 2.0, rigid: bool = False):
    d = {name: dict(table) for name, table in PAPER.items()}
    d["vehicle"] = dict(vehicle)
    d["scenario"].update(x0=x0, duration=duration, dt=DT)
    d["road"].update({"class": "C", "n_harmonics": 200, "taper_length": 3.0})
    d["engine"]["amplitude"] = 0.0
    if rigid:
        d["bridge"]["EI"] = 1e6 * 1.56e11
    return parse_model(d, source="<tyre test>")


def reference(m) -> np.ndarray:
    """z'' at the simulator's samples from DOP853 on the vehicle ODE with the exact road."""
    veh = build_vehicle(m.vehicle)
    road = build_road(m)
    sc = m.scenario
    n, B = veh.n_dof, veh.contact_input_matrix()
    Minv = np.linalg.inv(veh.M)

    def road_in(t):
        x = sc.x0 + sc.speed * t - veh.axle_offsets
        r, slope = road.evaluate(x)
        return veh.contact_k * r + veh.contact_c * sc.speed * slope

    def rhs(t, s):
        z, zd = s[:n], s[n:]
        return np.r_[zd, Minv @ (B @ road_in(t) - veh.C @ zd - veh.K @ z)]

    t = sc.time
    sol = solve_ivp(rhs, (0.0, t[-1]), np.zeros(2 * n), method="DOP853", t_eval=t,
                    rtol=1e-11, atol=1e-14)  # fmt: skip
    assert sol.success
    return np.array([rhs(tk, sk)[n:] for tk, sk in zip(t, sol.y.T, strict=True)])


@pytest.mark.parametrize(
    ("vehicle", "rigid"),
    [
        (QUARTER | {"c_u": 1000.0}, False),
        (PAPER["vehicle"] | {"c_u1": 1000.0, "c_u2": 1500.0}, False),
        (PAPER["vehicle"] | {"c_u1": 1000.0, "c_u2": 1500.0}, True),
    ],
    ids=["quarter_car", "half_car", "half_car_rigid_bridge"],
)
def test_tyre_damping_against_an_ode_reference(vehicle, rigid):
    # Off the bridge (x0 = -200 m, 20 m travelled), or over a rigid one (x0 = -10 m).
    m = model(vehicle, x0=-10.0 if rigid else -200.0, rigid=rigid)
    sim = simulate(m, warn=False)
    ref = reference(m)
    undamped = {k: 0.0 for k in ("c_u", "c_u1", "c_u2") if k in vehicle}
    sim0 = simulate(model(vehicle | undamped, x0=-10.0 if rigid else -200.0, rigid=rigid),
                    warn=False)  # fmt: skip
    acc = sim.acceleration_clean
    err = np.max(np.abs(acc - ref), axis=0) / np.max(np.abs(ref), axis=0)
    effect = np.max(np.abs(acc - sim0.acceleration_clean), axis=0) / np.max(np.abs(ref), axis=0)
    print(f"\n[tyre] {m.vehicle.type}{' rigid bridge' if rigid else ''}: error vs DOP853 "
          f"{np.array2string(err, precision=2)}, effect of c_u "
          f"{np.array2string(effect, precision=2)} (of the peak, per channel)")  # fmt: skip
    assert np.all(err < 2e-5)
    assert np.all(effect > 100 * err)
    # The contact force includes the damper: P - W = k (u - z_u) + c (u' - z_u').
    veh = sim.vehicle
    sc = m.scenario
    slope = build_road(m).evaluate(sim.axle_position)[1]
    z, zd = sim.response.z[:, veh.contact_dof], sim.response.z_dot[:, veh.contact_dof]
    u, ud = sim.input_profile, sc.speed * slope
    dyn = veh.contact_k * (u - z) + veh.contact_c * (ud - zd)
    np.testing.assert_allclose(sim.contact_force - veh.static_loads, dyn,
                               atol=1e-6 * np.max(np.abs(dyn)))  # fmt: skip


def test_tyre_damping_defaults_to_zero_and_is_checked():
    cfg = load_model("paper2021").vehicle
    assert (cfg.c_u1, cfg.c_u2) == (0.0, 0.0)
    veh = build_vehicle(parse_model(
        {k: dict(v) for k, v in PAPER.items()} | {"vehicle": PAPER["vehicle"] | {"c_u1": 700.0}}
    ).vehicle)  # fmt: skip
    assert veh.C[2, 2] == 2000.0 + 700.0 and veh.C[3, 3] == 2000.0
    np.testing.assert_array_equal(veh.contact_c, [700.0, 0.0])
    with pytest.raises(ConfigError, match="c_u"):
        parse_model({k: dict(v) for k, v in PAPER.items()}
                    | {"vehicle": PAPER["vehicle"] | {"c_u2": -1.0}})  # fmt: skip
