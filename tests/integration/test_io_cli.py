"""The dataset file (vbi_bayes.io) and the command line (vbi_bayes.cli).

The CLI is driven in-process through ``cli.main([...])``; every user error must come back as
exit code 2 with exactly one ``error: ...`` line on stderr that names the culprit, and leave no
output file (nor a temporary file) behind.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from vbi_bayes import __version__, cli
from vbi_bayes.config import load_model, model_to_dict, model_to_toml
from vbi_bayes.errors import DataError
from vbi_bayes.io import dataset_model, read_dataset, validate_measurement, write_dataset
from vbi_bayes.simulation import simulate

VARIABLES = {
    "acceleration": ("time", "channel"),
    "acceleration_clean": ("time", "channel"),
    "displacement_clean": ("time", "channel"),
    "axle_position": ("time", "axle"),
    "contact_force": ("time", "axle"),
    "road_profile": ("time", "axle"),
    "bridge_profile": ("time", "axle"),
    "bridge_midspan_displacement": ("time",),
    "engine_force": ("time",),
    "coupling_iterations": ("time",),
}
ATTRS = (
    "model_toml",
    "vbi_bayes_version",
    "road_seed",
    "noise_seed",
    "noise_percent",
    "noise_kind",
    "noise_amplitude",
    "vehicle_type",
    "coupling",
    "dt",
    "speed",
    "x0",
    "loss_of_contact_steps",
    "max_coupling_iterations",
)
SHORT = ["--set", "scenario.duration=4.0"]  # the front axle is on the bridge from t = 2 s


def run(argv):
    """cli.main(argv) -> (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sim")
    path = folder / "paper.nc"
    code, out, err = run(["simulate", "paper2021", "-o", path])
    assert code == 0, err
    return path, out, err


# --------------------------------------------------------------------------- simulate


def test_simulate_prints_a_summary(simulated):
    path, out, err = simulated
    assert err == ""
    assert "steps: 8000" in out
    assert "max coupling iterations: 1" in out
    assert "loss-of-contact steps: 0" in out
    assert "bridge midspan min: -0.348" in out
    assert out.strip().splitlines()[-1] == f"wrote {path}"


def test_dataset_schema_and_round_trip(simulated):
    path, _, _ = simulated
    ds = read_dataset(path)
    assert list(ds["channel"].values) == ["z_s1", "z_s2", "z_u1", "z_u2"]
    assert list(ds["axle"].values) == ["front", "rear"]
    np.testing.assert_allclose(ds["time"].values, 1e-3 * np.arange(8000), rtol=0, atol=1e-15)
    assert ds["time"].attrs["units"] == "s"
    for name, dims in VARIABLES.items():
        assert ds[name].dims == dims, name
        assert "units" in ds[name].attrs, name
    assert ds["contact_force"].attrs["positive"] == "down"
    for name in ATTRS:
        assert name in ds.attrs, name
    assert ds.attrs["vbi_bayes_version"] == __version__
    assert ds.attrs["road_seed"] == 2021 and ds.attrs["noise_seed"] == 7
    # The file holds exactly what the simulator returns.
    model = load_model("paper2021")
    expected = simulate(model).to_dataset()
    xr.testing.assert_identical(ds.drop_attrs(), expected.drop_attrs())
    assert {k: str(v) for k, v in ds.attrs.items()} == {
        k: str(v) for k, v in expected.attrs.items()
    }
    # ... and the model it was made with.
    assert dataclasses.replace(dataset_model(ds), source=model.source) == model
    assert str(path) in dataset_model(ds).source


def test_same_seed_same_file(tmp_path):
    a, b, c = tmp_path / "a.nc", tmp_path / "b.nc", tmp_path / "c.nc"
    for path, seed in ((a, 5), (b, 5), (c, 6)):
        assert (
            run(["simulate", "paper2021", "-o", path, "--noise", "0.01", "--seed", seed, *SHORT])[0]
            == 0
        )
    assert a.read_bytes() == b.read_bytes()
    da, dc = read_dataset(a), read_dataset(c)
    assert dc.attrs["noise_seed"] == 6
    np.testing.assert_array_equal(da["acceleration_clean"], dc["acceleration_clean"])
    assert not np.array_equal(da["acceleration"], dc["acceleration"])


def test_set_and_noise_take_effect(tmp_path):
    a, b = tmp_path / "a.nc", tmp_path / "b.nc"
    assert run(["simulate", "paper2021", "-o", a, *SHORT])[0] == 0
    code, out, _ = run(
        ["simulate", "paper2021", "-o", b, *SHORT, "--set", "road.class=B", "--noise", "0.5"]
    )
    assert code == 0
    da, db = read_dataset(a), read_dataset(b)
    assert da.sizes["time"] == 4000
    assert dataset_model(db).road.road_class == "B"
    # Class B has 4 times the PSD of class A: twice the profile for the same seed.
    np.testing.assert_allclose(db["road_profile"], 2 * da["road_profile"], rtol=1e-12, atol=1e-15)
    assert db.attrs["noise_percent"] == 0.5 and "uniform 0.5 %" in out
    noise = (db["acceleration"] - db["acceleration_clean"]).values
    A = 0.005 * np.max(np.abs(db["acceleration_clean"].sel(channel=["z_u1", "z_u2"]).values))
    assert db.attrs["noise_amplitude"] == pytest.approx(A, rel=1e-12)
    assert 0.99 * A < np.max(np.abs(noise)) <= A
    np.testing.assert_array_equal(da["acceleration"], da["acceleration_clean"])


def test_model_file_and_warnings(tmp_path):
    """A model file by path; a coarse dt and a lifting wheel print one warning line each."""
    d = model_to_dict(load_model("paper2021"))
    d["vehicle"] = dict(type="quarter_car", m_s=100.0, m_u=20.0, c_s=500.0, k_s=1e4, k_u=2e5)
    d["road"]["class"] = "E"
    model_file = tmp_path / "light.toml"
    from vbi_bayes.config import parse_model

    model_file.write_text(model_to_toml(parse_model(d)))
    out_file = tmp_path / "light.nc"
    code, out, err = run(["simulate", model_file, "-o", out_file, "--set", "scenario.dt=0.005"])
    assert code == 0
    lines = err.strip().splitlines()
    assert lines and all(line.startswith("warning: ") for line in lines)
    assert any("dt = 0.005 s resolves" in line for line in lines)
    assert any("front wheel loses contact" in line for line in lines)
    assert read_dataset(out_file).attrs["loss_of_contact_steps"] > 0
    assert list(read_dataset(out_file)["channel"].values) == ["z_s", "z_u"]


# --------------------------------------------------------------------------- plot-sim, demo


def test_plot_sim_writes_a_png(simulated, tmp_path):
    path, _, _ = simulated
    fig = tmp_path / "fig.png"
    code, out, err = run(["plot-sim", path, "-o", fig])
    assert code == 0, err
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert fig.stat().st_size > 50_000
    assert listing(tmp_path) == {"fig.png"}


@pytest.mark.slow
def test_demo_runs_the_whole_pipeline(tmp_path):
    folder = tmp_path / "demo"
    code, out, err = run(["demo", "-o", folder, "--steps", "600", "--walkers", "8"])
    assert code == 0, err
    assert {"data.nc", "simulation.png", "posterior.nc", "report"} <= listing(folder)
    assert f"wrote {folder / 'data.nc'}" in out and f"wrote {folder / 'simulation.png'}" in out
    assert (folder / "report" / "index.html").stat().st_size > 1000
    ds = read_dataset(folder / "data.nc")
    assert ds.attrs["noise_percent"] == 0.01 and ds.attrs["noise_kind"] == "uniform"
    assert not np.array_equal(ds["acceleration"], ds["acceleration_clean"])


def test_identification_commands(tmp_path):
    data = tmp_path / "d.nc"
    assert run(["simulate", "paper2021", "-o", data])[0] == 0
    code, out, err = run(["objective", data, "--param", "EI_1=1.1", "--json"])
    assert code == 0, err
    J10 = json.loads(out)["J"]
    code, out, _ = run(["objective", data, "--param", "EI_1=1.0", "--json"])
    assert json.loads(out)["J"] < 1e-12 * J10
    code, out, err = run(["scan", data, "--param", "EI", "--range", "0.8:1.2:21", "-o",
                          tmp_path / "s.nc", "--plot", tmp_path / "s.png"])  # fmt: skip
    assert code == 0, err
    assert "minimum: EI = 1" in out and (tmp_path / "s.png").stat().st_size > 1000
    code, out, err = run(["fit", data, "--free", "rhoA", "--method", "global", "--json"])
    assert code == 0, err
    assert abs(json.loads(out)["estimate"]["rhoA"] - 1.0) < 1e-4
    code, out, err = run(["fit", data, "--free", "EI", "--x0", "EI=0.8", "--json"])
    assert code == 0, err
    result = json.loads(out)
    assert abs(result["estimate"]["EI"] - 1.0) < 1e-4 and result["evaluations"] > 5
    expect_error(["objective", data, "--param", "EX=1"], tmp_path, "EX", "valid names")
    expect_error(["scan", data, "--param", "EI", "--range", "1:2", "-o", tmp_path / "x.nc"],
                 tmp_path, "--range")  # fmt: skip
    # a parameter in its own unit (nominal 0) takes a value, 0 included: delay_body = 0 is
    # the record's own model (J at round-off), 1 ms off it is not; a lead is non-physical
    code, out, err = run(["objective", data, "--param", "delay_body=0", "--json"])
    assert code == 0, err
    assert json.loads(out)["J"] < 1e-12 * J10
    code, out, _ = run(["objective", data, "--param", "delay_body=0.001", "--json"])
    assert json.loads(out)["J"] > 1e-3 * J10
    expect_error(["objective", data, "--param", "delay_body=-0.001"], tmp_path,
                 "delay_body=-0.001", "own unit >= 0")  # fmt: skip


def test_import_csv(tmp_path):
    t = np.arange(200) * 0.001
    rows = ["time,z_s1,z_s2,z_u1,z_u2"] + [f"{v},0.1,0.2,0.3,0.4" for v in t]
    good = tmp_path / "good.csv"
    good.write_text("\n".join(rows) + "\n")
    code, out, err = run(["import-csv", good, "-o", tmp_path / "m.nc", "--speed", "10",
                          "--x0", "-20"])  # fmt: skip
    assert code == 0, err
    ds = read_dataset(tmp_path / "m.nc")
    assert ds.attrs["speed"] == 10.0 and list(ds["channel"].values) == ["z_s1", "z_s2", "z_u1",
                                                                           "z_u2"]  # fmt: skip
    assert ds.attrs["lane"] == 1
    code, _, err = run(["import-csv", good, "-o", tmp_path / "l.nc", "--speed", "10", "--x0",
                        "-20", "--lane", "3"])  # fmt: skip
    assert code == 0, err
    assert read_dataset(tmp_path / "l.nc").attrs["lane"] == 3
    expect_error(["import-csv", good, "-o", tmp_path / "z.nc", "--speed", "10", "--x0", "0",
                  "--lane", "0"], tmp_path, "--lane 0")  # fmt: skip
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(rows[:6] + ["0.005,nan,0.2,0.3,0.4"] + rows[7:]) + "\n")
    expect_error(["import-csv", bad, "-o", tmp_path / "b.nc", "--speed", "10", "--x0", "0"],
                 tmp_path, "bad.csv", "NaN")  # fmt: skip
    missing = tmp_path / "missing.csv"
    missing.write_text("time,z_s1,z_s2,z_u1\n0,1,2,3\n0.001,1,2,3\n")
    expect_error(["import-csv", missing, "-o", tmp_path / "c.nc", "--speed", "10", "--x0", "0"],
                 tmp_path, "z_u2")  # fmt: skip
    expect_error(["import-csv", good, "-o", tmp_path / "e.nc", "--x0", "0"], tmp_path, "speed")


