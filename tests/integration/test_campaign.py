"""Campaigns of passes: `vbi-bayes simulate MODEL --passes N` and campaign files."""

from __future__ import annotations

import contextlib
import io
import json
import os

import numpy as np
import pytest

from vbi_bayes import cli
from vbi_bayes.campaign import output_paths, parse_speeds, spawn_seeds, write_all
from vbi_bayes.errors import ConfigError, DataError
from vbi_bayes.io import dataset_model, read_dataset
from vbi_bayes.simulation import build_road

SHORT = ["--set", "scenario.duration=4.0"]  # 40 m of travel: every pass covers -20..20 m


def run(argv):
    """cli.main(argv) -> (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    folder = tmp_path_factory.mktemp("campaign")
    argv = ["simulate", "paper2021", "--passes", 3, "--speeds", "8:14", "--seed", 5,
            "--noise", 0.01, "-o", folder / "camp.nc", *SHORT]  # fmt: skip
    code, out, err = run(argv)
    assert code == 0, err
    return folder, out


def test_passes_write_one_file_each_with_their_speeds_and_seeds(campaign):
    folder, out = campaign
    paths = sorted(folder.glob("*.nc"))
    assert [p.name for p in paths] == ["camp_01.nc", "camp_02.nc", "camp_03.nc"]
    data = [read_dataset(p) for p in paths]
    assert [ds.attrs["speed"] for ds in data] == [8.0, 11.0, 14.0]
    seeds = [int(ds.attrs["noise_seed"]) for ds in data]
    assert seeds == spawn_seeds(5, 3) and len(set(seeds)) == 3
    for k, ds in enumerate(data, 1):
        model = dataset_model(ds)
        assert model.measurement.seed == seeds[k - 1]  # recorded in the model too
        assert model.measurement.noise_percent == 0.01
        assert model.scenario.speed * model.scenario.duration == pytest.approx(40.0)
        assert (ds.attrs["campaign_pass"], ds.attrs["campaign_passes"]) == (k, 3)
        assert ds.attrs["campaign_seed"] == 5 and json.loads(ds.attrs["campaign_overrides"]) == []
        assert f"pass {k}/3: speed {ds.attrs['speed']:g} m/s" in out
    # Distinct noise: the noise of two passes over their common samples is uncorrelated.
    noise = [ds["acceleration"].values - ds["acceleration_clean"].values for ds in data]
    n = min(len(e) for e in noise)
    corr = np.corrcoef(noise[0][:n, 2], noise[1][:n, 2])[0, 1]
    assert abs(corr) < 0.1


def test_every_pass_sees_the_same_road_at_the_same_positions(campaign):
    folder, _ = campaign
    data = [read_dataset(p) for p in sorted(folder.glob("*.nc"))]
    road = build_road(dataset_model(data[0]))
    x_common = np.linspace(-10.0, 15.0, 101)
    profiles = []
    for ds in data:
        x = ds["axle_position"].values[:, 0]
        r = ds["road_profile"].values[:, 0]
        np.testing.assert_allclose(r, road(x), rtol=0, atol=1e-15)  # the same road function
        profiles.append(np.interp(x_common, x, r))
    # ... so at the same positions the passes agree to the resolution of their samples.
    spread = np.max(np.abs(np.array(profiles) - profiles[0]))
    assert spread < 1e-3 * np.max(np.abs(profiles[0])) + 1e-6
    assert np.max(np.abs(profiles[0])) > 1e-4  # a real (class A) road, not a zero one


def test_campaign_file_with_vehicles_and_seeds(tmp_path):
    spec = tmp_path / "c.toml"
    spec.write_text(
        "[campaign]\nseed = 11\n"
        '[[campaign.pass]]\nspeed = 9.0\nset = ["vehicle.m_s=9500.0"]\n'
        "[[campaign.pass]]\nseed = 3\n"
    )
    code, out, err = run(["simulate", "paper2021", "--campaign", spec, "-o", tmp_path, *SHORT])
    assert code == 0, err
    a, b = (read_dataset(tmp_path / f"pass_0{k}.nc") for k in (1, 2))
    ma, mb = dataset_model(a), dataset_model(b)
    assert (ma.vehicle.m_s, mb.vehicle.m_s) == (9500.0, 9000.0)
    assert (a.attrs["speed"], b.attrs["speed"]) == (9.0, 10.0)
    assert a.attrs["noise_seed"] == spawn_seeds(11, 2)[0] and b.attrs["noise_seed"] == 3
    assert json.loads(a.attrs["campaign_overrides"]) == ["vehicle.m_s=9500.0"]
    assert "--set vehicle.m_s=9500.0" in out
    assert (a.attrs["lane"], b.attrs["lane"]) == (1, 1)


def test_a_pass_in_another_lane_has_that_lanes_road(tmp_path):
    spec = tmp_path / "c.toml"
    spec.write_text("[[campaign.pass]]\n[[campaign.pass]]\nlane = 2\n[[campaign.pass]]\nlane = 2\n")
    code, out, err = run(["simulate", "paper2021", "--campaign", spec, "-o", tmp_path, *SHORT])
    assert code == 0, err
    data = [read_dataset(tmp_path / f"pass_0{k}.nc") for k in (1, 2, 3)]
    assert [ds.attrs["lane"] for ds in data] == [1, 2, 2]
    seeds = [dataset_model(ds).road.seed for ds in data]
    assert seeds == [2021, 2022, 2022]  # lane 2: the road seed + 1
    x = np.linspace(-10.0, 15.0, 51)
    lane1, lane2 = (build_road(dataset_model(data[k]))(x) for k in (0, 1))
    assert np.corrcoef(lane1, lane2)[0, 1] < 0.9  # another profile


def _bad(tmp_path, argv, *fragments):
    before = set(os.listdir(tmp_path))
    code, out, err = run(argv)
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 1, err
    for fragment in fragments:
        assert fragment in err, err
    assert set(os.listdir(tmp_path)) == before  # nothing written
    assert "pass 1/" not in out  # refused before any simulation


@pytest.mark.parametrize(
    "extra, fragments",
    [
        (["--passes", 3, "--speeds", "8,9"], ["--speeds 8,9: 2 speeds for 3 passes"]),
        (["--passes", 2, "--speeds", "8:x"], ["--speeds 8:x: expected V0:V1"]),
        (["--passes", 2, "--speeds", "0:9"], ["every speed must be a finite number > 0"]),
        (["--passes", 0], ["--passes 0: must be >= 1"]),
        (["--speeds", "8:9"], ["--speeds 8:9: needs --passes"]),
        (
            ["--passes", 2, "--set", "scenario.dt=-1"],
            ["--set scenario.dt=-1", "[scenario] dt: must be > 0"],
        ),
    ],
)
def test_bad_campaign_flags(tmp_path, extra, fragments):
    _bad(tmp_path, ["simulate", "paper2021", "-o", tmp_path / "c", *extra], *fragments)


def test_bad_campaign_files(tmp_path):
    spec = tmp_path / "c.toml"
    cases = [
        ('[[campaign.pass]]\nset = ["bridge.EI=1e11"]\n', "pass 1: override 'bridge.EI=1e11'"),
        ('[[campaign.pass]]\nset = ["road.seed=3"]\n', "the bridge, its road and the time grid"),
        ("[[campaign.pass]]\nseed = 4\n[[campaign.pass]]\nseed = 4\n",
         "pass 2: noise seed 4 is also the seed of pass 1"),
        ("[[campaign.pass]]\nspeed = -1\n", "[campaign] pass 1: speed: must be a number > 0"),
        ("[[campaign.pass]]\nspeeed = 1\n", "pass 1: unknown key 'speeed'"),
        ("[[campaign.pass]]\nlane = 0\n", "[campaign] pass 1: lane: must be an integer >= 1"),
        ("[campaign]\nseed = 1\n", "needs at least one [[campaign.pass]]"),
        ('[[campaign.pass]]\nset = ["vehicle.m_s=-1"]\n', "pass 1: --set vehicle.m_s=-1"),
    ]  # fmt: skip
    for text, fragment in cases:
        spec.write_text(text)
        _bad(tmp_path, ["simulate", "paper2021", "--campaign", spec, "-o", tmp_path / "c"],
             fragment)  # fmt: skip
    spec.write_text("[campaign]\nseed = 2\n[[campaign.pass]]\n")
    _bad(tmp_path, ["simulate", "paper2021", "--campaign", spec, "--seed", 1, "-o", tmp_path],
         "--seed 1:")  # fmt: skip
    _bad(tmp_path, ["simulate", "paper2021", "--campaign", spec, "--passes", 2, "-o", tmp_path],
         "--passes 2:", "has 1 passes")  # fmt: skip


def test_outputs_are_checked_before_any_work(tmp_path):
    _bad(tmp_path, ["simulate", "paper2021", "--passes", 2, "-o", tmp_path / "no" / "c"],
         "does not exist")  # fmt: skip
    (tmp_path / "c_02.nc").mkdir()  # the second pass's file is blocked by a folder
    _bad(tmp_path, ["simulate", "paper2021", "--passes", 2, "-o", tmp_path / "c"],
         "c_02.nc: dataset is a folder")  # fmt: skip


def test_output_names_and_speed_spreads(tmp_path):
    assert [p.name for p in output_paths(tmp_path / "run.nc", 3)] == [
        "run_01.nc", "run_02.nc", "run_03.nc"]  # fmt: skip
    assert output_paths(tmp_path, 100)[0] == tmp_path / "pass_001.nc"
    assert parse_speeds("8:14", 4) == (8.0, 10.0, 12.0, 14.0)
    assert parse_speeds("9", 1) == (9.0,) and parse_speeds("8,12", 2) == (8.0, 12.0)
    with pytest.raises(ConfigError, match="2 speeds for 1 passes"):
        parse_speeds("8,9", 1)


def test_random_speeds_are_uniform_draws_fixed_by_the_seed():
    drawn = parse_speeds("random:8:14", 2000, seed=5)
    assert drawn == parse_speeds("random:8:14", 2000, seed=5)  # the same campaign again
    assert drawn != parse_speeds("random:8:14", 2000, seed=6)
    assert 8.0 <= min(drawn) and max(drawn) < 14.0
    # U(8, 14): mean 11, sd 6 / sqrt(12) = 1.732; 2000 draws: the mean's sd is 0.039
    assert abs(np.mean(drawn) - 11.0) < 0.16 and abs(np.std(drawn) - 1.732) < 0.08
    with pytest.raises(ConfigError, match=r"--speeds random:14:8: expected"):
        parse_speeds("random:14:8", 3)


def test_simulate_random_speeds_cli(tmp_path):
    code, out, _ = run(["simulate", "paper2021", *SHORT, "--set", "scenario.dt=0.004",
                        "--passes", "3", "--speeds", "random:8:14", "--seed", "4",
                        "-o", tmp_path])  # fmt: skip
    assert code == 0, out
    speeds = [dataset_model(read_dataset(tmp_path / f"pass_0{k}.nc")).scenario.speed
              for k in (1, 2, 3)]  # fmt: skip
    assert speeds == list(parse_speeds("random:8:14", 3, seed=4))


def test_write_all_writes_all_or_none(tmp_path):
    import xarray as xr

    good = xr.Dataset({"a": ("t", np.arange(3.0))})
    bad = xr.Dataset({"a": ("t", np.arange(3.0))}, attrs={"bad": {"nested": 1}})
    with pytest.raises(DataError):
        write_all([good, bad], [tmp_path / "a.nc", tmp_path / "b.nc"])
    assert os.listdir(tmp_path) == []
    write_all([good, good], [tmp_path / "a.nc", tmp_path / "b.nc"])
    assert sorted(os.listdir(tmp_path)) == ["a.nc", "b.nc"]
