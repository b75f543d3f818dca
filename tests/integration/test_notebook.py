"""Every notebook runs top to bottom (reduced size) on the venv's kernel and shows its point."""

from __future__ import annotations

import pandas as pd
import pytest
from notebook_runner import run_notebook


@pytest.mark.slow
def test_posterior_notebook_executes(tmp_path, monkeypatch):
    outputs = run_notebook("posterior_analysis", tmp_path, monkeypatch)
    assert "draws of EI, rhoA" in outputs
    assert (tmp_path / "corner.png").stat().st_size > 10_000
    assert "truth 1.0" in outputs


@pytest.mark.slow
def test_noise_study_notebook_executes(tmp_path, monkeypatch):
    outputs = run_notebook("noise_study", tmp_path, monkeypatch)
    assert "6 replicates done" in outputs
    assert "median |error| of the J minimum by level" in outputs
    assert (tmp_path / "error_curves.png").stat().st_size > 10_000
    assert (tmp_path / "report" / "index.html").exists()
    assert (tmp_path / "study.nc.parts").is_dir()


@pytest.mark.slow
def test_damage_notebook_executes(tmp_path, monkeypatch):
    outputs = run_notebook("damage", tmp_path, monkeypatch)
    assert "damage map:" in outputs and "change since the baseline:" in outputs
    assert (tmp_path / "report" / "damage.png").stat().st_size > 10_000
    assert (tmp_path / "change" / "change.png").stat().st_size > 10_000
    # The pipeline's point, even at reduced size: the damaged element stands out.
    table = pd.read_csv(tmp_path / "report" / "damage.csv", index_col=0)
    assert table["true_reduction"].idxmax() == "EI_2"
    assert table["P(reduction > 0.05)"].idxmax() == "EI_2"
