"""notebooks/gain_sensitivity.ipynb is committed with its outputs (``make notebook``) and runs top to bottom
again from its code alone (its last cell asserts what it shows: exact gradients against finite differences, the
paper's gains inside the envelope, chattering at aggressive gains). Slow-marked: about 2 minutes on 2 cores,
which would take the default run near its 10-minute budget."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow   # about 2 minutes: run by CI's separate slow step (make test-slow)
def test_gain_sensitivity_notebook_runs(tmp_path):
    notebook = nbformat.read(ROOT / "notebooks" / "gain_sensitivity.ipynb", as_version=4)
    committed = _outputs(notebook)
    assert "notebook checks passed" in committed["text"] and committed["images"] >= 4, \
        "commit the notebook with its outputs (make notebook), so that a code host shows its plots"
    for cell in notebook.cells:
        cell.outputs = [] if cell.cell_type == "code" else cell.get("outputs", [])
    # run in a copy of nothing: the working directory is an empty folder so that no runs/tune/gains.toml is
    # picked up (the notebook then tunes briefly itself, as on a fresh checkout)
    NotebookClient(notebook, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    rerun = _outputs(notebook)
    assert "notebook checks passed" in rerun["text"] and rerun["images"] == committed["images"]


def _outputs(notebook) -> dict:
    """The printed text of the notebook's code cells and the number of images they show."""
    outputs = [o for cell in notebook.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    return {"text": "".join(o.get("text", "") for o in outputs),
            "images": sum("image/png" in o.get("data", {}) for o in outputs)}
