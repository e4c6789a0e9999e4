"""Every notebook in notebooks/ runs from top to bottom in a fresh kernel, and every cell tagged ``figure`` shows one.

A notebook can run without error and still show a user nothing (a non-interactive matplotlib backend selected in its
first cell did exactly that once), so running it is not enough: the cells that draw must produce an image.
"""

from __future__ import annotations

from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def figures(cell) -> int:
    return sum("image/png" in out.get("data", {}) for out in cell.get("outputs", []))


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs_and_shows_its_figures(path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(path, as_version=4)
    tagged = [c for c in nb.cells if "figure" in c.get("metadata", {}).get("tags", [])]
    assert tagged, f"{path.name}: no cell is tagged 'figure'; tag the cells that draw"
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), f"{path.name}: stored with outputs"
    nbclient.NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": path.parent}}
                            ).execute()
    blank = [i for i, c in enumerate(nb.cells) if c in tagged and figures(c) == 0]
    assert not blank, f"{path.name}: figure cells {blank} showed no image"
