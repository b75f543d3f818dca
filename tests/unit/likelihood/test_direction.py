"""Passes towards -x: the kinematics, one road for both directions, the inverse map on
absolute positions (an asymmetric damage stays where it is), campaigns, CSV records and the
cross-pass term, which joins the passes of each direction."""

from __future__ import annotations

import numpy as np
import pytest
from noise_fixtures import dense_log_density, interpolation_matrix, road_noise_maps

from vbi_bayes.campaign import PassSpec, plan_campaign, read_campaign
from vbi_bayes.config import load_model
from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.identify.inverse import InverseProblem, Measurement
from vbi_bayes.io import read_csv_measurement
from vbi_bayes.likelihood.cross_pass import CrossPassTerm
from vbi_bayes.physics.kinematics import front_axle_motion
from vbi_bayes.simulation import build_road, simulate

#: 6 elements, 20 % of EI lost over 5..10 m (element 2 of 6): not symmetric about midspan.
DAMAGED = ["bridge.damage=[{x_start = 5.0, x_end = 10.0, reduction = 0.2}]"]
BACK = ["scenario.direction=-1", "scenario.x0=60.0"]  # from 60 m down to -20 m


def _problem(model, free):
    ds = simulate(model, warn=False).to_dataset()
    return InverseProblem(Measurement.from_dataset(ds, list(ds["channel"].values)), model, free)


def test_kinematics_towards_minus_x():
    sc = load_model("paper2021", [*BACK, "scenario.acceleration=-0.5"]).scenario
    x, v = front_axle_motion(sc)
    t = sc.time
    np.testing.assert_allclose(x, 60.0 - 10.0 * t + 0.25 * t * t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v, -(10.0 - 0.5 * t), rtol=0, atol=1e-12)


@pytest.mark.slow
def test_both_directions_roll_over_one_road():
    ahead = simulate(load_model("paper2021"), warn=False).to_dataset()
    back = simulate(load_model("paper2021", BACK), warn=False).to_dataset()
    x_ahead = ahead["axle_position"].values  # (time, axle)
    x_back = back["axle_position"].values
    assert np.all(np.diff(x_back[:, 0]) < 0)  # going towards -x
    np.testing.assert_allclose(x_back[:, 1] - x_back[:, 0], 3.0, rtol=0, atol=1e-12)  # behind
    road = build_road(load_model("paper2021"))
    for x, ds in ((x_ahead, ahead), (x_back, back)):
        np.testing.assert_allclose(ds["road_profile"].values, road(x), rtol=0, atol=1e-15)
    assert int(back.attrs["direction"]) == -1 and int(ahead.attrs["direction"]) == 1


def test_the_inverse_map_keeps_an_asymmetric_damage_in_place():
    """Per-element EI against the intact model: J is at round-off at the true multipliers
    (0.8 in element 2) and not at their mirror image (element 5), whichever way the pass went."""
    for extra in ([], BACK):
        model = load_model("paper2021", [*DAMAGED, *extra])
        intact = load_model("paper2021", extra)
        ds = simulate(model, warn=False).to_dataset()
        meas = Measurement.from_dataset(ds, list(ds["channel"].values))
        assert meas.direction == (-1 if extra else 1)
        problem = InverseProblem(meas, intact, [f"EI_{j}" for j in range(1, 7)])
        true = 1.0 - np.array([0.0, 0.2, 0.0, 0.0, 0.0, 0.0])
        J = problem.objective(np.stack([true, true[::-1], np.ones(6)]))
        assert J[0] < 1e-24 and J[1] > 1e6 * max(J[0], 1e-30) and J[2] > 1e6 * max(J[0], 1e-30)


@pytest.mark.slow
def test_a_varying_speed_towards_minus_x():
    problem = _problem(load_model("paper2021", [*BACK, "scenario.acceleration=-0.4"]),
                       ["EI", "rhoA"])  # fmt: skip
    assert problem.measurement.x_front is not None and problem.measurement.direction == -1
    J = problem.objective(np.array([[1.0, 1.0], [1.01, 1.0]]))
    assert J[0] < 1e-18 < 1e-6 * J[1]


def test_profile_tables_and_bad_directions():
    rows = [[0.0, 60.0], [4.0, 20.0], [8.0, -20.0]]
    sc = load_model("paper2021", [*BACK, f"scenario.profile={rows!r}"]).scenario
    np.testing.assert_allclose(front_axle_motion(sc)[0][[0, 4000]], [60.0, 20.0], atol=1e-9)
    with pytest.raises(ConfigError, match="positions must decrease"):
        load_model("paper2021", ["scenario.direction=-1", "scenario.profile=[[0.0, -20.0], "
                                 "[8.0, 60.0]]"])  # fmt: skip
    with pytest.raises(ConfigError, match=r"direction: 1 \(towards \+x\) or -1"):
        load_model("paper2021", ["scenario.direction=2"])


