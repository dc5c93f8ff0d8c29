"""Robot pose CSV: reading, matching to captures, refusing bad files; hand_eye in the calibration JSON."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cellkit.core.calib.calibration import HandEye
from cellkit.core.errors import HandEyeError, InputError, RobotPoseError
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.io.sensors.robot_poses import match_captures, read_robot_poses
from cellkit.io.calib.session import Frame
from cellkit.io.calibration_file import read_calibration, write_calibration

from test_calibration_file import rig_calibration

NAN = float("nan")

HEADER = "time_ms,x,y,z,qx,qy,qz,qw\n"
HALF_TURN_Z = f"0,0,{float(np.sin(np.pi / 4))!r},{float(np.cos(np.pi / 4))!r}"


def _frames(times):
    return [Frame("cam1", float(t), Path(f"/s/cam1/{t}.png")) for t in times]


def test_time_and_file_keyed_files_give_poses_and_match(tmp_path):
    path = tmp_path / "poses.csv"
    path.write_text(HEADER + f"1010,100,-20.5,300,{HALF_TURN_Z}\n2990,0,0,0,0,0,0,1\n")
    poses = read_robot_poses(path)
    np.testing.assert_allclose(poses.t[0], [100, -20.5, 300])
    np.testing.assert_allclose(poses.R[0], rotvec_to_matrix(np.array([0, 0, np.pi / 2])), atol=1e-12)
    assert match_captures(poses, _frames([1000, 2000, 3000]), 60.0).tolist() == [0, -1, 1]
    by_file = tmp_path / "by_file.csv"
    by_file.write_text("file,x,y,z,qx,qy,qz,qw\n3000.png,1,2,3,0,0,0,1\n1000,4,5,6,0,0,0,1\n")
    assert match_captures(read_robot_poses(by_file), _frames([1000, 2000, 3000]), 60.0).tolist() == [1, -1, 0]


@pytest.mark.parametrize("text, message", [
    ("time_ms,x,y,z,qx,qy,qz\n1,0,0,0,0,0,0\n", "missing: qw"),
    ("x,y,z,qx,qy,qz,qw\n0,0,0,0,0,0,1\n", "missing: time_ms or file"),
    (HEADER + "1,0,0,0,0,0,0,1\n2,0,0,0,0,0,0,1.5\n", "line 3: quaternion has norm 1.5"),
    (HEADER + "1,0,zero,0,0,0,0,1\n", "line 2: x, y, z, qx, qy, qz, qw must be numbers"),
    (HEADER, "no poses"),
])
def test_malformed_files_name_the_file_and_line(tmp_path, text, message):
    path = tmp_path / "poses.csv"
    path.write_text(text)
    with pytest.raises(RobotPoseError, match=message) as info:
        read_robot_poses(path)
    assert str(path) in str(info.value) and isinstance(info.value, InputError)


def test_poses_that_never_match_a_capture_are_refused(tmp_path):
    path = tmp_path / "poses.csv"
    path.write_text(HEADER + "90000,0,0,0,0,0,0,1\n")
    with pytest.raises(HandEyeError, match=f"{path}: no robot pose lies within 60 ms"):
        match_captures(read_robot_poses(path), _frames([1000, 2000]), 60.0)
    with pytest.raises(RobotPoseError, match="does not exist"):
        read_robot_poses(tmp_path / "missing.csv")


def test_hand_eye_round_trips_through_the_calibration_file(tmp_path):
    hand_eye = HandEye("right", "eye-to-hand", rotvec_to_matrix(np.array([0.1, -2.0, 0.3])), np.array([10.0, -1200.5, 800.0]),
                       (0.01, 0.02, 0.03), (0.5, float("nan"), 0.7), 0.31, 14)
    path = write_calibration(replace(rig_calibration(), hand_eye=hand_eye), tmp_path / "c.json")
    back = read_calibration(path).hand_eye
    assert (back.camera, back.mode, back.n_views) == ("right", "eye-to-hand", 14)
    np.testing.assert_allclose(back.R, hand_eye.R, atol=1e-15)
    np.testing.assert_allclose(back.t, hand_eye.t)
    np.testing.assert_allclose(back.translation_std_mm, hand_eye.translation_std_mm)  # NaN -> null -> NaN
    assert read_calibration(write_calibration(rig_calibration(), tmp_path / "plain.json")).hand_eye is None
    text = path.read_text().replace('"eye-to-hand"', '"eye-on-base"')
    (tmp_path / "bad.json").write_text(text)
    with pytest.raises(InputError, match="hand_eye.mode must be one of"):
        read_calibration(tmp_path / "bad.json")
    base = (rotvec_to_matrix(np.array([0.0, 0.1, 1.0])), np.array([900.0, 5.0, -2.0]))
    std = ((0.08, 0.07, NAN), (1.5, 1.4, 2.1))
    path = write_calibration(replace(rig_calibration(), hand_eye=replace(hand_eye, mode="eye-in-hand", base_in_world=base,
                                                                         base_in_world_std=std)),
                             tmp_path / "in_hand.json")
    back = read_calibration(path).hand_eye
    np.testing.assert_allclose(back.base_in_world[0], base[0], atol=1e-15)
    np.testing.assert_allclose(back.base_in_world[1], base[1])
    np.testing.assert_allclose(np.array(back.base_in_world_std), np.array(std))  # NaN -> null -> NaN
    assert read_calibration(tmp_path / "c.json").hand_eye.base_in_world is None
    # the robot's poses of the captures
    F = (rotvec_to_matrix(np.array([[0.1, 0.2, 0.3], [-0.4, 0.0, 2.0]])),
         np.array([[500.0, 1.5, 300.0], [0.0, -2.0, 900.0]]))
    path = write_calibration(replace(rig_calibration(), hand_eye=replace(hand_eye, flange_poses=F)),
                             tmp_path / "f.json")
    back = read_calibration(path).hand_eye.flange_poses
    np.testing.assert_allclose(back[0], F[0], atol=1e-15)
    np.testing.assert_allclose(back[1], F[1])
    assert read_calibration(tmp_path / "c.json").hand_eye.flange_poses is None
    (tmp_path / "bad.json").write_text(path.read_text().replace("500.0", "500.0, 7.0"))
    with pytest.raises(InputError, match=r"hand_eye.flange_poses.t\[0\] must have shape 3"):
        read_calibration(tmp_path / "bad.json")
