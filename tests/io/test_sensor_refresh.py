"""After a recalibration the other sensors' results are re-run (depth, when its frames are there) or kept and
marked stale with what to run (hand-eye; depth without frames), on a rendered RGB-D session with truth."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from cellkit.core.calib.calibration import HandEye
from cellkit.core.geometry import rotation_angle_deg
from cellkit.core.synth.depth import synthesize_rgbd
from cellkit.io.calib.detection import detect_session
from cellkit.io.calib.session import read_session
from cellkit.io.calibration_file import read_calibration
from cellkit.io.sensors.depth_session import calibrate_depth_camera
from cellkit.io.sensors.depth import read_depth_cameras
from cellkit.io.sensors.sensor_refresh import refresh_sensors
from cellkit.io.synth.depth import DEPTH_TRUTH_NAME, write_rgbd_session


@pytest.fixture(scope="module")
def rgbd(tmp_path_factory):
    scene = synthesize_rgbd(0, 5, depth_size=(160, 120), colour_size=(640, 360))
    root = write_rgbd_session(tmp_path_factory.mktemp("rgbd") / "s", scene)
    session = read_session(root)
    return session, detect_session(session, session.board, cache=False), read_calibration(root / "calibration.json")


def test_depth_is_re_run_and_hand_eye_kept_stale(rgbd):
    session, detections, base = rgbd
    (camera,) = read_depth_cameras(session)
    old, _ = calibrate_depth_camera(session, session.board, base, camera, detections, depth_pass="second_stage")
    hand_eye = HandEye("rgbd", "eye-to-hand", np.eye(3), np.array([1.0, 2.0, 3.0]), n_views=9)
    previous = dataclasses.replace(base, depth=(old,), hand_eye=hand_eye)
    # a new colour calibration: the camera's principal point moved by a pixel
    moved = dataclasses.replace(base.cameras[0], K=base.cameras[0].K + np.array([[0, 0, 1.0], [0, 0, 0], [0, 0, 0]]))
    new = refresh_sensors(dataclasses.replace(base, cameras=(moved,)), previous, session, session.board, detections,
                          made_by="run 4")
    (depth,) = new.depth
    truth = json.loads((session.root / DEPTH_TRUTH_NAME).read_text())
    assert depth is not old and depth.n_views == 5
    assert rotation_angle_deg(depth.depth.R, np.array(truth["R"])) < 0.2  # re-fitted against the moved camera
    assert new.hand_eye == hand_eye
    assert set(new.metrics["stale_sensors"]) == {"hand_eye"}  # depth is fresh
    assert "from run 4" in new.metrics["stale_sensors"]["hand_eye"]
    assert "--camera rgbd --mode eye-to-hand" in new.metrics["stale_sensors"]["hand_eye"]
    # without its depth frames, the depth result is kept and marked stale too
    bare = dataclasses.replace(session, root=session.root / "elsewhere")
    kept = refresh_sensors(dataclasses.replace(base, cameras=(moved,)), previous, bare, session.board, detections,
                           made_by="run 4")
    assert kept.depth == (old,) and "cellkit depth" in kept.metrics["stale_sensors"]["depth"]["rgbd"]
    assert "intrinsics changed (up to 1.00 px" in kept.metrics["stale_sensors"]["depth"]["rgbd"]
    # the colour camera unchanged: both results still hold, carried as they are
    same = refresh_sensors(base, previous, bare, session.board, detections, made_by="run 4")
    assert same.depth == (old,) and same.hand_eye == hand_eye and "stale_sensors" not in same.metrics


def test_rig_depth_rows_fit_the_truth_in_the_bundle_adjustment(rgbd):
    # what calibrate_rig(point_sensors=RigDepth(...)) does, on this one-camera session: the colour solution (here
    # PnP, the camera at the world's origin) in, depth rows out, the bundle adjustment, DepthResults
    from cellkit.core.calib.adjustment.bundle import bundle_adjust
    from cellkit.core.calib.adjustment.problem import BundleProblem
    from cellkit.core.calib.pose import solve_board_pose
    from cellkit.core.geometry import rotvec_to_matrix
    from cellkit.io.calib.detection import build_observations
    from cellkit.io.sensors.depth_rig import RigDepth

    session, detections, base = rgbd
    obs = build_observations(detections)
    cam = base.cameras[0]
    poses = [solve_board_pose(session.board.object_points(), c, cam.K, cam.dist) for c in obs.corners[0]]
    board_R = np.array([rotvec_to_matrix(r.ravel()) for r, _ in poses])
    board_t = np.array([t.ravel() for _, t in poses])
    rig = RigDepth(session, session.board, detections)
    sensors = rig((cam,), board_R, board_t)
    assert len(sensors) == 1 and sensors[0].camera == 0 and rig.failures == {"rgbd": []}
    result = bundle_adjust(BundleProblem(obs.corners, session.board, cam.K[None], cam.dist[None], cam.R[None],
                                         cam.t[None], board_R, board_t, held=True, sensors=sensors))
    (depth,) = rig.results(result.sensors, (cam,), result.board_R, result.board_t)
    truth = json.loads((session.root / DEPTH_TRUTH_NAME).read_text())
    # 160 x 120 depth, 5 views: as `cellkit depth` (measured 0.014 deg, 0.8 mm, 9e-4 of scale; see test_depth_cli)
    assert rotation_angle_deg(depth.depth.R, np.array(truth["R"])) < 0.2
    assert np.linalg.norm(depth.depth.t - np.array(truth["t"])) < 2.5
    assert abs(depth.scale - truth["scale"]) < 1.5e-3
    assert depth.n_views == 5 and len(depth.views) == 5 and depth.after.orthogonal_mm < 0.5 * depth.before.orthogonal_mm
