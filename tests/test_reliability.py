"""Reliability: nothing lost, nothing silent.

- kill -9 at random moments of a sampling run, then resume: the end is the uninterrupted run's
  (the one place a real process matters, so it runs the CLI in a subprocess);
- bad inputs across model files, overrides, CSV, NetCDF, checkpoints, outputs and flags: each
  exits with code 2 and one ``error:`` line that names the culprit, with no traceback and no
  file left behind (in-process, through ``cli.main``);
- a property-based fuzz of the model-file and CSV loaders: any input gives a result or a
  VBIError, never another exception.

The kill test drives the command line only, so it keeps its shape whatever engine samples.
"""

from __future__ import annotations

import contextlib
import io
import os
import random
import signal
import string
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vbi_bayes import cli
from vbi_bayes.config import load_model, model_to_dict, model_to_toml, parse_model
from vbi_bayes.errors import VBIError
from vbi_bayes.io import read_csv_measurement

CHANNELS = ("z_s1", "z_s2", "z_u1", "z_u2")


def run(argv) -> tuple[int, str, str]:
    """cli.main(argv) in-process -> (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def listing(folder: Path) -> dict[str, int]:
    """Every file and folder below ``folder`` with its size (folders: -1)."""
    return {
        str(p.relative_to(folder)): (p.stat().st_size if p.is_file() else -1)
        for p in folder.rglob("*")
    }


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """A folder with a short noisy dataset, a posterior of it, a CSV and a few bad files."""
    folder = tmp_path_factory.mktemp("reliability")
    data = folder / "d.nc"
    code, _, err = run(["simulate", "paper2021", "-o", data, "--noise", "0.01",
                        "--set", "scenario.duration=4.0"])  # fmt: skip
    assert code == 0, err
    code, _, err = run(["sample", data, "--free", "rhoA", "--walkers", "8", "--steps", "40",
                        "--min-steps", "40", "--init", "prior", "--no-progress",
                        "-o", folder / "p.nc"])  # fmt: skip
    assert code == 0, err
    (folder / "adir").mkdir()
    (folder / "notes.nc").write_text("not a netcdf file")
    (folder / "syntax.toml").write_text("[scenario\nspeed = 10\n")
    (folder / "section.toml").write_text(
        model_to_toml(load_model("paper2021")).replace("[bridge]", "[brige]")
    )
    xr.Dataset({"x": ("time", np.arange(3.0))}, coords={"time": np.arange(3.0)}).to_netcdf(
        folder / "noacc.nc", engine="h5netcdf"
    )
    (folder / "old.h5").write_bytes(b"an old checkpoint")
    rows = ["time,z_s1,z_s2,z_u1,z_u2"] + [f"{0.001 * k:.3f},0.1,0.2,0.3,0.4" for k in range(50)]
    csvs = {
        "good": rows,
        "abc": rows[:3] + ["0.002,0.1,abc,0.3,0.4"] + rows[4:],
        "ragged": rows[:3] + ["0.002,0.1,0.2,0.3"] + rows[4:],
        "dupe": ["time,z_s1,z_s2,z_u1,z_u2,z_u2"] + [r + ",0.4" for r in rows[1:]],
        "extra": ["time,z_s1,z_s2,z_u1,z_u2,foo"] + [r + ",1" for r in rows[1:]],
        "empty": [],
        "nan": rows[:5] + ["0.004,nan,0.2,0.3,0.4"] + rows[6:],
        "inf": rows[:5] + ["0.004,0.1,inf,0.3,0.4"] + rows[6:],
        "headeronly": rows[:1],
    }
    for name, lines in csvs.items():
        (folder / f"{name}.csv").write_text("".join(line + "\n" for line in lines))
    return folder


def _bad_inputs(w: Path) -> dict[str, tuple[list, list[str]]]:
    """name -> (argv, fragments the error line must hold)."""
    d, p, adir = w / "d.nc", w / "p.nc", w / "adir"
    out = w / "new.nc"
    sim = ["simulate", "paper2021", "-o", out]
    smp = ["sample", d, "-o", out]
    csv = ["import-csv", "-o", out, "--speed", "10", "--x0", "0"]
    return {
        # model files and overrides
        "missing model file": (["simulate", w / "nope.toml", "-o", out], ["nope.toml"]),
        "unknown preset": (["simulate", "paper2030", "-o", out], ["paper2030", "preset"]),
        "TOML syntax": (["simulate", w / "syntax.toml", "-o", out], ["syntax.toml", "syntax"]),
        "unknown section": (["simulate", w / "section.toml", "-o", out], ["[brige]", "bridge"]),
        "misspelled key": ([*sim, "--set", "vehicle.m_ss=1"], ["--set vehicle.m_ss=1", "m_s"]),
        "malformed override": ([*sim, "--set", "bridge"], ["override 'bridge'", "malformed"]),
        "one-sample run": ([*sim, "--set", "scenario.dt=8"], ["--set scenario.dt=8", "2 dt"]),
        "10000 elements": ([*sim, "--set", "bridge.n_elements=10000"], ["n_elements", "GiB"]),
        "1e9 s": ([*sim, "--set", "scenario.duration=1e9"], ["duration", "memory"]),
        "singular vehicle": ([*sim, "--set", "vehicle.k_u1=1e30"], ["[vehicle] k_u1", "singular"]),
        "negative noise": ([*sim, "--noise", "-1"], ["--noise -1.0", "noise_percent"]),
        "elements without EI list": (
            ["objective", d, "--set", "bridge.n_elements=100"],
            ["--set bridge.n_elements=100", "list of 100"],
        ),  # fmt: skip
        "unknown key on data": (
            ["objective", d, "--set", "bridge.foo=1"],
            ["--set bridge.foo=1", "'foo'"],
        ),  # fmt: skip
        # outputs: checked before any work
        "output folder missing": (
            ["simulate", "paper2021", "-o", w / "no" / "x.nc"],
            ["does not exist"],
        ),  # fmt: skip
        "output is a folder": (["simulate", "paper2021", "-o", adir], ["adir", "folder"]),
        "sample into a folder": (["sample", d, "-o", adir], ["adir", "folder"]),
        "sample into /sys": (["sample", d, "-o", "/proc/p.nc"], ["/proc"]),
        "scan plot is a folder": (
            ["scan", d, "--param", "EI", "--range", "0.9:1.1:3", "-o", w / "s.nc", "--plot", adir],
            ["adir", "figure"],
        ),  # fmt: skip
        "scan plot format": (
            [
                "scan",
                d,
                "--param",
                "EI",
                "--range",
                "0.9:1.1:3",
                "-o",
                w / "s.nc",
                "--plot",
                w / "s.xyz",
            ],
            ["s.xyz", "suffix"],
        ),  # fmt: skip
        "plot-sim format": (["plot-sim", d, "-o", w / "f.xyz"], ["f.xyz", "suffix"]),
        "report over its input": (["report", p, "-o", w], ["--force", "p.nc"]),
        "report format": (["report", p, "-o", w / "rep", "--format", "jpg"], ["--format"]),
        "demo with 1 walker": (["demo", "-o", w / "demo", "--walkers", "1"], ["--walkers 1"]),
        # CSV
        "CSV text cell": ([*csv[:1], w / "abc.csv", *csv[1:]], ["line 4", "'z_s2'", "'abc'"]),
        "CSV ragged row": ([*csv[:1], w / "ragged.csv", *csv[1:]], ["line 4", "4 values"]),
        "CSV duplicate": ([*csv[:1], w / "dupe.csv", *csv[1:]], ["'z_u2'", "more than once"]),
        "CSV extra column": ([*csv[:1], w / "extra.csv", *csv[1:]], ["unknown column 'foo'"]),
        "CSV empty": ([*csv[:1], w / "empty.csv", *csv[1:]], ["empty.csv", "empty CSV"]),
        "CSV header only": ([*csv[:1], w / "headeronly.csv", *csv[1:]], ["0 data row"]),
        "CSV NaN": ([*csv[:1], w / "nan.csv", *csv[1:]], ["NaN", "'z_s1'"]),
        "CSV inf": ([*csv[:1], w / "inf.csv", *csv[1:]], ["first inf at", "'z_s2'"]),
        "CSV no speed": (["import-csv", w / "good.csv", "-o", out, "--x0", "0"], ["speed"]),
        # NetCDF
        "not NetCDF": (["objective", w / "notes.nc"], ["notes.nc", "not a NetCDF"]),
        "missing dataset": (["objective", w / "gone.nc"], ["gone.nc", "not found"]),
        "no acceleration": (["objective", w / "noacc.nc"], ["noacc.nc", "'acceleration'"]),
        "report of a dataset": (["report", d, "-o", w / "rep"], ["d.nc", "posterior"]),
        # checkpoints
        "checkpoint folder missing": (
            [*smp, "--checkpoint", w / "no" / "c.h5"],
            ["does not exist"],
        ),  # fmt: skip
        "checkpoint is the output": ([*smp, "--checkpoint", out], ["same file"]),
        "checkpoint exists": ([*smp, "--checkpoint", w / "old.h5"], ["old.h5", "--resume"]),
        "resume without checkpoint": ([*smp, "--resume"], ["checkpoint"]),
        # flags
        "param NaN": (["objective", d, "--param", "EI=nan"], ["--param EI", "finite"]),
        "param 0": (["objective", d, "--param", "EI=0"], ["--param EI", "> 0"]),
        "param -1": (["objective", d, "--param", "EI=-1"], ["--param EI", "> 0"]),
        "param unphysical": (["objective", d, "--param", "damping_ratio=60"], ["not finite"]),
        "empty --free": ([*smp, "--free", ""], ["--free", "no parameter names"]),
        "prior not free": ([*smp, "--prior", "k_s1=uniform:0:1"], ["--prior k_s1", "not free"]),
        "negative sigma": ([*smp, "--sigma", "-1"], ["--sigma -1", "> 0"]),
        "cross-pass of one pass": ([*smp, "--cross-pass"], ["cross_pass", "two or more passes"]),
        "--dx without passes": (
            ["simulate", "paper2021", "--dx", "0.01", "-o", w / "x.nc"],
            ["--dx", "--passes"],
        ),
        "overflowing prior": ([*smp, "--prior", "EI=normal:1:1e-300"], ["--prior EI", "sigma"]),
        "misspelled prior": ([*smp, "--prior", "EI=unifrom:0:1"], ["--prior EI", "'unifrom'"]),
        "window on sample": ([*smp, "--window", "0:10"], ["--window"]),
        "zero steps": ([*smp, "--steps", "0"], ["--steps 0"]),
        "reversed window": (["objective", d, "--window", "20:10"], ["--window 20:10"]),
        "bad range": (
            ["scan", d, "--param", "EI", "--range", "1:2", "-o", w / "s.nc"],
            ["--range"],
        ),  # fmt: skip
    }


BAD = sorted(_bad_inputs(Path(".")))


def test_the_suite_holds_enough_bad_inputs():
    assert len(BAD) >= 30


@pytest.mark.parametrize("name", BAD)
def test_bad_input_is_one_line_exit_2_and_leaves_nothing(workspace, name):
    argv, fragments = _bad_inputs(workspace)[name]
    before = listing(workspace)
    code, out, err = run(argv)
    assert code == 2, (out, err)
    errors = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and len(err.splitlines()) == 1, err
    assert "Traceback" not in err + out and "np.float64" not in err
    for fragment in fragments:
        assert fragment in errors[0], (fragment, errors[0])
    assert listing(workspace) == before


# --------------------------------------------------------------------------- kill -9, resume

# Steps reach the file at least every 0.1 s, so a kill a few tenths of a second into the
# sampling leaves a mid-run checkpoint on any machine.
# --sampler mcmc: the scan-informed emcee and its HDF5 checkpoint (auto takes the grid here)
KILL_ARGS = ["--free", "rhoA", "--walkers", "8", "--steps", "500", "--min-steps", "500",
             "--init", "prior", "--no-progress", "--checkpoint-interval", "0.1",
             "--sampler", "mcmc"]  # fmt: skip


def _sample_command(data: Path, output: Path, checkpoint: Path, resume: bool) -> list[str]:
    argv = ["sample", str(data), *KILL_ARGS, "--checkpoint", str(checkpoint), "-o", str(output)]
    return [sys.executable, "-m", "vbi_bayes.cli", *argv, *(["--resume"] if resume else [])]


def _kill_when_running(cmd: list[str], checkpoint: Path, delay: float) -> int | None:
    """Start ``cmd``; SIGKILL it ``delay`` s after the checkpoint has grown (None if it ended
    first, else the exit status)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    size = checkpoint.stat().st_size if checkpoint.exists() else 0
    deadline = time.monotonic() + 120
    while proc.poll() is None and time.monotonic() < deadline:
        if checkpoint.exists() and checkpoint.stat().st_size > size:
            break
        time.sleep(0.05)
    time.sleep(delay)
    if proc.poll() is not None:
        return None
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return proc.returncode


