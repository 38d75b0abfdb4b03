"""notebooks/gain_sensitivity.ipynb runs top to bottom (its last cell asserts what it shows: exact gradients
against finite differences, the paper's gains inside the envelope, chattering at aggressive gains). Slow-marked:
about 2 minutes on 2 cores, which would take the default run near its 10-minute budget."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow   # about 2 minutes: run by CI's separate slow step (make test-slow)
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
