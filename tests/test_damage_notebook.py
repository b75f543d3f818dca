"""The damage notebook runs top to bottom (reduced size) and shows the damage map."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pandas as pd
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "damage.ipynb"


def test_damage_notebook_executes(tmp_path, monkeypatch):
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
    assert "damage map:" in outputs and "change since the baseline:" in outputs
    assert (tmp_path / "report" / "damage.png").stat().st_size > 10_000
    assert (tmp_path / "change" / "change.png").stat().st_size > 10_000
    # The pipeline's point, even at reduced size: the damaged element stands out.
    table = pd.read_csv(tmp_path / "report" / "damage.csv", index_col=0)
    assert table["true_reduction"].idxmax() == "EI_2"
    assert table["P(reduction > 0.05)"].idxmax() == "EI_2"