@pytest.mark.slow
def test_sample_report_and_resume(tmp_path):
    data = tmp_path / "d.nc"
    assert run(["simulate", "paper2021", "-o", data, "--noise", "0.01"])[0] == 0
    argv = ["sample", data, "--free", "rhoA", "--walkers", "8", "--steps", "400",
            "--min-steps", "400", "--no-progress", "--checkpoint", tmp_path / "c.h5",
            "-o", tmp_path / "p.nc"]  # fmt: skip
    code, out, err = run(argv)
    assert code == 0, err
    code, out, err = run(["report", tmp_path / "p.nc", "-o", tmp_path / "rep"])
    assert code == 0, err
    assert (tmp_path / "rep" / "corner.png").exists() and (tmp_path / "rep" / "index.html").exists()
    # A second run on the same checkpoint without --resume is refused; with it, it completes.
    expect_error(argv[:-2] + ["-o", tmp_path / "q.nc"], tmp_path, "resume")
    assert run(argv[:-2] + ["--resume", "-o", tmp_path / "q.nc"])[0] == 0
    expect_error(["sample", data, "--free", "rhoA", "--prior", "rhoA=unifrom:0:1", "-o",
                  tmp_path / "z.nc"], tmp_path, "unifrom")  # fmt: skip


@pytest.mark.slow
def test_sample_grid_engine_modes_report_and_resume_errors(tmp_path):
    data = tmp_path / "d.nc"
    assert run(["simulate", "paper2021", "-o", data, "--noise", "0.3"])[0] == 0
    argv = ["sample", data, "--free", "rhoA", "--prior", "rhoA=uniform:0.5:3", "--sampler",
            "grid", "--no-progress", "-o", tmp_path / "g.nc"]  # fmt: skip
    code, out, err = run(argv)
    assert code == 0, err
    # no steps or tau for the grid; the verdict on the model follows the sampler's
    assert "sampler grid, converged 1, model adequate, evaluations " in out
    # the multimodal posterior is said on stderr, as in the report
    assert "warning: modes: the posterior is multimodal" in err
    code, out, err2 = run(["report", tmp_path / "g.nc", "-o", tmp_path / "rep"])
    assert code == 0, err2
    assert err2.splitlines()[: len(err.splitlines())] == err.splitlines()
    modes = (tmp_path / "rep" / "modes.csv").read_text().splitlines()
    assert len(modes) >= 4  # header and at least three modes above 0.1 %
    assert (tmp_path / "rep" / "scan.png").stat().st_size > 10_000
    assert "<h2>Modes</h2>" in (tmp_path / "rep" / "index.html").read_text()
    missing = ["--checkpoint", tmp_path / "none.npz", "--resume", "-o", tmp_path / "x.nc"]
    expect_error(argv[:-2] + missing, tmp_path, "none.npz", "does not exist")
    expect_error(["sample", data, "--free", "EI,I_s", "-o", tmp_path / "y.nc"], tmp_path,
                 "I_s", "constant")  # fmt: skip
    expect_error(["sample", data, "--free", "EI,rhoA,damping_ratio", "--sampler", "grid",
                  "--checkpoint", tmp_path / "c3.npz", "-o", tmp_path / "w.nc"], tmp_path,
                 "1 or 2 free parameters")  # fmt: skip


