"""The top-level Python API: cheap to import, and the same results as the command line."""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

import vbi_bayes as vb
from vbi_bayes import cli
from vbi_bayes.errors import ConfigError, OutputError

SHORT = ["scenario.duration=4.0", "measurement.noise_percent=0.01"]
SAMPLER = {"nwalkers": 8, "max_steps": 60, "min_steps": 60, "progress": False}


@pytest.mark.slow
def test_import_is_cheap_and_lazy():
    heavy = ("numpy", "xarray", "numba", "matplotlib")
    code = (
        f"import sys, vbi_bayes as vb; print(sorted(m for m in {heavy!r} if m in sys.modules)); "
        "print(callable(vb.simulate), callable(vb.report))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    lines = out.stdout.splitlines()
    assert lines[0] == "[]"  # nothing heavy until a function is used
    assert lines[1] == "True True"


def test_api_names_are_plain_functions_that_stay_put():
    """vb.simulate and vb.report are the API functions, also after the modules that do the
    work (vbi_bayes.simulation, vbi_bayes.reporting) are imported."""
    import types

    import vbi_bayes.api as api
    import vbi_bayes.reporting.posterior_report  # noqa: F401
    import vbi_bayes.simulation  # noqa: F401

    for name in ("load_model", "simulate", "read_dataset", "sample", "report"):
        assert isinstance(getattr(vb, name), types.FunctionType), name
        assert getattr(vb, name) is getattr(api, name)
    assert set(vb.__all__) >= {"load_model", "simulate", "read_dataset", "sample", "report"}


def test_sample_equals_the_command_line(tmp_path):
    """vb.simulate + vb.sample + vb.report give the files the CLI writes, to the bit."""
    model = vb.load_model("paper2021", SHORT)
    data = vb.simulate(model, output=tmp_path / "d.nc")
    assert data.attrs["noise_percent"] == 0.01
    assert vb.read_dataset(tmp_path / "d.nc")["acceleration"].equals(data["acceleration"])
    tree = vb.sample(tmp_path / "d.nc", free="rhoA", init="prior", seed=3,
                     output=tmp_path / "api.nc", **SAMPLER)  # fmt: skip
    argv = ["sample", tmp_path / "d.nc", "--free", "rhoA", "--init", "prior", "--walkers", "8",
            "--steps", "60", "--min-steps", "60", "--sample-seed", "3", "--no-progress",
            "-o", tmp_path / "cli.nc"]  # fmt: skip
    with contextlib.redirect_stdout(io.StringIO()):
        assert cli.main([str(a) for a in argv]) == 0
    with xr.open_datatree(tmp_path / "cli.nc", engine="h5netcdf") as from_cli:
        np.testing.assert_array_equal(
            tree["posterior"]["rhoA"].values, from_cli["posterior"]["rhoA"].values
        )
    index = vb.report(tmp_path / "api.nc", tmp_path / "rep", fmt="svg")
    assert (index.parent / "corner.svg").exists() and index.name == "index.html"


def test_api_errors_are_vbi_errors(tmp_path):
    model = vb.load_model("paper2021", SHORT)
    with pytest.raises(OutputError, match="does not exist"):
        vb.simulate(model, output=tmp_path / "no" / "d.nc")
    data = vb.simulate(model)
    with pytest.raises(ConfigError, match="free: no parameter names"):
        vb.sample(data, free=[], **SAMPLER)
    with pytest.raises(ConfigError, match="nwalkers"):
        vb.sample(data, free="rhoA", nwalkers=2)
    assert list(tmp_path.iterdir()) == []
