"""Execute notebooks/gain_sensitivity.ipynb top to bottom and write it back with its outputs (``make notebook``),
from an empty working folder, as on a fresh checkout (no runs/tune/gains.toml: the notebook tunes briefly
itself). The committed notebook carries these outputs, so that a code host shows its plots."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parent / "gain_sensitivity.ipynb"


def main() -> int:
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    with tempfile.TemporaryDirectory() as folder:
        NotebookClient(notebook, timeout=900, kernel_name="python3",
                       resources={"metadata": {"path": folder}}).execute()
    for cell in notebook.cells:                 # no run-dependent noise in the committed file
        cell.get("metadata", {}).pop("execution", None)
    nbformat.write(notebook, NOTEBOOK)
    print(f"wrote {NOTEBOOK} ({NOTEBOOK.stat().st_size / 1e3:.0f} kB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
