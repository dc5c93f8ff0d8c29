"""Eye-in-hand: the robot base placed in the rig's world through the fixed board that a rig camera sees too."""

import numpy as np
import pytest

from cellkit.core.calib.calibration import Calibration, CameraModel
from cellkit.core.errors import HandEyeError
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.core.sensors.handeye import pose_errors
from cellkit.core.sensors.handeye_fit import calibrate_hand_eye
from cellkit.core.sensors.robot_world import board_pose_in_world, robot_base_in_world
from cellkit.core.synth.handeye import rig_views_of_board, synthesize_hand_eye

# the robot base in the rig's world: x_world = R x_base + t (mm)
BASE_R = rotvec_to_matrix(np.array([0.1, -0.2, 2.5]))
BASE_T = np.array([1500.0, -300.0, 20.0])


@pytest.fixture(scope="module")
def hand_eye():
    s = synthesize_hand_eye("eye-in-hand", 6, seed=5, pixel_noise_px=0.05)
    fit = calibrate_hand_eye(s.views, s.board, s.camera.K, s.camera.dist, s.robot_R, s.robot_t, s.mode)
    return s, fit


def test_robot_base_in_world_from_the_board_the_rig_sees(hand_eye):
    s, fit = hand_eye
    rig, views = rig_views_of_board(s, BASE_R, BASE_T, 3, 0.1, np.random.default_rng(0))
    calibration = Calibration(s.board, "rig", (rig,))
    R_w, t_w, n, _ = board_pose_in_world({"rig": views}, calibration, s.board)
    assert n == 3
    R, t = robot_base_in_world((R_w, t_w), (fit.board_R, fit.board_t))
    rot, trans = pose_errors(R, t, BASE_R, BASE_T)
    # the fitted board pose carries the hand-eye fit's error (6 poses, robot noise 1 mm): a few mm far out
    truth_rot, truth_trans = pose_errors(fit.board_R, fit.board_t, s.board_R, s.board_t)
    assert rot < truth_rot + 0.02 and trans < truth_trans + 1.0 and trans < 5.0
    exact = robot_base_in_world((R_w, t_w), (s.board_R, s.board_t))  # with the true board pose: the rig's PnP only
    assert pose_errors(*exact, BASE_R, BASE_T) < (0.02, 1.0)


def test_the_base_in_world_std_matches_its_errors_against_the_truth():
    """Ten synthetic cells (6 robot poses, 1 mm robot noise; 3 rig views at 0.1 px): the errors over their
    1 sigma have an RMS near 1 (0.77-1.2 per component over 40 cells); a rig camera's own pose std adds in."""
    from dataclasses import replace

    from cellkit.core.calib.calibration import CameraStd
    from cellkit.core.geometry import matrix_to_rotvec
    from cellkit.core.sensors.robot_world import base_in_world_std

    z = []
    for seed in range(10):
        s = synthesize_hand_eye("eye-in-hand", 6, seed=seed, pixel_noise_px=0.05)
        fit = calibrate_hand_eye(s.views, s.board, s.camera.K, s.camera.dist, s.robot_R, s.robot_t, s.mode)
        rig, views = rig_views_of_board(s, BASE_R, BASE_T, 3, 0.1, np.random.default_rng(seed))
        R_w, t_w, _, cov = board_pose_in_world({"rig": views}, Calibration(s.board, "rig", (rig,)), s.board)
        R, t = robot_base_in_world((R_w, t_w), (fit.board_R, fit.board_t))
        rot, trans = base_in_world_std((R_w, t_w), cov, (fit.board_R, fit.board_t), fit.board_cov)
        z.append(np.r_[np.degrees(matrix_to_rotvec(R @ BASE_R.T)) / rot, (t - BASE_T) / trans])
    assert 0.7 < np.sqrt(np.mean(np.square(z))) < 1.5
    # the rig camera known to 0.05 deg and 3 mm: its error moves the board, so the base, alike in every view
    known = replace(rig, std=CameraStd(1.0, 1.0, 1.0, 1.0, rotation_deg=(0.05,) * 3, center_mm=(3.0,) * 3))
    _, _, _, cov_known = board_pose_in_world({"rig": views}, Calibration(s.board, "rig", (known,)), s.board)
    rot_k, trans_k = base_in_world_std((R_w, t_w), cov_known, (fit.board_R, fit.board_t), fit.board_cov)
    assert (rot_k > rot).all() and (trans_k ** 2 > trans ** 2 + 3.0 ** 2).all()  # the turn swings it ~0.8 m out


