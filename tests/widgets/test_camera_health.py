"""CameraHealthMonitor without a browser: the strips and verdicts of a real drift check of the synthetic cell."""

import numpy as np
import pytest

from cellkit.core.people.drift import detect_drift
from cellkit.core.synth.drift import bump_camera
from cellkit.core.synth.people import synthesize_people
from cellkit.widgets.people.views.camera_health import CameraHealthMonitor


@pytest.fixture(scope="module")
def report():
    cell = synthesize_people(seed=3, n_users=1, frames_per_zone=15)        # 60 frames
    data, _ = bump_camera(cell, "cam2", 2.0, 50.0, from_frame=30, seed=2)
    return detect_drift(cell.cameras, data.keypoints, window=15)


def test_strips_and_table_show_the_moved_camera(report):
    frames = list(range(100, 160))
    monitor = CameraHealthMonitor(report=report, frames=frames)
    fig = monitor._plot.object
    assert fig.name == "ck-camera-health"
    image = fig.select_one({"name": "ck-health-residual"}).data_source.data["image"][0]
    np.testing.assert_array_equal(image, report.residual_px[::-1])            # first camera on top
    flagged = fig.select_one({"name": "ck-health-flagged"}).data_source.data
    c, f = np.nonzero(report.flagged)
    np.testing.assert_array_equal(flagged["x"], f)
    assert set(np.round(flagged["y"] - 0.32).astype(int)) == {6 - 1 - 1}       # only cam2's strip
    table = monitor._table.object
    cam2 = report.camera("cam2")
    assert cam2.moved and f"<td>{frames[cam2.first_flagged]}</td>" in table
    assert table.count(">moved<") == 1 and table.count(">steady<") == 5


def test_without_a_report_only_the_reason_shows(report):
    monitor = CameraHealthMonitor(message="No calibration paired with the keypoint cameras: no camera health.")
    assert monitor._plot.object is None and monitor._table.object == ""
    assert "No calibration" in monitor._note.object
    monitor.param.update(report=report, frames=list(range(60)), message="")
    assert monitor._plot.object is not None and ">moved<" in monitor._table.object



def test_while_checking_a_progress_bar_shows_then_the_strips(report):
    monitor = CameraHealthMonitor(checking=True, message="Checking the cameras for drift in the background… 3 s")
    assert monitor._busy.visible and monitor._plot.object is None and "Checking" in monitor._note.object
    monitor.param.update(report=report, frames=list(range(60)), message="", checking=False)
    assert not monitor._busy.visible and monitor._note.object == "" and ">moved<" in monitor._table.object
