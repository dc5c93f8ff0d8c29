"""notebooks/04_real_footage.ipynb runs top to bottom headless on Pose2Sim's real trial and measures what it says.

The whole notebook runs (about 40 s on 2 cores: the shipped videos are 10 frames, the drift check's clip
Pose2Sim's 100 frames of keypoints), so it needs no smaller setting for the suite.
"""

from __future__ import annotations

import re
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = Path(__file__).parents[2]
NOTEBOOK = ROOT / "notebooks" / "04_real_footage.ipynb"


def _tree(folder: Path) -> set[Path]:
    return {p.relative_to(folder) for p in folder.rglob("*")}


def _mm(text: str, label: str) -> float:
    found = re.search(re.escape(label) + r"\s+([\d.]+) mm", text)
    assert found, f"no {label!r} line in the notebook's output"
    return float(found.group(1))


@pytest.mark.slow
def test_real_footage_notebook_executes_and_measures():
    read = ("sample_data/pose2sim_trial", "sample_data/pose2sim_calibration", "notebooks")
    before = {folder: _tree(ROOT / folder) for folder in read}
    nb = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(NOTEBOOK.parent)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")

    # cellkit's own pose estimation on the four 10-frame videos, one figure per section
    assert "cellkit pose (MoveNet): 40 frames" in text
    assert "4 cameras, 10 frames, coco17; cam01 -> cam_01" in text
    assert sum("image/png" in o.get("data", {}) for o in outputs) == 4

    # view selection: no labels or model for this rig, so the confidence score, and it says so
    assert "scores: confidence score (mean confidence x visible share; no labels)" in text

    # lifting against Pose2Sim's triangulation: measured 38.7 mm on these 10 frames (the issue: 44.8-46.9 mm on
    # all 100 frames); Pose2Sim's own keypoints through cellkit's DLT land on its points (0.9 / 2.1 mm)
    assert 20.0 < _mm(text, "MoveNet, selected views, clip opt.") < 60.0
    assert _mm(text, "Pose2Sim keypoints, all 100 frames") < 1.5                        # Calib_qualisys.toml
    assert re.search(r"all 100 frames\s+2\.\d mm  \(Calib\.qca\.txt\)", text)          # the 2.1 mm

    # drift: nothing MOVED unmoved; a 1 deg / 20 mm move during the clip flags that camera alone
    assert re.search(r"unmoved, checkerboard\s+no camera MOVED", text)
    assert re.search(r"unmoved, Qualisys\s+no camera MOVED", text)
    for cam in ("cam01", "cam02", "cam03", "cam04"):
        assert re.search(rf"{cam} moved during the clip\s+flagged alone", text)
        # the same move injected into the calibration goes unseen on this trial (benchmarks/drift_noisy.py:
        # 0 of 4), but must never flag another camera
        assert re.search(rf"{cam} moved since calibrating\s+(missed|flagged alone)  ", text)
    tables = [o["data"].get("text/plain", "") for o in outputs if o.get("output_type") == "execute_result"]
    assert any("outcome" in t and "cam04 moved during the clip" in t for t in tables)      # the verdict table

    # every file it wrote was in a temporary folder, removed at the end (none beside what it reads)
    assert re.search(r"done in \d+ s; removed ", text)
    assert {folder: _tree(ROOT / folder) for folder in before} == before
