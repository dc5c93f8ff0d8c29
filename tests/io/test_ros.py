"""ROS static transforms: the URDF parsed by ROS's own parser (urdf_parser_py), the tf2 YAML, REP-103 axes."""

from dataclasses import replace

import numpy as np
import yaml
from urdf_parser_py import urdf  # the test extra pins it (requirements/lock.txt)
from scipy.spatial.transform import Rotation

from cellkit.core.calib.calibration import HandEye
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.io.exporters import export_calibration

from test_calibration_file import rig_calibration


X_R = rotvec_to_matrix(np.array([0.2, -1.9, 0.4]))
X_t = np.array([35.0, -1250.0, 780.0])


def _chain(robot, root: str, tip: str) -> tuple[np.ndarray, np.ndarray]:
    """x_root = R x_tip + t from the parsed URDF's joint origins (rpy fixed-axis), metres."""
    R, t = np.eye(3), np.zeros(3)
    joints = {j.name: j for j in robot.joints}
    for name in robot.get_chain(root, tip, links=False):
        o = joints[name].origin
        Rj = Rotation.from_euler("xyz", o.rpy).as_matrix()
        R, t = R @ Rj, R @ np.array(o.xyz) + t
    return R, t


def _export(tmp_path, mode: str):
    calibration = replace(rig_calibration(), hand_eye=HandEye("right", mode, X_R, X_t))
    paths = export_calibration(calibration, "ros", tmp_path)
    assert [p.name for p in paths[3:]] == ["static_transforms.yaml", "static_transforms.launch.xml", "cell.urdf"]
    return calibration, urdf.URDF.from_xml_string((tmp_path / "cell.urdf").read_bytes())


def test_eye_to_hand_urdf_places_cameras_and_robot_base_in_world(tmp_path):
    calibration, robot = _export(tmp_path, "eye-to-hand")
    assert robot.get_root() == "world"
    names = {link.name for link in robot.links}
    assert {"world", "base_link", "flange", "left_link", "left_optical_frame", "top_optical_frame"} <= names
    for cam in calibration.cameras:
        R, t = _chain(robot, "world", f"{cam.name}_optical_frame")
        np.testing.assert_allclose(R, cam.R.T, atol=1e-9)
        np.testing.assert_allclose(t, cam.center / 1000.0, atol=1e-9)
        R_body, _ = _chain(robot, "world", f"{cam.name}_link")
        # REP-103: the body's x (forward) is the optical z, its z (up) the optical -y
        np.testing.assert_allclose(R_body[:, 0], cam.R.T[:, 2], atol=1e-9)
        np.testing.assert_allclose(R_body[:, 2], -cam.R.T[:, 1], atol=1e-9)
    joint = next(j for j in robot.joints if j.child == "right_optical_frame")
    np.testing.assert_allclose(joint.origin.rpy, [-np.pi / 2, 0, -np.pi / 2], atol=1e-12)
    R_wb, t_wb = _chain(robot, "world", "base_link")
    R_wc, t_wc = _chain(robot, "world", "right_optical_frame")
    np.testing.assert_allclose(R_wb.T @ R_wc, X_R, atol=1e-9)               # x_base = R x_cam + t
    np.testing.assert_allclose(R_wb.T @ (t_wc - t_wb), X_t / 1000.0, atol=1e-9)
    assert next(j for j in robot.joints if j.child == "flange").type == "floating"
    listed = yaml.safe_load((tmp_path / "static_transforms.yaml").read_text())["transforms"]
    assert {(tf["parent"], tf["child"]) for tf in listed} == {(j.parent, j.child) for j in robot.joints if j.type == "fixed"}
    assert (tmp_path / "static_transforms.launch.xml").read_text().count("exec=\"static_transform_publisher\"") == len(listed)


def test_eye_in_hand_urdf_hangs_the_camera_on_the_flange(tmp_path):
    _, robot = _export(tmp_path, "eye-in-hand")
    assert robot.get_root() == "base_link"
    R, t = _chain(robot, "flange", "right_optical_frame")
    np.testing.assert_allclose(R, X_R, atol=1e-9)
    np.testing.assert_allclose(t, X_t / 1000.0, atol=1e-9)
    listed = yaml.safe_load((tmp_path / "static_transforms.yaml").read_text())["transforms"]
    assert {"parent": "flange", "child": "right_link"}.items() <= next(tf for tf in listed if tf["child"] == "right_link").items()


def test_eye_in_hand_with_the_base_in_world_is_one_tree_rooted_at_world(tmp_path):
    base_R, base_t = rotvec_to_matrix(np.array([0.1, -0.2, 2.5])), np.array([1500.0, -300.0, 20.0])
    calibration = replace(rig_calibration(), hand_eye=HandEye("right", "eye-in-hand", X_R, X_t,
                                                                 base_in_world=(base_R, base_t)))
    export_calibration(calibration, "ros", tmp_path)
    robot = urdf.URDF.from_xml_string((tmp_path / "cell.urdf").read_bytes())
    assert robot.get_root() == "world"
    R, t = _chain(robot, "world", "base_link")                            # x_world = R x_base + t
    np.testing.assert_allclose(R, base_R, atol=1e-9)
    np.testing.assert_allclose(t, base_t / 1000.0, atol=1e-9)
    R, t = _chain(robot, "flange", "right_optical_frame")
    np.testing.assert_allclose(R, X_R, atol=1e-9)
    np.testing.assert_allclose(t, X_t / 1000.0, atol=1e-9)
    for cam in ("left", "top"):                                           # the fixed cameras stay in the same tree
        R, t = _chain(robot, "world", f"{cam}_optical_frame")
        np.testing.assert_allclose(R, calibration.camera(cam).R.T, atol=1e-9)
    listed = yaml.safe_load((tmp_path / "static_transforms.yaml").read_text())["transforms"]
    assert listed[0]["parent"] == "world" and listed[0]["child"] == "base_link"