def test_a_moved_board_or_no_view_is_refused(hand_eye):
    s, _ = hand_eye
    rig, views = rig_views_of_board(s, BASE_R, BASE_T, 2, 0.0, np.random.default_rng(1))
    calibration = Calibration(s.board, "rig", (rig,))
    moved = views.copy()
    moved[1] += 40.0                                                     # the board shifted ~50 mm in one view
    with pytest.raises(HandEyeError, match="differs by .* mm RMS between the views of rig"):
        board_pose_in_world({"rig": moved}, calibration, s.board)
    with pytest.raises(HandEyeError, match="no view of rig shows the whole board"):
        board_pose_in_world({"rig": np.full_like(views, np.nan)}, calibration, s.board)


def test_robot_frames_and_the_flange_at_each_capture_in_the_world():
    """Eye-in-hand: the flange at the hand camera's pose (x_world = R_cam^T (R^T (x_flange - t) - t_cam)), the
    base from base_in_world, the captures' flange = base after each robot pose; eye-to-hand: the base through
    the camera; without base_in_world the captures stay unplaced."""
    from dataclasses import replace

    from cellkit.core.calib.calibration import HandEye
    from cellkit.core.sensors.handeye import flange_poses_in_world, robot_frame_in_world, robot_frames_in_world

    cam_R, cam_t = rotvec_to_matrix(np.array([0.3, 0.2, -0.1])), np.array([10.0, 200.0, 1500.0])
    cam = CameraModel("hand", (640, 480), np.diag([500.0, 500.0, 1.0]), np.zeros(5), cam_R, cam_t)
    X_R, X_t = rotvec_to_matrix(np.array([0.0, 0.5, 0.2])), np.array([30.0, 0.0, 80.0])
    F_R, F_t = rotvec_to_matrix(np.array([[0.0, 0, 1], [1.0, 0, 0]])), np.array([[400.0, 0, 600], [0.0, 500, 300]])
    he = HandEye("hand", "eye-in-hand", X_R, X_t, n_views=2, base_in_world=(BASE_R, BASE_T), flange_poses=(F_R, F_t))
    calib = Calibration(None, "hand", (cam,), hand_eye=he)
    frames = robot_frames_in_world(calib)
    np.testing.assert_allclose(frames["flange"][0], cam_R.T @ X_R.T, atol=1e-12)
    np.testing.assert_allclose(frames["flange"][1], cam_R.T @ (-X_R.T @ X_t - cam_t), atol=1e-9)
    assert pose_errors(*frames["base"], BASE_R, BASE_T) == (0.0, 0.0)
    assert robot_frame_in_world(calib)[0] == "base"  # the root of the ROS tree
    R, t = flange_poses_in_world(calib)
    np.testing.assert_allclose(R, BASE_R @ F_R, atol=1e-12)
    np.testing.assert_allclose(t, F_t @ BASE_R.T + BASE_T, atol=1e-9)
    unplaced = replace(calib, hand_eye=replace(he, base_in_world=None))
    assert set(robot_frames_in_world(unplaced)) == {"flange"} and flange_poses_in_world(unplaced) is None
    assert robot_frame_in_world(unplaced)[0] == "flange"
    fixed = replace(calib, hand_eye=replace(he, mode="eye-to-hand", base_in_world=None))
    assert set(robot_frames_in_world(fixed)) == {"base"}
    np.testing.assert_allclose(flange_poses_in_world(fixed)[1], F_t @ frames["flange"][0].T + frames["flange"][1],
                               atol=1e-9)  # eye-to-hand's base sits where eye-in-hand's flange did
    bare = replace(calib, hand_eye=None)
    assert robot_frames_in_world(bare) == {} and robot_frame_in_world(bare) is None
