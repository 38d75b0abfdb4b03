"""notebooks/gain_sensitivity.ipynb runs top to bottom (its last cell asserts what it shows: exact gradients
against finite differences, the paper's gains inside the envelope, chattering at aggressive gains)."""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]


def test_gain_sensitivity_notebook_runs(tmp_path):
    notebook = nbformat.read(ROOT / "notebooks" / "gain_sensitivity.ipynb", as_version=4)
    assert all(not cell.get("outputs") for cell in notebook.cells if cell.cell_type == "code"), \
        "outputs are not committed: clear them"
    # run in a copy of nothing: the working directory is an empty folder so that no runs/tune/gains.toml is
    # picked up (the notebook then tunes briefly itself, as on a fresh checkout)
    NotebookClient(notebook, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = "".join(o.get("text", "") for cell in notebook.cells if cell.cell_type == "code"
                      for o in cell.get("outputs", []))
    assert "notebook checks passed" in outputs
