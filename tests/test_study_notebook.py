"""The noise-study notebook runs top to bottom (reduced size) on the venv's kernel."""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "noise_study.ipynb"


def test_noise_study_notebook_executes(tmp_path, monkeypatch):
    monkeypatch.setenv("VBI_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("VBI_NOTEBOOK_DIR", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    outputs = "".join(
        o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
    )
    assert "6 replicates done" in outputs
    assert "median |error| of the J minimum by level" in outputs
    assert (tmp_path / "error_curves.png").stat().st_size > 10_000
    assert (tmp_path / "report" / "index.html").exists()
    assert (tmp_path / "study.nc.parts").is_dir()
