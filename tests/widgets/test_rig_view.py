"""RigView3D: frustums where the cameras are, board poses, highlight (off-screen VTK, no browser)."""

from __future__ import annotations

import numpy as np
import pytest

from cellkit.widgets.rig_view import RigView3D, _rgb, board_outline, frustum_points


def test_frustum_apex_is_the_camera_centre_and_corners_project_to_image_corners(rig):
    cam = rig.calibration.cameras[1]
    pts = frustum_points(cam, 100.0)
    np.testing.assert_allclose(pts[0], cam.center, atol=1e-9)
    w, h = cam.image_size
    np.testing.assert_allclose(cam.project(pts[1:]), [[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]],
                               atol=1e-6)
    depth = (pts[1:] @ cam.R.T + cam.t)[:, 2]
    np.testing.assert_allclose(depth, 100.0)


def test_board_outline_follows_the_pose(rig):
    out = board_outline(rig.board, rig.board_R[0], rig.board_t[0])
    s = rig.board.square_mm
    np.testing.assert_allclose(np.linalg.norm(out[1] - out[0]), (rig.board.cols + 1) * s)


@pytest.mark.slow
def test_scene_has_every_camera_and_board_and_highlights_the_selected_one(rig):
    view = RigView3D(calibration=rig.calibration, board_R=rig.board_R, board_t=rig.board_t, camera="C2")
    names = view.actor_names
    assert {f"camera:C{i}" for i in (1, 2, 3)} <= set(names)
    assert sum(n.startswith("board:") for n in names) == 5
    assert view.actor_color("camera:C2") == pytest.approx(_rgb("#e0562a"), abs=1e-3)
    assert view.actor_color("camera:C1") == pytest.approx(_rgb("#4a7bd0"), abs=1e-3)
    view.camera = "C1"
    assert view.actor_color("camera:C1") == pytest.approx(_rgb("#e0562a"), abs=1e-3)
    assert view.actor_color("camera:C2") == pytest.approx(_rgb("#4a7bd0"), abs=1e-3)
    nan_R = rig.board_R.copy()
    nan_R[2] = np.nan
    view.board_R = nan_R
    assert sum(n.startswith("board:") for n in view.actor_names) == 4