# --------------------------------------------------------------------------- errors


def expect_error(argv, folder: Path, *culprits: str) -> str:
    before = listing(folder)
    code, out, err = run(argv)
    assert code == 2, (out, err)
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for culprit in culprits:
        assert culprit in lines[0], (culprit, lines[0])
    assert listing(folder) == before  # no output, no temporary file
    return lines[0]


def test_misspelled_key(tmp_path):
    out = tmp_path / "x.nc"
    expect_error(
        ["simulate", "paper2021", "-o", out, "--set", "vehicle.m_ss=1"],
        tmp_path,
        "m_ss",
        "[vehicle]",
    )


def test_negative_mass(tmp_path):
    out = tmp_path / "x.nc"
    expect_error(
        ["simulate", "paper2021", "-o", out, "--set", "vehicle.m_s=-9000"], tmp_path, "m_s", "-9000"
    )


def test_negative_noise(tmp_path):
    expect_error(
        ["simulate", "paper2021", "-o", tmp_path / "x.nc", "--noise", "-1"],
        tmp_path,
        "noise_percent",
    )


def test_missing_model_file(tmp_path):
    expect_error(
        ["simulate", tmp_path / "nothere.toml", "-o", tmp_path / "x.nc"], tmp_path, "nothere.toml"
    )
    expect_error(
        ["simulate", "paper2099", "-o", tmp_path / "x.nc"], tmp_path, "paper2099", "preset"
    )


