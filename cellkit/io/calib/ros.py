"""The rig's static transforms for ROS: a tf2 YAML list, a ROS 2 launch file and a URDF.

Frames (REP-105 names, REP-103 axes), metres and unit quaternions (x, y, z, w):

- ``world``: the calibration's world frame (the reference camera's, or the user frame);
- ``<cam>_link``: the camera's body frame, x forward, y left, z up (REP-103);
- ``<cam>_optical_frame``: the camera's optical frame, z forward, x right, y down (cellkit's and
  OpenCV's camera frame, camera_info's ``header.frame_id``); ``<cam>_link`` -> optical is the fixed
  rotation rpy (-pi/2, 0, -pi/2);
- with a hand-eye result: ``base_link`` (the robot base) and ``flange`` (its mounting flange). Eye-to-hand
  places ``base_link`` in ``world``; eye-in-hand hangs the camera on ``flange``. The arm between
  ``base_link`` and ``flange`` moves: the URDF joins them with a ``floating`` joint that the robot's
  own description replaces, and tf2 gets it from the robot driver.

In an eye-in-hand cell, the hand-eye result's ``base_in_world`` (the fixed board seen by the rig's
cameras as well, `cellkit.core.sensors.robot_world`) places ``base_link`` in ``world`` and the URDF is one
tree rooted at ``world``. Without it nothing links the rig's ``world`` to the robot: the URDF's root is
then ``base_link`` and holds only the hand camera; the static list still holds every camera.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
from scipy.spatial.transform import Rotation

from cellkit.core.calib.calibration import Calibration
from cellkit.core.sensors.handeye import robot_frame_in_world
from cellkit.io.writing import write_text

# body (x forward, y left, z up) -> optical (z forward, x right, y down): columns are the optical axes in body
BODY_FROM_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
WORLD, BASE, FLANGE = "world", "base_link", "flange"


@dataclass(frozen=True)
class StaticTransform:
    """x_parent = R x_child + t, t in metres."""

    parent: str
    child: str
    R: np.ndarray
    t: np.ndarray

    @property
    def quaternion(self) -> np.ndarray:
        """(x, y, z, w)."""
        return Rotation.from_matrix(self.R).as_quat()

    @property
    def rpy(self) -> np.ndarray:
        """Fixed-axis roll, pitch, yaw (URDF's ``rpy``: R = Rz(yaw) Ry(pitch) Rx(roll)), radians.

        At pitch +-90 degrees (a camera looking straight along world z) yaw is set to 0 and roll takes it all.
        """
        R = self.R
        pitch = np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0]))
        if np.hypot(R[0, 0], R[1, 0]) > 1e-9:
            return np.array([np.arctan2(R[2, 1], R[2, 2]), pitch, np.arctan2(R[1, 0], R[0, 0])])
        return np.array([np.arctan2(-R[1, 2], R[1, 1]), pitch, 0.0])


def frame_names(camera: str) -> tuple[str, str]:
    """(body frame, optical frame) of a camera: ``<cam>_link``, ``<cam>_optical_frame``."""
    return f"{camera}_link", f"{camera}_optical_frame"


def static_transforms(calibration: Calibration) -> list[StaticTransform]:
    """Every static transform of the rig (and of the robot, when hand-eye is known), parents first."""
    out = []
    h = calibration.hand_eye
    for cam in calibration.cameras:
        body, optical = frame_names(cam.name)
        R_opt, t_opt = cam.R.T, -cam.R.T @ cam.t                       # optical -> world, mm
        if h is not None and h.mode == "eye-in-hand" and h.camera == cam.name:
            parent, R_opt, t_opt = FLANGE, h.R, h.t                     # optical -> flange
        else:
            parent = WORLD
        out.append(StaticTransform(parent, body, R_opt @ BODY_FROM_OPTICAL.T, t_opt / 1000.0))
        out.append(StaticTransform(body, optical, BODY_FROM_OPTICAL, np.zeros(3)))
    robot = robot_frame_in_world(calibration)
    if robot is not None and robot[0] == "base":
        out.insert(0, StaticTransform(WORLD, BASE, robot[1], robot[2] / 1000.0))
    return out


def write_ros_transforms(calibration: Calibration, folder: Path) -> list[Path]:
    """Write ``static_transforms.yaml``, ``static_transforms.launch.xml`` and ``cell.urdf`` into ``folder``.

    Parameters
    ----------
    calibration : Calibration
    folder : Path
        Created when missing.

    Returns
    -------
    paths : list of Path
    """
    folder.mkdir(parents=True, exist_ok=True)
    transforms = static_transforms(calibration)
    yaml_lines = ["# cellkit static transforms: x_parent = R x_child + t; metres, quaternion x y z w", "transforms:"]
    launch = ["<launch>", "  <!-- cellkit static transforms (tf2_ros static_transform_publisher, ROS 2) -->"]
    for tf in transforms:
        q = tf.quaternion
        yaml_lines += [f"  - parent: {json.dumps(tf.parent)}", f"    child: {json.dumps(tf.child)}",
                       f"    translation: [{', '.join(f'{v:.9g}' for v in tf.t)}]",
                       f"    rotation: [{', '.join(f'{v:.12g}' for v in q)}]"]
        args = " ".join([*(f"--{k} {v:.12g}" for k, v in zip(("x", "y", "z"), tf.t)),
                         *(f"--{k} {v:.12g}" for k, v in zip(("qx", "qy", "qz", "qw"), q)),
                         f"--frame-id {tf.parent} --child-frame-id {tf.child}"])
        launch.append(f'  <node pkg="tf2_ros" exec="static_transform_publisher" name={quoteattr(_node_name(tf))} '
                      f"args={quoteattr(args)}/>")
    launch.append("</launch>")
    paths = [write_text(folder / "static_transforms.yaml", "\n".join(yaml_lines) + "\n"),
             write_text(folder / "static_transforms.launch.xml", "\n".join(launch) + "\n"),
             write_text(folder / "cell.urdf", _urdf(calibration, transforms))]
    return paths


def _node_name(tf: StaticTransform) -> str:
    return "tf_" + "".join(c if c.isalnum() else "_" for c in f"{tf.parent}_to_{tf.child}")


def _urdf(calibration: Calibration, transforms: list[StaticTransform]) -> str:
    """One connected tree: root ``world`` (``base_link`` for eye-in-hand without ``base_in_world``), fixed
    joints, the arm floating."""
    h = calibration.hand_eye
    joints = list(transforms)
    if h is not None:
        joints.append(StaticTransform(BASE, FLANGE, np.eye(3), np.zeros(3)))  # the arm: floating below
    if h is not None and h.mode == "eye-in-hand" and h.base_in_world is None:
        keep = {FLANGE, BASE, *frame_names(h.camera)}
        joints = [j for j in joints if j.parent in keep and j.child in keep]
    links = list(dict.fromkeys([j.parent for j in joints] + [j.child for j in joints]))
    lines = ['<?xml version="1.0"?>',
             "<!-- cellkit rig: REP-103 body frames <cam>_link, optical frames <cam>_optical_frame; metres -->",
             '<robot name="cellkit_cell">']
    lines += [f"  <link name={quoteattr(name)}/>" for name in links]
    for j in joints:
        kind = "floating" if (j.parent, j.child) == (BASE, FLANGE) else "fixed"
        note = "  <!-- the robot arm: replaced by the robot's own description -->\n" if kind == "floating" else ""
        lines.append(f"{note}  <joint name={quoteattr(f'{j.parent}_to_{j.child}')} type=\"{kind}\">\n"
                     f"    <parent link={quoteattr(j.parent)}/>\n    <child link={quoteattr(j.child)}/>\n"
                     f"    <origin xyz=\"{' '.join(f'{v:.9g}' for v in j.t)}\" "
                     f"rpy=\"{' '.join(f'{v:.12g}' for v in j.rpy)}\"/>\n  </joint>")
    lines.append("</robot>")
    return "\n".join(lines) + "\n"
