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
import json
import os
import random
import re
import shutil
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
    csvs["huge"] = rows[:5] + ["0.004,0.1,1e300,0.3,0.4"] + rows[6:]
    csvs["latetime"] = rows[:5] + ["1e12,0.1,0.2,0.3,0.4"] + rows[6:]
    for name, lines in csvs.items():
        (folder / f"{name}.csv").write_text("".join(line + "\n" for line in lines))
    # a CSV saved with a byte-order mark (as spreadsheet programs do)
    (folder / "bom.csv").write_text("".join(line + "\n" for line in rows), encoding="utf-8-sig")
    # a dataset whose record holds a value no accelerometer reports
    with xr.open_dataset(data, engine="h5netcdf") as ds:
        huge = ds.load()
    huge["acceleration"][5, 1] = 1e300
    huge.to_netcdf(folder / "huge.nc", engine="h5netcdf")
    # loops of symbolic links
    for a, b in (("loop_a.nc", "loop_b.nc"), ("loop_a.toml", "loop_b.toml"),
                 ("loop_a.csv", "loop_b.csv")):  # fmt: skip
        os.symlink(folder / a, folder / b)
        os.symlink(folder / b, folder / a)
    # a campaign whose second pass is wrong
    (folder / "camp.toml").write_text("[[campaign.pass]]\nspeed = 10.0\n"
                                      "[[campaign.pass]]\nspeed = -1.0\n")  # fmt: skip
    (folder / "campseed.toml").write_text("[[campaign.pass]]\nseed = 4\n"
                                          "[[campaign.pass]]\nseed = 4\n")  # fmt: skip
    return folder


