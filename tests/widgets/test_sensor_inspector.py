"""SensorInspector without a browser: ATOM's depth errors per camera, the per-view bars, the hand-eye summary."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import Calibration, CameraModel, HandEye
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.core.sensors.depth_fit import DepthErrors, DepthResult
from cellkit.widgets.calib.sensor_inspector import SensorInspector, has_sensor_results

K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
NAN = float("nan")


def _axis(axis: int, deg: float) -> np.ndarray:
    v = np.zeros(3)
    v[axis] = np.radians(deg)
    return rotvec_to_matrix(v)


def _depth(camera: str, after_views: tuple, views: tuple) -> DepthResult:
    n = len(after_views)
    before = DepthErrors(9.0, 14.0, 4.1, 900, 200, tuple(9.0 + i for i in range(n)), (14.0,) * n)
    after = DepthErrors(2.1, 2.9, 1.2, 900, 200, after_views, (3.0,) * n)
    model = CameraModel(camera, (160, 120), K, np.zeros(5), np.eye(3), np.array([-59.0, 0, 0]))
    return DepthResult(camera, model, np.eye(3), np.array([-55.0, 0, 0]), 1.0052, False, before, after, n,
                       views=views)


@pytest.fixture
def calibration() -> Calibration:
    cams = tuple(CameraModel(n, (320, 240), K, np.zeros(5)) for n in ("cam1", "rgbd", "rgbd2"))
    # R = Rz(yaw) Ry(pitch) Rx(roll) with roll 100, pitch -20, yaw 30 degrees
    R = _axis(2, 30.0) @ _axis(1, -20.0) @ _axis(0, 100.0)
    hand_eye = HandEye("cam1", "eye-to-hand", R, np.array([120.0, -1200.0, 750.0]), (0.01, 0.02, 0.03),
                       (0.4, 0.5, 0.6), 0.21, 15)
    depth = (_depth("rgbd", (2.0, 1.5, 6.0), ("1000.png", "2000.png", "3000.png")),
             _depth("rgbd2", (1.0, NAN), ()))
    return Calibration(Board(7, 4, 60.0), "cam1", cams, (), {"rms_px": 0.3}, hand_eye, depth)


def test_nothing_calibrated_yet():
    view = SensorInspector()
    assert view.depth_rows == [] and view.view_rows == [] and view.hand_eye_summary is None
    assert "Calibrate" in view._depth.object and not view._chart.visible
    assert not has_sensor_results(None)


def test_depth_errors_before_and_after_and_the_bars_per_view(calibration):
    view = SensorInspector(calibration=calibration)
    assert has_sensor_results(calibration)
    rows = {(r["camera"], r["when"]): r for r in view.depth_rows}
    assert rows[("rgbd", "before")]["orthogonal_mm"] == 9.0 and rows[("rgbd", "after")]["depth_to_colour_px"] == 1.2
    assert rows[("rgbd", "before")]["scale"] == 1.0 and rows[("rgbd", "after")]["scale"] == 1.0052
    assert "| rgbd | device | 9.00 | 14.00 | 4.10 | 3 | 1.00000 |" in view._depth.object
    assert "| rgbd | fitted | 2.10 | 2.90 | 1.20 | 3 | 1.00520 |" in view._depth.object
    # the first RGB-D camera's views, named by their depth frames; the worst view stands out
    assert view.shown_camera == "rgbd" and view._pick.visible and view._pick.options == ["rgbd", "rgbd2"]
    bars = view.view_rows
    assert [b["view"] for b in bars] == ["1000.png", "2000.png", "3000.png"]
    assert [b["after_orthogonal_mm"] for b in bars] == [2.0, 1.5, 6.0]
    assert [b["before_orthogonal_mm"] for b in bars] == [9.0, 10.0, 11.0]
    assert view._fig.x_range.factors == ["1000.png", "2000.png", "3000.png"] and view._chart.visible
    # another camera: unnamed views are numbered, a view without points stays NaN
    view._pick.value = "rgbd2"
    assert view.camera == "rgbd2" and [b["view"] for b in view.view_rows] == ["view 1", "view 2"]
    assert np.isnan(view.view_rows[1]["after_orthogonal_mm"]) and "rgbd2" in view._fig.title.text
    view.camera = "nope"  # not an RGB-D camera: the first is shown
    assert view.shown_camera == "rgbd" and len(view.view_rows) == 3


def test_a_calibration_without_per_view_errors_says_so(calibration):
    old = dataclasses.replace(calibration.depth[0], before=dataclasses.replace(calibration.depth[0].before,
                              view_orthogonal_mm=(), view_longitudinal_mm=()),
                              after=dataclasses.replace(calibration.depth[0].after, view_orthogonal_mm=(),
                                                        view_longitudinal_mm=()), views=())
    view = SensorInspector(calibration=dataclasses.replace(calibration, depth=(old,)))
    assert view.view_rows == [] and not view._chart.visible and not view._pick.visible
    assert "no per-view depth errors" in view._views_note.object


def test_hand_eye_summary_as_roll_pitch_yaw_and_mm(calibration):
    view = SensorInspector(calibration=calibration)
    s = view.hand_eye_summary
    assert (s["camera"], s["mode"], s["frame"], s["n_views"]) == ("cam1", "eye-to-hand", "robot base", 15)
    np.testing.assert_allclose(s["rpy_deg"], (100.0, -20.0, 30.0), atol=1e-9)
    roll, pitch, yaw = s["rpy_deg"]  # the angles rebuild R on URDF's fixed axes
    np.testing.assert_allclose(_axis(2, yaw) @ _axis(1, pitch) @ _axis(0, roll), calibration.hand_eye.R, atol=1e-12)
    assert s["t_mm"] == (120.0, -1200.0, 750.0) and s["translation_std_mm"] == (0.4, 0.5, 0.6)
    text = view._hand_eye.object
    assert "eye-to-hand" in text and "x_base = R x_cam + t" in text and "0.210 px" in text
    assert "| R as roll pitch yaw, deg | 100.000 | -20.000 | 30.000 | 0.010 0.020 0.030" in text
    assert "| t, mm | 120.00 | -1200.00 | 750.00 | 0.40 0.50 0.60 |" in text
    alone = SensorInspector(calibration=dataclasses.replace(calibration, depth=()))
    assert alone.depth_rows == [] and "No depth cameras" in alone._depth.object and alone.hand_eye_summary
    assert "No hand-eye" in SensorInspector(calibration=dataclasses.replace(calibration, hand_eye=None))._hand_eye.object


def test_eye_in_hand_summary_shows_the_robot_base_in_the_rig_world_and_the_uncertainty(calibration):
    """base_in_world as roll-pitch-yaw and mm on the same URDF axes (the angles rebuild its R), where it comes
    from; the hand-eye 1 sigma as the result holds it, "not computed" where it holds none."""
    base_R = _axis(2, -45.0) @ _axis(1, 10.0) @ _axis(0, 5.0)
    hand_eye = dataclasses.replace(calibration.hand_eye, mode="eye-in-hand",
                                   base_in_world=(base_R, np.array([1500.0, -250.0, 40.0])))
    view = SensorInspector(calibration=dataclasses.replace(calibration, hand_eye=hand_eye))
    s = view.hand_eye_summary
    assert s["frame"] == "flange" and s["rotation_std_deg"] == (0.01, 0.02, 0.03)
    base = s["base_in_world"]
    np.testing.assert_allclose(base["rpy_deg"], (5.0, 10.0, -45.0), atol=1e-9)
    assert base["t_mm"] == (1500.0, -250.0, 40.0) and "board seen by the rig" in base["source"]
    text = view._hand_eye.object
    assert "x_flange = R x_cam + t" in text
    assert ("| R as roll pitch yaw, deg | 100.000 | -20.000 | 30.000 | 0.010 0.020 0.030 (about the camera's axes) |"
            in text)
    assert "| t, mm | 120.00 | -1200.00 | 750.00 | 0.40 0.50 0.60 |" in text
    assert ("| robot base in world: R as roll pitch yaw, deg | 5.000 | 10.000 | -45.000 | not computed (about the "
            "world's axes) |" in text)
    assert "| robot base in world: t, mm | 1500.00 | -250.00 | 40.00 | not computed |" in text
    assert "x_world = R x_base + t, from the fixed board seen by the rig's cameras" in text
    with_std = dataclasses.replace(hand_eye, base_in_world_std=((0.08, 0.07, 0.09), (1.5, 1.4, 2.1)))
    view.calibration = dataclasses.replace(calibration, hand_eye=with_std)
    assert view.hand_eye_summary["base_in_world"]["translation_std_mm"] == (1.5, 1.4, 2.1)
    text = view._hand_eye.object
    assert "| -45.000 | 0.080 0.070 0.090 (about the world's axes) |" in text and "| 40.00 | 1.50 1.40 2.10 |" in text

    unlinked = dataclasses.replace(hand_eye, base_in_world=None, rotation_std_deg=(NAN,) * 3,
                                   translation_std_mm=(NAN,) * 3)
    view.calibration = dataclasses.replace(calibration, hand_eye=unlinked)
    assert view.hand_eye_summary["base_in_world"] is None
    text = view._hand_eye.object
    assert "Robot base not placed in the rig's world" in text and "robot base in world:" not in text
    assert "| 100.000 | -20.000 | 30.000 | not computed (about the camera's axes) |" in text
    assert "| t, mm | 120.00 | -1200.00 | 750.00 | not computed |" in text


def test_eye_to_hand_summary_places_the_base_through_the_camera_world_pose(calibration):
    """Eye-to-hand: x_base = R x_cam + t and the camera's world pose give the base in the world, x_world =
    R_cam^T (R^T (x_base - t) - t_cam)."""
    cam_R, cam_t = _axis(1, 90.0), np.array([0.0, 0.0, 500.0])
    cams = tuple(dataclasses.replace(c, R=cam_R, t=cam_t) if c.name == "cam1" else c for c in calibration.cameras)
    view = SensorInspector(calibration=dataclasses.replace(calibration, cameras=cams))
    h = calibration.hand_eye
    base = view.hand_eye_summary["base_in_world"]
    want_R = cam_R.T @ h.R.T
    roll, pitch, yaw = base["rpy_deg"]
    np.testing.assert_allclose(_axis(2, yaw) @ _axis(1, pitch) @ _axis(0, roll), want_R, atol=1e-12)
    np.testing.assert_allclose(base["t_mm"], cam_R.T @ (-h.R.T @ h.t - cam_t), atol=1e-9)
    assert "from the camera's world pose" in view._hand_eye.object