def test_output_folder_missing(tmp_path):
    out = tmp_path / "no" / "x.nc"
    expect_error(["simulate", "paper2021", "-o", out, *SHORT], tmp_path, str(out))


def test_unreadable_dataset(tmp_path):
    text = tmp_path / "text.nc"
    text.write_text("time,acc\n0,1\n")
    expect_error(["plot-sim", text, "-o", tmp_path / "f.png"], tmp_path, "text.nc", "not a NetCDF")
    truncated = tmp_path / "trunc.nc"
    truncated.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(100))
    expect_error(["plot-sim", truncated, "-o", tmp_path / "f.png"], tmp_path, "trunc.nc")
    expect_error(
        ["plot-sim", tmp_path / "gone.nc", "-o", tmp_path / "f.png"],
        tmp_path,
        "gone.nc",
        "not found",
    )


def test_nan_in_acceleration(simulated, tmp_path):
    ds = read_dataset(simulated[0])
    ds["acceleration"][1234, 2] = np.nan
    bad = tmp_path / "nan.nc"
    write_dataset(ds, bad)
    line = expect_error(
        ["plot-sim", bad, "-o", tmp_path / "f.png"], tmp_path, "nan.nc", "NaN", "acceleration"
    )
    assert "z_u1" in line and "1.234" in line


