"""The verdict on the model through `vbi-bayes sample`: adequate on data the identification
model made, a one-line misfit warning (and model_adequate = 0 in the file) on data it did not.
"""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from vbi_bayes import cli
from vbi_bayes.posterior.files import load_posterior

SHORT = ["--set", "scenario.duration=5.0", "--noise", "0.01"]


def run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.mark.slow
def test_sample_says_whether_the_model_fits(tmp_path):
    right, off = tmp_path / "right.nc", tmp_path / "off.nc"
    assert run(["simulate", "paper2021", "-o", right, *SHORT])[0] == 0
    vehicle_off = ["--set", "vehicle.k_s1=4725.0", "--set", "vehicle.m_s=9270.0"]
    assert run(["simulate", "paper2021", "-o", off, *SHORT, *vehicle_off])[0] == 0
    common = ["--model", "paper2021", "--set", "scenario.duration=5.0", "--free", "EI",
              "--sampler", "grid", "--no-progress"]  # fmt: skip
    code, _, err = run(["sample", right, *common, "-o", tmp_path / "p_right.nc"])
    assert code == 0, err
    assert "model misfit" not in err
    tree = load_posterior(tmp_path / "p_right.nc")
    assert tree.attrs["model_adequate"] == 1
    figures = json.loads(tree.attrs["model_checks"])["figures"]
    assert figures["noise_sd_ratio"] == pytest.approx(1.0, abs=0.05)
    code, _, err = run(["sample", off, *common, "-o", tmp_path / "p_off.nc"])
    assert code == 0, err
    misfit = [line for line in err.splitlines() if "model misfit" in line]
    assert len(misfit) == 1 and misfit[0].startswith("warning: model misfit: fitted noise sd")
    assert "k_s1" in misfit[0]  # the parameter to free is named
    tree = load_posterior(tmp_path / "p_off.nc")
    assert tree.attrs["model_adequate"] == 0
    assert json.loads(tree.attrs["model_checks"])["figures"]["noise_sd_ratio"] > 10
