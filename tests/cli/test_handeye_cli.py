"""`cellkit handeye` on a rendered synthetic eye-to-hand session (6 captures, 640 x 360)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cellkit.core.calib.calibration import CameraModel
from cellkit.core.sensors.handeye import pose_errors
from cellkit.core.synth.rig import default_rig
from cellkit.core.synth.handeye import synthesize_hand_eye
from cellkit.io.calibration_file import read_calibration
from cellkit.io.synth.handeye import write_hand_eye_session


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    cam = default_rig(2, 0)[0]
    K = cam.K.copy()
    K[:2] /= 2
    small = CameraModel("cam1", (640, 360), K, cam.dist)
    return write_hand_eye_session(tmp_path_factory.mktemp("handeye") / "s",
                                  synthesize_hand_eye("eye-to-hand", 6, seed=4, camera=small))


def test_handeye_writes_the_transform_near_truth_and_report_shows_it(cli, session):
    out = session / "calibration.json"
    rc, stdout, err = cli("handeye", session, "--robot-poses", session / "robot_poses.csv", "--camera", "cam1",
                          "--mode", "eye-to-hand", "--jobs", "1")
    assert rc == 0, err
    assert "intrinsics (radtan lens) from [factory.cam1] of cellkit.toml" in stdout and f"wrote {out}" in stdout
    assert "robot noise estimated from the data:" in stdout and "noisier than" not in err
    truth = json.loads((session / "truth.json").read_text())
    hand_eye = read_calibration(out).hand_eye
    assert (hand_eye.camera, hand_eye.mode, hand_eye.n_views) == ("cam1", "eye-to-hand", 6)
    rot, trans = pose_errors(hand_eye.R, hand_eye.t, np.array(truth["R"]), np.array(truth["t"]))
    assert rot < 0.5 and trans < 6.0   # 6 poses, robot noise 1 mm / 0.001 rad
    assert rot < 4 * np.linalg.norm(hand_eye.rotation_std_deg)
    assert np.all(np.abs(hand_eye.t - truth["t"]) < 4 * np.array(hand_eye.translation_std_mm))
    rc, report, _ = cli("report", out)
    assert rc == 0 and "hand-eye (eye-to-hand): camera cam1 in the robot base frame" in report


def test_a_robot_noisier_than_robot_noise_says_so(cli, session, tmp_path):
    out = tmp_path / "calibration.json"
    rc, stdout, err = cli("handeye", session, "--robot-poses", session / "robot_poses.csv", "--camera", "cam1",
                          "--mode", "eye-to-hand", "--jobs", "1", "--robot-noise", "0.0001", "0.1", "--out", out)
    assert rc == 0, err
    assert "warning: the robot's poses are noisier than --robot-noise 0.0001 0.1: the data say" in err


def test_bad_robot_pose_files_are_clear_errors(cli, session, tmp_path):
    late = tmp_path / "late.csv"
    late.write_text("time_ms,x,y,z,qx,qy,qz,qw\n99000,0,0,0,0,0,0,1\n")
    rc, _, err = cli("handeye", session, "--robot-poses", late, "--camera", "cam1", "--mode", "eye-in-hand")
    assert rc == 2 and "no robot pose lies within 60 ms" in err
    bad = tmp_path / "bad.csv"
    bad.write_text("time_ms,x,y,z,qx,qy,qz,qw\n1000,0,0,0,0,0,0.5,0.5\n")
    rc, _, err = cli("handeye", session, "--robot-poses", bad, "--camera", "cam1", "--mode", "eye-in-hand")
    assert rc == 2 and f"{bad}, line 2: quaternion has norm 0.707107" in err
    rc, _, err = cli("handeye", session, "--robot-poses", bad, "--camera", "cam9", "--mode", "eye-in-hand")
    assert rc == 2 and "--camera cam9: no such camera" in err


def test_eye_in_hand_places_the_robot_base_in_the_rig_world_through_the_board_the_rig_sees(cli, tmp_path):
    from cellkit.core.calib.calibration import Calibration
    from cellkit.core.geometry import rotvec_to_matrix
    from cellkit.io.calibration_file import write_calibration
    from urdf_parser_py import urdf

    cam = default_rig(2, 0)[0]
    K = cam.K.copy()
    K[:2] /= 2
    hand = CameraModel("cam1", (640, 360), K, cam.dist)
    s = synthesize_hand_eye("eye-in-hand", 6, seed=2, camera=hand)
    base_R, base_t = rotvec_to_matrix(np.array([0.0, 0.1, 2.0])), np.array([1200.0, 400.0, -50.0])
    center = s.board.object_points().mean(axis=0)
    R_bc = rotvec_to_matrix(np.array([0.25, -0.2, 0.0]))                 # board -> rig camera, 850 mm ahead
    t_bc = np.array([0.0, 0.0, 850.0]) - R_bc @ center
    R_bw, t_bw = base_R @ s.board_R, base_R @ s.board_t + base_t          # board -> world
    R_wc = R_bc @ R_bw.T                                                  # world -> rig camera
    rig = CameraModel("rig", (640, 360), K, cam.dist, R_wc, t_bc - R_wc @ t_bw)
    root = write_hand_eye_session(tmp_path / "s", s, rig=rig, base_in_world=(base_R, base_t))
    calib = write_calibration(Calibration(s.board, "rig", (rig,)), tmp_path / "rig.json")  # the rig without cam1
    rc, stdout, err = cli("handeye", root, "--robot-poses", root / "robot_poses.csv", "--camera", "cam1",
                          "--mode", "eye-in-hand", "--calibration", calib, "--out", tmp_path / "out.json", "--jobs", "1",
                          "--view-noise", "0.0002", "0.2")   # a bent board's worth; the fit stays near the truth
    assert rc == 0, err
    assert "robot base placed in the rig's world through the board seen in 2 views of rig" in stdout
    result = read_calibration(tmp_path / "out.json")
    rot, trans = pose_errors(*result.hand_eye.base_in_world, base_R, base_t)
    rot_std, trans_std = (np.linalg.norm(v) for v in result.hand_eye.base_in_world_std)  # written with it
    assert rot < 3 * rot_std and trans < 3 * trans_std and f"1 sigma {rot_std:.3f} deg, {trans_std:.2f} mm" in stdout
    np.testing.assert_allclose(result.hand_eye.flange_poses[0], s.robot_R, atol=1e-6)  # the CSV's poses, kept
    np.testing.assert_allclose(result.hand_eye.flange_poses[1], s.robot_t, atol=1e-3)
    assert rot < 0.3 and trans < 5.0    # 0.10 deg, 1.6 mm: the board pose of 6 poses with 1 mm robot noise
    # cam1 joins the rig where it stood at the first capture: board -> cam1 there is the truth's first view
    added = result.camera("cam1")
    R_b1, t_b1 = added.R @ R_bw, added.R @ t_bw + added.t
    assert pose_errors(R_b1, t_b1, s.cam_R[0], s.cam_t[0]) < (0.5, 10.0)
    rc, _, err = cli("export", tmp_path / "out.json", "--format", "ros", "--out", tmp_path / "ros")
    assert rc == 0, err
    assert urdf.URDF.from_xml_string((tmp_path / "ros" / "cell.urdf").read_bytes()).get_root() == "world"


def test_a_rig_calibration_without_the_eye_to_hand_camera_is_refused(cli, session, tmp_path):
    from cellkit.core.calib.calibration import Calibration
    from cellkit.io.calibration_file import write_calibration

    K = np.diag([320.0, 320.0, 1.0]) + np.array([[0, 0, 320.0], [0, 0, 180.0], [0, 0, 0]])
    rig = write_calibration(Calibration(None, "rig", (CameraModel("rig", (640, 360), K, np.zeros(5)),)),
                            tmp_path / "rig.json")
    rc, _, err = cli("handeye", session, "--robot-poses", session / "robot_poses.csv", "--camera", "cam1",
                     "--mode", "eye-to-hand", "--calibration", rig, "--out", tmp_path / "out.json", "--jobs", "1")
    assert rc == 2 and "rig.json has no camera cam1, and nothing places it" in err, err
