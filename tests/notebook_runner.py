"""Run a notebook of notebooks/ top to bottom at reduced size on the venv's kernel."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


def run_notebook(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """Execute notebooks/NAME.ipynb with VBI_NOTEBOOK_SMALL=1 and its outputs in tmp_path;
    return the text its code cells printed."""
    monkeypatch.setenv("VBI_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("VBI_NOTEBOOK_DIR", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    return "".join(
        o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
    )
