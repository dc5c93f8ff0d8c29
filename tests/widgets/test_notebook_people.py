"""notebooks/02_pose_and_view_selection.ipynb and 03_lifting.ipynb run top to bottom with the widgets inline."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).parents[2] / "notebooks"


def run(name: str) -> tuple[str, list]:
    path = NOTEBOOKS / name
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=180, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    return text, [o for o in outputs if o.get("output_type") == "execute_result"]


@pytest.mark.slow
def test_pose_and_view_selection_notebook_executes():
    text, rich = run("02_pose_and_view_selection.ipynb")
    assert "MoveNet: 40 frames" in text and "('cam01', 'cam02', 'cam03', 'cam04') 10 frames, coco17" in text
    assert "largest      right in" in text and "features (48, 336) labels (48, 6)" in text
    assert "leave-one-user-out in" in text and "forest, held out by user (3 folds, 10 trees)" in text
    assert "saved model (6 forests of 10 trees)" in text
    assert any("precision" in r["data"].get("text/plain", "") for r in rich)     # the LOUO table
    assert any("ViewSelectionInspector" in r["data"].get("text/plain", "") for r in rich)


@pytest.mark.slow
def test_lifting_notebook_executes():
    text, rich = run("03_lifting.ipynb")
    assert "every camera" in text and "clip optimisation in" in text
    assert "rejection off: reprojection 13.63 px mean, 12.34 px median" in text  # the shared data README's figure
    assert "3-D: 18 of 18 joints lifted" in text
    assert rich and "IntSlider" in rich[-1]["data"]["text/plain"]