def test_a_campaign_pass_the_other_way_covers_the_same_stretch(tmp_path):
    spec = tmp_path / "c.toml"
    spec.write_text("[[campaign.pass]]\n[[campaign.pass]]\ndirection = -1\nspeed = 12.5\n")
    seed, specs = read_campaign(spec)
    assert specs[1] == PassSpec(speed=12.5, direction=-1)
    ahead, back = plan_campaign(load_model("paper2021"), specs, seed)
    assert back.model.scenario.direction == -1 and back.model.scenario.x0 == 60.0
    x_back = front_axle_motion(back.model.scenario)[0]
    assert x_back[0] == 60.0 and x_back[-1] == pytest.approx(-20.0, abs=0.013)
    # a model going towards -x: its passes go that way unless they say otherwise
    back_model = load_model("paper2021", BACK)
    plan = plan_campaign(back_model, [PassSpec(speed=8.0), PassSpec(direction=1)], seed=1)
    assert [p.model.scenario.direction for p in plan] == [-1, 1]
    assert plan[1].model.scenario.x0 == -20.0  # where the model's travel ends
    spec.write_text("[[campaign.pass]]\ndirection = 0\n")
    with pytest.raises(ConfigError, match=r"\[campaign\] pass 1: direction: 1 or -1"):
        read_campaign(spec)


def test_csv_records_towards_minus_x(tmp_path):
    t = np.arange(50) * 0.01
    path = tmp_path / "m.csv"
    rows = ["time,z_s1,z_s2,z_u1,z_u2,x_front"]
    rows += [f"{v},0.1,0.2,0.3,0.4,{60.0 - 10.0 * v - v * v}" for v in t]
    path.write_text("\n".join(rows) + "\n")
    channels = ["z_s1", "z_s2", "z_u1", "z_u2"]
    ds = read_csv_measurement(path, channels)
    meas = Measurement.from_dataset(ds, channels)
    assert ds.attrs["direction"] == -1 and meas.direction == -1
    np.testing.assert_allclose(meas.front_position(), 60.0 - 10.0 * t - t * t)
    with pytest.raises(DataError, match="runs towards -x; drop --direction 1"):
        read_csv_measurement(path, channels, direction=1)
    flat = tmp_path / "c.csv"
    flat.write_text("time,z_s1,z_s2,z_u1,z_u2\n" + "".join(f"{v},0,0,0,0\n" for v in t))
    ds = read_csv_measurement(flat, channels, speed=10.0, x0=60.0, direction=-1)
    np.testing.assert_allclose(Measurement.from_dataset(ds, channels).front_position(),
                               60.0 - 10.0 * t)  # fmt: skip


@pytest.mark.slow
def test_the_cross_pass_term_joins_each_direction_on_its_own():
    short = ["scenario.dt=0.01", "scenario.duration=6.0", "measurement.noise_percent=0.01"]
    model = load_model("paper2021", short)
    specs = [PassSpec(speed=10.0, direction=-1), PassSpec(speed=12.5, direction=-1),
             PassSpec(speed=9.0)]  # fmt: skip
    problems = []
    for p in plan_campaign(model, specs, seed=3):
        problems.append(_problem(p.model, ["EI", "rhoA"]))
    sds = (2e-4, 3e-4, 2.5e-4)
    theta = np.array([[1.0, 1.0], [1.02, 0.97]])
    mixed = CrossPassTerm(problems, sds)
    back = CrossPassTerm(problems[:2], sds[:2])
    np.testing.assert_allclose(mixed([theta] * 3), back([theta] * 2), rtol=1e-12)
    assert mixed.describe() == "cross-pass road term (lane 1 towards -x: passes 1, 2)"
    # the two passes towards -x against their dense Gaussian (as in test_cross_pass)
    ((e, d),) = back.contrasts([theta] * 2)
    assert problems[0].x.size > problems[1].x.size  # the reference: the slower pass
    rows, C = interpolation_matrix(-problems[1].x, -problems[0].x)  # along the travel
    bars = [p.roads(theta).road.mean(axis=1) for p in problems[:2]]
    np.testing.assert_allclose(d[0], bars[0] @ C.T - bars[1][:, rows], rtol=0,
                               atol=1e-9 * np.abs(d[0]).max())  # fmt: skip
    n = [p.x.size for p in problems[:2]]
    sizes = np.cumsum([0, n[0], n[1], rows.size])
    maps = []
    for k, problem in enumerate(problems[:2]):
        for axle, axle_maps in enumerate(road_noise_maps(problem)):
            for _, A in axle_maps:
                block = np.zeros((sizes[-1], A.shape[1]))
                block[sizes[k] : sizes[k + 1]] = A if axle == 0 else -A
                block[sizes[2] :] = 0.5 * (C @ A) if k == 0 else -0.5 * A[rows]
                maps.append(sds[k] * block)
    for s in range(2):
        r = np.concatenate([e[0][s], e[1][s], d[0][s]])
        own = dense_log_density(r[: sizes[2]], [m[: sizes[2]] for m in maps])
        want = dense_log_density(r, maps) - own
        assert back([theta[s : s + 1]] * 2)[0] == pytest.approx(want, rel=1e-7)