def test_usage_errors_are_one_line(tmp_path):
    expect_error(["simulate", "paper2021"], tmp_path, "-o/--output")
    expect_error(["fly"], tmp_path, "fly")
    assert run(["--version"])[0] == 0


# --------------------------------------------------------------------------- io


def small_measurement(n=50, dt=0.01) -> xr.Dataset:
    t = dt * np.arange(n)
    acc = np.stack([np.sin(t), np.cos(t)], axis=-1)
    return xr.Dataset(
        {"acceleration": (("time", "channel"), acc)},
        coords={"time": t, "channel": ["z_u1", "z_u2"]},
    )


@pytest.mark.parametrize(
    ("damage", "culprit"),
    [
        (lambda ds: ds.drop_vars("acceleration"), "missing variable 'acceleration'"),
        (lambda ds: ds.drop_vars("time"), "missing coordinate 'time'"),
        (lambda ds: ds.transpose("channel", "time"), "dims ('channel', 'time')"),
        (lambda ds: ds.drop_vars("channel"), "missing coordinate 'channel'"),
        (lambda ds: ds.assign_coords(channel=["a", "a"]), "repeats"),
        (lambda ds: ds.assign_coords(time=ds.time.values[::-1]), "not strictly increasing"),
        (
            lambda ds: ds.assign_coords(time=ds.time.values * (1 + 0.01 * (ds.time.values > 0.2))),
            "not uniformly spaced",
        ),
        (lambda ds: ds.isel(time=[0]), "need at least 2"),
        (lambda ds: ds.where(ds.time != 0.1, np.inf), "non-finite"),
    ],
    ids=[
        "no-acc",
        "no-time",
        "dims",
        "no-channel",
        "dup-channel",
        "decreasing",
        "nonuniform",
        "one-sample",
        "inf",
    ],
)
def test_validate_measurement_names_the_culprit(damage, culprit, tmp_path):
    ds = damage(small_measurement())
    with pytest.raises(DataError, match="^src.csv: ") as exc:
        validate_measurement(ds, "src.csv")
    assert culprit in str(exc.value) and "\n" not in str(exc.value)
    # The same check runs on reading a file, naming the file.
    path = tmp_path / "m.nc"
    write_dataset(ds, path)
    with pytest.raises(DataError, match=f"^{path}: ") as exc:
        read_dataset(path)
    assert culprit in str(exc.value)


def test_validate_accepts_a_plain_measurement():
    ds = small_measurement()
    assert validate_measurement(ds, "m") is ds


def test_write_is_atomic(tmp_path):
    path = tmp_path / "keep.nc"
    good = small_measurement()
    write_dataset(good, path)
    before = path.read_bytes()
    bad = good.assign_attrs(nested={"a": 1})  # NetCDF attributes cannot be tables
    with pytest.raises(DataError, match="keep.nc"):
        write_dataset(bad, path)
    assert path.read_bytes() == before
    assert listing(tmp_path) == {"keep.nc"}
    # The temporary file is private (0600); the result has the mode a plain open() gives.
    plain = tmp_path / "plain"
    plain.write_bytes(b"")
    assert path.stat().st_mode & 0o777 == plain.stat().st_mode & 0o777


def test_dataset_model_needs_the_attribute():
    with pytest.raises(DataError, match="model_toml"):
        dataset_model(small_measurement())