def _bad_inputs(w: Path) -> dict[str, tuple[list, list[str]]]:
    """name -> (argv, fragments the error line must hold)."""
    d, p, adir = w / "d.nc", w / "p.nc", w / "adir"
    out = w / "new.nc"
    sim = ["simulate", "paper2021", "-o", out]
    smp = ["sample", d, "-o", out]
    csv = ["import-csv", "-o", out, "--speed", "10", "--x0", "0"]
    study = ["study", "paper2021", "-o", w / "st.nc", "--set", "scenario.duration=4.0",
             "--workers", "1", "--no-progress"]  # fmt: skip
    return {
        # model files and overrides
        "missing model file": (["simulate", w / "nope.toml", "-o", out], ["nope.toml"]),
        "unknown preset": (["simulate", "paper2030", "-o", out], ["paper2030", "preset"]),
        "TOML syntax": (["simulate", w / "syntax.toml", "-o", out], ["syntax.toml", "syntax"]),
        "unknown section": (["simulate", w / "section.toml", "-o", out], ["[brige]", "bridge"]),
        "misspelled key": ([*sim, "--set", "vehicle.m_ss=1"], ["--set vehicle.m_ss=1", "m_s"]),
        "malformed override": ([*sim, "--set", "bridge"], ["--set 'bridge'", "malformed"]),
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
        "discrepancy on iid": (
            [*smp, "--discrepancy", "matern32", "--likelihood", "iid"],
            ["discrepancy = 'matern32'", "whitened likelihood"],
        ),  # fmt: skip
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
        # issue 21, item 1: the preflight of resources (before any work, nothing left behind)
        "study scheduler file missing": (
            [*study, "--scheduler-file", w / "nosuch.json"],
            ["--scheduler-file", "nosuch.json"],
        ),  # fmt: skip
        "study scheduler unreachable": (
            [*study, "--scheduler", "tcp://127.0.0.1:9"],
            ["--scheduler tcp://127.0.0.1:9", "cannot reach"],
        ),  # fmt: skip
        "study scheduler file of no scheduler": (
            [*study, "--scheduler-file", w / "old.h5"],
            ["--scheduler-file", "old.h5"],
        ),  # fmt: skip
        "study absurd level": ([*study, "--levels", "1e9"], ["--levels 1e9", "0 .. 100"]),
        "study 1e12 replicates": (
            [*study, "--replicates", "1000000000000"],
            ["--replicates 1000000000000", "memory"],
        ),  # fmt: skip
        "study 1e5 replicates": ([*study, "--replicates", "100000"], ["--replicates", "limit"]),
        "study keep folder missing": (
            [*study, "--keep-posteriors", w / "no" / "keep"],
            ["--keep-posteriors", "exist"],
        ),  # fmt: skip
        "scan 1e12 points": (
            ["scan", d, "--param", "EI", "--range", "0.5:1.5:1000000000000", "-o", w / "s.nc"],
            ["--range 0.5:1.5:1000000000000", "TiB", "memory"],
        ),  # fmt: skip
        "sample 1e9 walkers": ([*smp, "--walkers", "1000000000"], ["--walkers 1000000000", "PiB"]),
        "sample 1e12 steps": ([*smp, "--steps", "1000000000000"], ["--steps 1000000000000"]),
        "sample missing dataset": (["sample", w / "gone.nc", "-o", out], ["gone.nc", "not found"]),
        "sample misspelled --free": ([*smp, "--free", "EI,rhoX"], ["--free EI,rhoX", "'rhoX'"]),
        "sample unparsable --prior": ([*smp, "--prior", "EI=bogus:1"], ["--prior EI=bogus:1"]),
        # item 3: one --set, one value
        "override with a newline": (
            [*sim, "--set", "bridge.EI=1e11\nrhoA=1"],
            ["--set 'bridge.EI=1e11\\nrhoA=1'", "line"],
        ),  # fmt: skip
        "override with a second key": (
            [*sim, "--set", "bridge.EI=1e11 bridge.rhoA=1"],
            ["--set 'bridge.EI=1e11 bridge.rhoA"],
        ),  # fmt: skip
        "override with a table header": (
            [*sim, "--set", "bridge.EI=1e11 [road]"],
            ["--set 'bridge.EI=1e11 [road]'", "one TOML"],
        ),  # fmt: skip
        "override with a comment": ([*sim, "--set", "road.seed=3 # x"], ["--set", "comment"]),
        # item 4: data that cannot be a measurement
        "CSV 1e300": ([*csv[:1], w / "huge.csv", *csv[1:]], ["line 6", "'z_s2'", "1e+300"]),
        "CSV absurd time": ([*csv[:1], w / "latetime.csv", *csv[1:]], ["line 6", "'time'"]),
        "CSV absurd speed": (
            ["import-csv", w / "good.csv", "-o", out, "--speed", "1e5", "--x0", "0"],
            ["--speed"],
        ),  # fmt: skip
        "dataset 1e300": (["objective", w / "huge.nc"], ["huge.nc", "'acceleration'", "1e+300"]),
        # item 6: messages that name what is wrong
        "dataset symlink loop": (["objective", w / "loop_a.nc"], ["loop_a.nc", "loop of symbolic"]),
        "model symlink loop": (
            ["simulate", w / "loop_a.toml", "-o", out],
            ["loop_a.toml", "loop of symbolic"],
        ),  # fmt: skip
        "CSV symlink loop": ([*csv[:1], w / "loop_a.csv", *csv[1:]], ["loop_a.csv", "loop of"]),
        "output symlink loop": (["simulate", "paper2021", "-o", w / "loop_a.nc"], ["loop of"]),
        "campaign pass 2": (
            ["simulate", "paper2021", "--campaign", w / "camp.toml", "-o", w / "c"],
            ["camp.toml", "pass 2", "speed"],
        ),  # fmt: skip
        "campaign seeds of pass 2": (
            ["simulate", "paper2021", "--campaign", w / "campseed.toml", "-o", w / "c"],
            ["pass 2", "pass 1"],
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


#: Where an error names its culprit besides the files and flags of its command line: a model
#: key ([section] key, section.key) or a column ('name').
_CULPRIT = re.compile(r"\[\w+\]|\b[a-z]+\.[a-z_]+\b|column '")


def _flags(argv) -> set[str]:
    return {str(a).partition("=")[0] for a in argv if str(a).startswith("--")}


@pytest.mark.parametrize("name", BAD)
def test_every_error_names_its_culprit_and_blames_no_flag_not_given(workspace, name):
    """The walk of the error messages (issue 21, item 6): each names the file, key, flag or
    column at fault (one of the command line's files or flags, a model key or a column), and
    the flags an error leads with (before its first ': ') are flags the user gave. Passes are
    counted from 1 everywhere, as the files are (no 0-based ``pass[i]``)."""
    argv, _ = _bad_inputs(workspace)[name]
    _, _, err = run(argv)
    line = err.strip()[len("error: ") :]
    given = [str(a) for a in argv[1:]]
    names = {Path(a).name for a in given if not a.startswith("-") and len(a) > 2} | _flags(argv)
    assert any(n in line for n in names) or _CULPRIT.search(line), line
    for flag in re.findall(r"--[a-z][a-z0-9-]*", line.split(": ")[0]):
        assert flag in _flags(argv), (flag, line)
    assert "pass[" not in line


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


@pytest.mark.slow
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

    from vbi_bayes.simulation import check_cost, estimate_cost, simulate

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


# --------------------------------------------------------------------------- preflight (issue 21)

#: What a preflight must not have imported when it refuses a command.
HEAVY = ("xarray", "scipy", "numba", "matplotlib", "emcee", "dask", "distributed", "arviz")


def _refused(w: Path) -> dict[str, list]:
    d, out = w / "d.nc", w / "new.nc"
    study = ["study", "paper2021", "-o", w / "st.nc", "--workers", "1"]
    return {
        "sample into a folder": ["sample", d, "-o", w / "adir"],
        "sample 1e9 walkers": ["sample", d, "-o", out, "--walkers", "1000000000"],
        "sample checkpoint exists": ["sample", d, "-o", out, "--checkpoint", w / "old.h5"],
        "scan 1e12 points": ["scan", d, "--param", "EI", "--range", "0.5:1.5:1000000000000",
                             "-o", w / "s.nc"],  # fmt: skip
        "study 1e12 replicates": [*study, "--replicates", "1000000000000"],
        "study scheduler file": [*study, "--scheduler-file", w / "nosuch.json"],
        "study scheduler": [*study, "--scheduler", "tcp://127.0.0.1:9"],
        "simulate 1e9 s": ["simulate", "paper2021", "-o", out, "--set", "scenario.duration=1e9"],
        "import-csv into a folder": ["import-csv", w / "good.csv", "-o", w / "adir"],
        "objective symlink loop": ["objective", w / "loop_a.nc"],
    }  # fmt: skip


@pytest.mark.parametrize("name", sorted(_refused(Path("."))))
def test_the_preflight_refuses_before_any_heavy_import(workspace, name):
    """Issue 21, item 1: outputs, inputs, the scheduler and the run's cost are checked before
    the numerical libraries are imported (so in a fraction of a second: the time itself is
    measured by benchmarks/bench_startup.py), and a refusal leaves nothing behind."""
    argv = [str(a) for a in _refused(workspace)[name]]
    script = (
        "import json, sys\n"
        "from vbi_bayes import cli\n"
        f"code = cli.main({argv!r})\n"
        f"print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))\n"
        "sys.exit(code)\n"
    )
    before = listing(workspace)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith("error: ") and len(done.stderr.splitlines()) == 1, done.stderr
    assert json.loads(done.stdout.splitlines()[-1]) == [], done.stdout
    assert listing(workspace) == before


def test_a_long_run_is_announced_before_it_starts(workspace, monkeypatch):
    """A sampling run estimated beyond LONG_SAMPLING_S warns with its estimate once every
    check has passed, before the work starts; a run that another check refuses prints the
    error alone."""
    from vbi_bayes.cli import sample

    def stop(*args, **kwargs):
        raise VBIError("the work starts here")

    monkeypatch.setattr(sample, "run_plan", stop)
    argv = ["sample", workspace / "d.nc", "-o", workspace / "new.nc", "--walkers", "8",
            "--steps", "100000"]  # fmt: skip
    code, _, err = run(argv)
    assert code == 2
    lines = err.splitlines()
    assert lines[0].startswith("warning: a long run: 8 walkers x 100000 steps"), err
    assert "(--walkers 8 --steps 100000)" in lines[0], err
    assert lines[1] == "error: the work starts here" and len(lines) == 2, err
    code, _, err = run([*argv, "--prior", "EI=unifrom:0:1"])
    assert code == 2 and err.startswith("error: --prior EI") and len(err.splitlines()) == 1


def test_the_sampling_defaults_of_the_preflight_are_the_samplers():
    from vbi_bayes.cli.sample import GRID_DEFAULTS, SAMPLER_DEFAULTS
    from vbi_bayes.outputs import FIGURE_FORMATS
    from vbi_bayes.samplers.emcee.sampler import SamplerSettings
    from vbi_bayes.samplers.grid import GridSettings

    emcee, grid = SamplerSettings(), GridSettings()
    assert SAMPLER_DEFAULTS == {k: getattr(emcee, k) for k in SAMPLER_DEFAULTS}
    assert GRID_DEFAULTS == {k: getattr(grid, k) for k in GRID_DEFAULTS}
    from matplotlib.figure import Figure

    assert set(FIGURE_FORMATS) <= set(Figure().canvas.get_supported_filetypes())


def test_the_scan_estimate_bounds_its_memory(workspace):
    """The preflight's scan estimate bounds what the scan allocates, within a factor of 10."""
    import tracemalloc

    from vbi_bayes.identify.inverse import InverseProblem, Measurement
    from vbi_bayes.identify.scan import scan_1d
    from vbi_bayes.io import dataset_model, read_dataset
    from vbi_bayes.resources import scan_cost

    ds = read_dataset(workspace / "d.nc")
    meas = Measurement.from_dataset(ds, CHANNELS)
    problem = InverseProblem(meas, dataset_model(ds), ["EI"])
    scan_1d(problem, "EI", np.linspace(0.5, 1.5, 5), data=ds)  # compile outside the count
    for n in (300, 30000):
        tracemalloc.start()
        scan_1d(problem, "EI", np.linspace(0.5, 1.5, n), data=ds, progress=False)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        estimate = scan_cost(n, 1, ds.sizes["time"]).memory_bytes
        assert peak <= estimate <= 10 * peak, (n, peak, estimate)


def test_a_study_that_fails_before_its_first_replicate_leaves_nothing(tmp_path, monkeypatch):
    """Wherever it fails: no parts folder, no STUDY.nc, no --keep-posteriors folder."""
    from vbi_bayes.study import execution
    from vbi_bayes.study.design import StudyDesign

    def fail(*args, **kwargs):
        raise VBIError("the workers are gone")

    monkeypatch.setattr(execution, "_inline", fail)
    design = StudyDesign(load_model("paper2021", ["scenario.duration=2.0"]), levels=(0.01,),
                         replicates=1)  # fmt: skip
    with pytest.raises(VBIError, match="workers are gone"):
        execution.run_study(design, tmp_path / "st.nc", workers=1, progress=False,
                            keep_posteriors=tmp_path / "keep")  # fmt: skip
    assert listing(tmp_path) == {}


def _fake_replicate(design, level, replicate, fails=()):
    """A replicate's record without the computation: its posteriors all "failed: ..." where
    (level, replicate) is in ``fails``, else a two-draw summary (`weighted_summary`)."""
    from vbi_bayes.study.design import replicate_seeds
    from vbi_bayes.study.replicate import failed_summary, weighted_summary

    n = len(design.free)
    if (level, replicate) in fails:
        summary = failed_summary(n, "failed: ValueError: no finite mode")
    else:
        summary = weighted_summary(np.array([[0.9] * n, [1.1] * n]), np.ones(2), np.ones(n))
        summary.update(rank=[1.0] * n, rank_draws=2, n_modes=[1.0] * n,
                       mass_outside_main=[0.0] * n, verdict="converged", evaluations=2,
                       wall_s=0.0, model_adequate=1.0)  # fmt: skip
    point = {"estimate": [1.0] * n, "objective": 0.0, "evaluations": 1, "converged": 1.0,
             "wall_s": 0.0}  # fmt: skip
    seeds = replicate_seeds(design.seed, level, replicate).to_dict()
    return {"level": level, "replicate": replicate, "truth": [1.0] * n, "noise_amplitude": 0.0,
            "seeds": seeds, "point": point, "wall_s": 0.0,
            "posterior": {lik: dict(summary) for lik in design.likelihoods}}  # fmt: skip


def test_retry_failed_recomputes_the_failed_replicates_only(tmp_path, monkeypatch):
    """A replicate whose posterior failed counts as done on resume; ``--retry-failed``
    computes that one again (and no other), and the file then holds no failed verdict."""
    from vbi_bayes.cli.study import _done_parts
    from vbi_bayes.study import execution
    from vbi_bayes.study.store import read_study

    calls, fails = [], {(0.01, 1)}

    def replicate(design, level, rep, keep=None):
        calls.append((level, rep))
        return _fake_replicate(design, level, rep, fails)

    monkeypatch.setattr(execution, "run_replicate", replicate)
    monkeypatch.setattr(execution, "warm_up", lambda design: 0.0)
    out = tmp_path / "st.nc"
    study = ["study", "paper2021", "-o", str(out), "--set", "scenario.duration=2.0",
             "--levels", "0.01,0.1", "--replicates", "2", "--likelihood", "iid,whitened",
             "--workers", "1", "--no-progress"]  # fmt: skip

    def failed() -> int:
        return int(np.char.startswith(read_study(out)["verdict"].values.astype(str),
                                      "failed").sum())  # fmt: skip

    assert cli.main(study) == 0
    assert sorted(calls) == [(0.01, 0), (0.01, 1), (0.1, 0), (0.1, 1)] and failed() == 2
    # the preflight's cost counts the failed one as to do only with the flag
    assert _done_parts(out) == 4 and _done_parts(out, retry_failed=True) == 3
    calls.clear()
    assert cli.main(study) == 0  # a plain rerun: everything is done, the failure kept
    assert calls == [] and failed() == 2
    fails.clear()  # whatever made it fail is gone
    assert cli.main([*study, "--retry-failed"]) == 0
    assert calls == [(0.01, 1)] and failed() == 0 and _done_parts(out, retry_failed=True) == 4
    assert int(read_study(out)["done"].sum()) == 4
    calls.clear()
    assert cli.main([*study, "--retry-failed"]) == 0  # nothing failed: nothing to do
    assert calls == []


# --------------------------------------------------------------------------- writers' locks

_HOLD = """
import sys, time
from vbi_bayes.outputs import OutputLock
locks = [OutputLock(p) for p in sys.argv[1:]]
for lock in locks:
    lock.acquire()
print("held", flush=True)
time.sleep(120)
"""


@contextlib.contextmanager
def _held(*paths: Path, clean: bool = True):
    """A second process that holds the writer's lock of ``paths`` (killed at the end, which
    leaves its lock files stale; ``clean``: remove them)."""
    proc = subprocess.Popen([sys.executable, "-c", _HOLD, *map(str, paths)],
                            stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert proc.stdout.readline().strip() == "held"
        yield proc.pid
    finally:
        proc.kill()
        proc.wait()
        for path in paths if clean else ():
            path.with_name(f".{path.name}.lock").unlink(missing_ok=True)


def test_a_second_writer_of_an_output_is_refused_naming_the_first(workspace):
    """Issue 21, item 2: two commands writing one file: the second gets one error line naming
    the first (its pid) before any work, and leaves nothing behind."""
    out = workspace / "locked.nc"
    cases = [
        (["sample", workspace / "d.nc", "-o", out, "--no-progress"], out),
        (["import-csv", workspace / "good.csv", "-o", out, "--speed", "10", "--x0", "0"], out),
        (["simulate", "paper2021", "-o", out], out),
        (["sample", workspace / "d.nc", "-o", workspace / "free.nc", "--checkpoint",
          workspace / "locked.h5"], workspace / "locked.h5"),
    ]  # fmt: skip
    for argv, target in cases:
        with _held(target) as pid:
            before = listing(workspace)
            code, out_text, err = run(argv)
            assert code == 2, (out_text, err)
            assert len(err.splitlines()) == 1 and err.startswith("error: "), err
            assert f"{target}: " in err and f"pid {pid}" in err, err
            assert "being written by another process" in err
            assert listing(workspace) == before
    assert not out.exists() and not (workspace / ".locked.nc.lock").exists()


def test_a_stale_lock_of_a_killed_writer_is_taken_over(workspace, tmp_path):
    """A writer killed with -9 leaves its lock file; the next writer sees that its process is
    gone (the lock is not held), takes it over with a warning, and removes it at its end."""
    out = tmp_path / "x.nc"
    with _held(out, clean=False) as pid:
        pass  # killed: the lock file stays, its flock is released by the kernel
    lock_file = tmp_path / ".x.nc.lock"
    assert json.loads(lock_file.read_text())["pid"] == pid
    code, _, err = run(["import-csv", workspace / "good.csv", "-o", out, "--speed", "10",
                        "--x0", "0"])  # fmt: skip
    assert code == 0, err
    assert f"warning: {out}: took over the lock of a writer that is gone (pid {pid}" in err
    assert out.exists() and not lock_file.exists()


# --------------------------------------------------------------------------- data and scenarios


def test_a_csv_with_a_byte_order_mark_imports(workspace, tmp_path):
    """Issue 21, item 4: a UTF-8 byte-order mark (spreadsheet programs write one) is no part
    of the first column's name."""
    out = tmp_path / "bom.nc"
    code, _, err = run(["import-csv", workspace / "bom.csv", "-o", out, "--speed", "10",
                        "--x0", "0"])  # fmt: skip
    assert code == 0, err
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        assert ds.sizes["time"] == 50 and float(ds["time"][1]) == pytest.approx(0.001)


SCENARIOS = {
    "never on the bridge, too fast": (
        ["--set", "scenario.speed=1e6", "--set", "scenario.duration=1.0"],
        ["no axle is on the bridge (0 .. 30 m) at any sample", "leaves the road profile"],
    ),
    "never on the bridge, too slow": (
        ["--set", "scenario.speed=1e-9", "--set", "scenario.duration=1.0"],
        ["no axle is on the bridge (0 .. 30 m) at any sample"],
    ),
    "a crossing of a few samples": (
        [
            "--set",
            "scenario.speed=100.0",
            "--set",
            "scenario.dt=0.05",
            "--set",
            "scenario.duration=0.6",
        ],
        ["the bridge crossing lasts only 7 sample(s)", "dt <= 0.03 s"],
    ),  # fmt: skip
    "off the road profile": (
        ["--set", "scenario.speed=100.0", "--set", "scenario.duration=6.0"],
        ["leaves the road profile: it travels 599.9 m", "spans 502.5 m"],
    ),
    "the paper's crossing": (["--set", "scenario.duration=4.0"], []),
}


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_a_scenario_that_measures_nothing_is_warned_about(tmp_path, name):
    """Issue 21, item 5: simulate warns (exit 0, the dataset written) when no axle is on the
    bridge at any sample, when the crossing is shorter than MIN_CROSSING_SAMPLES samples, or
    when the vehicle leaves the road profile; the paper's scenario gets none of them."""
    flags, fragments = SCENARIOS[name]
    out = tmp_path / "s.nc"
    code, _, err = run(["simulate", "paper2021", "-o", out, *flags])
    assert code == 0, err
    assert out.exists()
    warned = [line for line in err.splitlines() if line.startswith("warning: ")]
    for fragment in fragments:
        assert any(fragment in line for line in warned), (fragment, err)
    if not fragments:
        assert not any(k in err for k in ("bridge (0", "crossing", "road profile")), err


# --------------------------------------------------------------------------- the report


def test_the_report_leads_with_the_answer(workspace, tmp_path):
    """Issue 21, item 7: at the top of index.html, before any table of settings, one line per
    parameter (physical value with units, 90 % interval, the truth of simulated data), the
    sampler's verdict and the model's; then the figures; the run's settings folded at the
    bottom."""
    out = tmp_path / "rep"
    code, _, err = run(["report", workspace / "p.nc", "-o", out])
    assert code == 0, err
    page = (out / "index.html").read_text(encoding="utf-8")
    top = page[: page.index("<h2>Figures</h2>")]
    assert '<ul class="answer">' in top and "<table" not in top
    assert re.search(r"<b>rhoA</b> [\d.]+ kg/m, 90% interval [\d.]+ \.\. [\d.]+ kg/m; truth 3000 "
                     r"kg/m \((inside|outside) the interval\)", top), top  # fmt: skip
    assert "<b>sampler (" in top and "<b>model</b>" in top
    assert page.index("<h2>Figures</h2>") < page.index("<h2>Summary</h2>")
    settings = page.index('<details class="settings"><summary>Run settings</summary>')
    assert settings > page.index("<h2>Posterior correlation</h2>")
    assert page.index('<table class="facts">') > settings


@pytest.mark.skipif(shutil.which("chromium") is None, reason="needs headless Chromium")
def test_the_report_fits_a_1280_px_window(workspace, tmp_path):
    """Headless Chromium at 1280 x 800: the page is no wider than the window (no horizontal
    scrolling)."""
    out = tmp_path / "rep"
    assert run(["report", workspace / "p.nc", "-o", out])[0] == 0
    page = (out / "index.html").read_text(encoding="utf-8")
    probe = out / "probe.html"
    script = "<script>document.title = 'W=' + document.documentElement.scrollWidth;</script>"
    probe.write_text(page.replace("</body>", script + "</body>"))
    done = subprocess.run(
        ["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--user-data-dir={tmp_path / 'chromium'}", "--window-size=1280,800",
         "--virtual-time-budget=3000", "--dump-dom", probe.as_uri()],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    width = int(re.search(r"<title>W=(\d+)</title>", done.stdout).group(1))
    assert width <= 1280, width