def test_kill_9_at_random_moments_then_resume_gives_the_uninterrupted_end(workspace, tmp_path):
    data = workspace / "d.nc"
    reference = tmp_path / "reference.nc"
    argv = ["sample", data, *KILL_ARGS, "--checkpoint", tmp_path / "ref.h5", "-o", reference]
    code, _, err = run(argv)
    assert code == 0, err
    # how long the sampling itself took here: from the prelude's file to the posterior's
    sampling = reference.stat().st_mtime - (tmp_path / "ref.h5.prelude.json").stat().st_mtime
    checkpoint, output = tmp_path / "c.h5", tmp_path / "p.nc"
    rng = random.Random(8)
    kills, left = 0, []
    for attempt in range(2):
        cmd = _sample_command(data, output, checkpoint, resume=attempt > 0)
        # after some writes of the buffered checkpoint, well before the end: a resumed run has
        # only the steps left to do, and under a loaded machine a run may go twice as fast as
        # its reference did (a kill after the posterior is written would find it there)
        todo = sampling * (1.0 - (left[-1] / 500 if left else 0.0))
        status = _kill_when_running(cmd, checkpoint, max(0.3, rng.uniform(0.15, 0.35) * todo))
        if status is not None:
            assert status == -signal.SIGKILL
            kills += 1
            assert not output.exists()  # a killed run leaves no posterior file
            with h5py.File(checkpoint, "r") as f:
                left.append(min(int(g.attrs["iteration"]) for g in f.values()))
    assert kills >= 1, "the run ended before any kill: make it longer"
    assert any(0 < steps < 500 for steps in left), left  # killed mid-run, resumed from there
    done = subprocess.run(_sample_command(data, output, checkpoint, resume=True),
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    got, want = xr.open_datatree(output), xr.open_datatree(reference)
    try:
        np.testing.assert_array_equal(got["posterior"]["rhoA"].values,
                                      want["posterior"]["rhoA"].values)  # fmt: skip
        assert got.attrs["steps"] == want.attrs["steps"]
    finally:
        got.close()
        want.close()
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert leftovers == []


# --------------------------------------------------------------------------- fuzz

_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**30), max_value=10**30)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),  # fmt: skip
    max_leaves=6,
)
_BASE = model_to_dict(load_model("paper2021"))
_KEYS = [(section, key) for section, table in _BASE.items() for key in table]


