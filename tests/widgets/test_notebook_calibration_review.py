"""notebooks/01_calibration_review.ipynb runs top to bottom with the widgets inline."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).parents[2] / "notebooks" / "01_calibration_review.ipynb"


@pytest.mark.slow
def test_calibration_review_notebook_executes(tmp_path):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(nb, timeout=180, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOK.parent)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    assert "2 cameras ('left', 'right'), 13 synchronised sets" in text
    assert "{5: 'board half out of view'}" in text
    assert "BA: RMS" in text and "PSO: RMS" in text
    assert "['.cellkit/exports/calibration.yaml']" in text
    rich = [o for o in outputs if o.get("output_type") == "execute_result"]
    assert len(rich) >= 6  # every widget displayed
