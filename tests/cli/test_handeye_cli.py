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
    assert "intrinsics from [factory.cam1] of cellkit.toml" in stdout and f"wrote {out}" in stdout
    truth = json.loads((session / "truth.json").read_text())
    hand_eye = read_calibration(out).hand_eye
    assert (hand_eye.camera, hand_eye.mode, hand_eye.n_views) == ("cam1", "eye-to-hand", 6)
    rot, trans = pose_errors(hand_eye.R, hand_eye.t, np.array(truth["R"]), np.array(truth["t"]))
    assert rot < 0.5 and trans < 6.0   # 6 poses, robot noise 1 mm / 0.001 rad
    assert rot < 4 * np.linalg.norm(hand_eye.rotation_std_deg)
    assert np.all(np.abs(hand_eye.t - truth["t"]) < 4 * np.array(hand_eye.translation_std_mm))
    rc, report, _ = cli("report", out)
    assert rc == 0 and "hand-eye (eye-to-hand): camera cam1 in the robot base frame" in report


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