def _clean(value):
    """A TOML-shaped value: tomllib never yields None, so drop it."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_clean(v) for v in value if v is not None]
    return value


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    changes=st.lists(st.tuples(st.sampled_from(_KEYS), _VALUES), max_size=4),
    drops=st.lists(st.sampled_from(_KEYS), max_size=2),
    extra=st.dictionaries(st.text(max_size=6), _VALUES, max_size=2),
)
def test_fuzz_model_mappings_give_a_model_or_a_vbi_error(changes, drops, extra):
    raw = {section: dict(table) for section, table in _BASE.items()}
    for (section, key), value in changes:
        if value is not None:
            raw[section][key] = _clean(value)
    for section, key in drops:
        raw[section].pop(key, None)
    raw.update({k: _clean(v) for k, v in extra.items() if v is not None})
    try:
        model = parse_model(raw)
    except VBIError:
        return
    assert parse_model(model_to_toml(model)) == model  # what loads also writes and reloads


@settings(max_examples=300, deadline=None)
@given(
    text=st.text(alphabet=string.printable, max_size=200)
    | st.builds(
        lambda cut, junk: model_to_toml(load_model("paper2021"))[:cut] + junk,
        st.integers(0, 1500),
        st.text(alphabet=string.printable, max_size=20),
    ),
    overrides=st.lists(st.text(alphabet=string.printable, max_size=30), max_size=2),
)
def test_fuzz_model_files_and_overrides_give_a_model_or_a_vbi_error(tmp_path_factory, text,
                                                                    overrides):  # fmt: skip
    path = tmp_path_factory.getbasetemp() / "fuzz.toml"
    path.write_text(text, encoding="utf-8")
    for attempt in (lambda: parse_model(text), lambda: load_model(path, overrides),
                    lambda: load_model("paper2021", overrides)):  # fmt: skip
        with contextlib.suppress(VBIError):
            attempt()


_CELLS = st.sampled_from(["0.1", "-2e-3", "", "nan", "inf", "abc", "1e400", " 3 ", "0x10",
                          "1,2", '"4"', "1e-320"])  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(
    header=st.lists(
        st.sampled_from(["time", *CHANNELS, "speed", "x0", "foo", ""]), min_size=0, max_size=8
    ),  # fmt: skip
    rows=st.lists(st.lists(_CELLS | st.floats().map(repr), max_size=8), max_size=6),
    times=st.booleans(),
    noise=st.text(alphabet=string.printable, max_size=40),
)
def test_fuzz_csv_gives_a_dataset_or_a_vbi_error(tmp_path_factory, header, rows, times, noise):
    if times:  # most rows well formed, so that the later checks are reached too
        header = ["time", *CHANNELS]
        rows = [[f"{0.001 * k}", *(r + ["0.5"] * 4)[:4]] for k, r in enumerate(rows)]
    text = ",".join(header) + "\n" + "".join(",".join(r) + "\n" for r in rows)
    path = tmp_path_factory.getbasetemp() / "fuzz.csv"
    for content in (text, text + noise, noise):
        path.write_text(content, encoding="utf-8")
        try:
            ds = read_csv_measurement(path, CHANNELS, speed=10.0, x0=0.0)
        except VBIError:
            continue
        assert np.isfinite(ds["acceleration"].values).all()
        assert ds.sizes["time"] >= 2


# --------------------------------------------------------------------------- cost estimate


def test_simulation_cost_is_estimated_before_anything_runs():
    """The estimate bounds the memory numpy allocates (to within a small factor) and grows
    with the mesh as the dense solve does; a long run warns before it starts."""
    import tracemalloc

    from vbi_bayes.simulate import check_cost, estimate_cost, simulate

    model = load_model("paper2021", ["scenario.duration=2.0"])
    simulate(model, warn=False)  # compile or load the kernels outside the measurement
    tracemalloc.start()
    simulate(model, warn=False).to_dataset()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    cost = estimate_cost(model)
    assert peak <= cost.memory_bytes <= 10 * peak, (peak, cost)
    assert cost.n_steps == 2000 and cost.n_dof == 4 + 12
    fine = load_model("paper2021", ["bridge.n_elements=1000"])
    ratio = estimate_cost(fine).seconds / cost.seconds
    assert ratio > 1e4  # (2004 / 16)^3 per step for the dense monolithic solve
    with pytest.warns(UserWarning, match=r"long simulation: 8000 steps x 2004 DOFs.*'iterative'"):
        check_cost(fine)
