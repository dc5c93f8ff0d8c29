"""UncertaintyTable without a browser: per-camera std in the units people read, and the warnings by camera."""

import numpy as np
import pytest

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import Calibration, CameraModel, CameraStd
from cellkit.widgets.calib.uncertainty_table import UncertaintyTable

K = np.array([[800.0, 0, 640], [0, 810.0, 360], [0, 0, 1]])


def _calibration():
    nan = float("nan")
    cams = (
        CameraModel("cam1", (1280, 720), K, np.zeros(5), rms_px=0.21,
                    std=CameraStd(0.8, 1.62, 0.5, 0.5, rotation_deg=(0.0, 0.0, 0.0), center_mm=(0.0, 0.0, 0.0))),
        CameraModel("cam2", (1280, 720), K, np.zeros(5), rms_px=0.35,
                    std=CameraStd(8.0, 8.1, 1.0, 1.0, rotation_deg=(0.02, 0.05, 0.01), center_mm=(3.0, 4.0, 0.0))),
        CameraModel("cam3", (1280, 720), K, np.zeros(5), rms_px=0.3,
                    std=CameraStd(nan, nan, nan, nan, rotation_deg=(0.01, 0.01, 0.01), center_mm=(1.0, 0, 0))),
    )
    warnings = [{"camera": "cam2", "kind": "focal_std", "message": "camera cam2: focal length is poorly determined"},
                {"camera": None, "kind": "not_converged", "message": "bundle adjustment: the robust pass did not converge"}]
    return Calibration(Board(7, 4, 25.0), "cam1", cams, (), {"rms_px": 0.3, "warnings": warnings})


def test_rows_in_percent_degrees_and_mm_and_warnings_by_camera():
    table = UncertaintyTable()
    assert table.rows == [] and "Calibrate" in table._table.object
    table.calibration = _calibration()
    rows = {r["camera"]: r for r in table.rows}
    assert rows["cam1"]["fx_pct"] == pytest.approx(0.1) and rows["cam1"]["fy_pct"] == pytest.approx(0.2)
    assert rows["cam2"]["rotation_deg"] == pytest.approx(0.05) and rows["cam2"]["center_mm"] == pytest.approx(5.0)
    assert np.isnan(rows["cam3"]["fx_pct"])
    text = table._table.object
    assert "| cam2 | 1.000 | 1.000 | 0.050 | 5.00 | 0.350 |" in text and "| cam3 | fixed | fixed |" in text
    assert table.warnings == ["cam2: camera cam2: focal length is poorly determined",
                              "rig: bundle adjustment: the robust pass did not converge"]
    assert "⚠ Warnings" in table._warnings.object and "- rig: bundle adjustment" in table._warnings.object
    table.calibration = Calibration(None, "cam1", (CameraModel("cam1", (640, 480), K, np.zeros(5)),), (), {})
    assert "no covariance" in table._table.object and table._warnings.object == "No warnings."
