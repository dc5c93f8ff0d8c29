"""Write a calibration in the formats other tools read: OpenCV, Pose2Sim/anipose, ROS, Kalibr.

Every file is written atomically (see `cellkit.io.writing.replacing`). cellkit's convention is
x_cam = R @ x_world + t in millimetres; each writer converts to its format's units (stated per format).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import cv2
import numpy as np
import tomli_w

from cellkit.core.calib.calibration import Calibration, CameraModel
from cellkit.core.errors import CalibrationError, CellkitError, InputError
from cellkit.core.geometry import matrix_to_rotvec
from cellkit.io.calib.caliscope import write_camera_array
from cellkit.io.calib.ros import write_ros_transforms
from cellkit.io.calibration_file import calibration_from_dict, calibration_to_dict
from cellkit.io.writing import replacing, write_text

FORMATS = ("opencv", "pose2sim", "ros", "kalibr", "caliscope")
_ROS_MODELS = {"radtan": "plumb_bob", "rational": "rational_polynomial", "fisheye": "equidistant"}
_DEFAULT_FILE = {"opencv": "calibration.yaml", "pose2sim": "Calib.toml", "kalibr": "camchain.yaml",
                 "caliscope": "camera_array.toml"}


def export_calibration(calibration: Calibration, fmt: str, out_path: str | os.PathLike) -> list[Path]:
    """Write ``calibration`` in another tool's format.

    Parameters
    ----------
    calibration : Calibration
    fmt : {"opencv", "pose2sim", "ros", "kalibr"}
        - ``opencv``: one ``cv2.FileStorage`` YAML: per camera ``<key>_camera_matrix``,
          ``<key>_distortion_coefficients`` (5x1 radtan, 8x1 rational as ``cv2`` takes them, 4x1 fisheye
          as ``cv2.fisheye`` takes them), ``<key>_distortion_model``, ``<key>_R`` (3x3), ``<key>_T`` (3x1, mm),
          ``<key>_image_width``/``_image_height``, plus ``camera_names``, ``cam_ids`` (comma-joined, as
          OpenCV's multiview calibration sample writes) and ``reference``, ``units``, board size.
          ``<key>`` is the camera name with characters FileStorage keys cannot hold replaced by ``_``.
        - ``pose2sim``: a Pose2Sim/anipose ``Calib.toml`` laid out like Pose2Sim's own files: a table
          per camera (key = camera name) with name, size [w, h], matrix, distortions [k1, k2, p1, p2]
          (k3 appended only when it is non-zero, which OpenCV-based readers accept), Rodrigues rotation,
          translation in METRES, fisheye = false (true with the 4 fisheye coefficients, as anipose
          reads them; rational cameras carry their 8 coefficients); then ``[metadata]`` adjusted =
          false, error = 0.0.
        - ``ros``: a folder with one ``camera_info`` YAML per camera (``<key>.yaml``), distortion_model
          plumb_bob (radtan), rational_polynomial or equidistant (fisheye), identity rectification,
          projection matrix [K | 0]; and the static transforms (tf2 YAML, ROS 2 launch file, URDF;
          `cellkit.io.calib.ros`).
        - ``kalibr``: ``camchain.yaml``: cam0..camN pinhole-radtan or pinhole-equi (fisheye) with
          ``T_cn_cnm1`` (pose of camera n relative to camera n-1, 4x4, METRES; absent for cam0) and
          ``rostopic /<name>/image_raw``. Kalibr's radtan has no k3 and Kalibr has no rational model:
          a camera with a non-zero k3 or a rational lens is refused (nothing is written).
        - ``caliscope``: caliscope's ``camera_array.toml`` (`cellkit.io.calib.caliscope.write_camera_array`).
    out_path : str or path-like
        The file to write (for ``ros``: the folder). For the single-file formats an existing folder gets
        ``calibration.yaml``, ``Calib.toml`` or ``camchain.yaml`` inside it.

    Returns
    -------
    paths : list of Path
        The files written.

    Raises
    ------
    CellkitError
        Unknown ``fmt``.
    CalibrationError
        Non-finite K/dist/R/t, R not a rotation, an unknown reference, or a lens the format cannot
        hold (named with its camera); nothing is written.
    """
    out_path = Path(out_path)
    if fmt not in FORMATS:
        raise CellkitError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    try:  # the same checks as the JSON file, so no tool receives NaN or a non-rotation
        calibration_from_dict(calibration_to_dict(calibration), source="the calibration to export")
    except InputError as err:
        raise CalibrationError(f"cannot export to {out_path}: {err}") from None
    if fmt == "ros":
        return write_ros_camera_info(calibration, out_path) + write_ros_transforms(calibration, out_path)
    if out_path.is_dir():
        out_path = out_path / _DEFAULT_FILE[fmt]
    writer = {"opencv": write_opencv_yaml, "pose2sim": write_pose2sim_toml, "kalibr": write_kalibr_camchain,
              "caliscope": write_camera_array}[fmt]
    return [writer(calibration, out_path)]


def storage_keys(names: list[str]) -> list[str]:
    """Key prefixes for ``cv2.FileStorage`` (letters, digits, ``_``; not starting with a digit), unique."""
    keys: list[str] = []
    for name in names:
        key = re.sub(r"[^A-Za-z0-9_]", "_", name)
        key = key if re.match(r"[A-Za-z_]", key) else "_" + key
        base, n = key, 2
        while key in keys:
            key, n = f"{base}_{n}", n + 1
        keys.append(key)
    return keys


def write_opencv_yaml(calibration: Calibration, path: Path) -> Path:
    """The ``opencv`` format of `export_calibration` (the suffix picks YAML, XML or JSON)."""
    names = calibration.names
    with replacing(path) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FileStorage_WRITE)
        try:
            fs.write("nb_cameras", len(names))
            fs.startWriteStruct("camera_names", cv2.FileNode_SEQ)
            for name in names:
                fs.write("", name)
            fs.endWriteStruct()
            fs.write("cam_ids", ",".join(names))
            fs.write("reference", calibration.reference)
            fs.write("units", "mm")
            if calibration.board is not None:  # the names OpenCV's calibration sample uses
                fs.write("board_width", calibration.board.cols)
                fs.write("board_height", calibration.board.rows)
                fs.write("square_size", float(calibration.board.square_mm))
            for key, cam in zip(storage_keys(names), calibration.cameras):
                fs.write(f"{key}_image_width", int(cam.image_size[0]))
                fs.write(f"{key}_image_height", int(cam.image_size[1]))
                fs.write(f"{key}_camera_matrix", np.asarray(cam.K, dtype=np.float64))
                fs.write(f"{key}_distortion_coefficients", np.asarray(cam.dist, dtype=np.float64).reshape(-1, 1))
                fs.write(f"{key}_distortion_model", cam.model)
                fs.write(f"{key}_R", np.asarray(cam.R, dtype=np.float64))
                fs.write(f"{key}_T", np.asarray(cam.t, dtype=np.float64).reshape(3, 1))
                fs.write(f"{key}_nr_of_frames", int(cam.n_views))
                if np.isfinite(cam.rms_px):
                    fs.write(f"{key}_avg_reprojection_error", float(cam.rms_px))
        finally:
            fs.release()
    return path


def write_pose2sim_toml(calibration: Calibration, path: Path) -> Path:
    """The ``pose2sim`` format of `export_calibration`, line for line like Pose2Sim's ``Calib.toml``."""
    lines: list[str] = []
    for cam in calibration.cameras:
        K = np.asarray(cam.K, dtype=np.float64)
        dist = np.asarray(cam.dist, dtype=np.float64).ravel()
        if cam.model == "radtan":
            dist = dist if dist[4] != 0.0 else dist[:4]
        lines += [
            f"[{_toml_key(cam.name)}]",
            _toml_line("name", cam.name),
            f"size = {_toml_list([float(cam.image_size[0]), float(cam.image_size[1])])}",
            "matrix = [ " + ", ".join(_toml_list(row) for row in K) + "]",
            f"distortions = {_toml_list(dist)}",
            f"rotation = {_toml_list(matrix_to_rotvec(np.asarray(cam.R, dtype=np.float64)))}",
            f"translation = {_toml_list(np.asarray(cam.t, dtype=np.float64) / 1000.0)}",
            f"fisheye = {'true' if cam.model == 'fisheye' else 'false'}",
            "",
        ]
    lines += ["[metadata]", "adjusted = false", "error = 0.0", ""]
    write_text(path, "\n".join(lines))
    return path


def write_ros_camera_info(calibration: Calibration, folder: Path) -> list[Path]:
    """The ``ros`` format of `export_calibration`: ``folder/<key>.yaml`` per camera."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, cam in zip(storage_keys(calibration.names), calibration.cameras):
        K = np.asarray(cam.K, dtype=np.float64)
        P = np.hstack([K, np.zeros((3, 1))])
        text = "\n".join(
            [
                f"image_width: {int(cam.image_size[0])}",
                f"image_height: {int(cam.image_size[1])}",
                f"camera_name: {json.dumps(cam.name)}",
                *_ros_matrix("camera_matrix", K),
                f"distortion_model: {_ROS_MODELS[cam.model]}",
                *_ros_matrix("distortion_coefficients", np.asarray(cam.dist, dtype=np.float64).reshape(1, -1)),
                *_ros_matrix("rectification_matrix", np.eye(3)),
                *_ros_matrix("projection_matrix", P),
                "",
            ]
        )
        paths.append(write_text(folder / f"{key}.yaml", text))
    return paths


def write_kalibr_camchain(calibration: Calibration, path: Path) -> Path:
    """The ``kalibr`` format of `export_calibration`."""
    for cam in calibration.cameras:
        if cam.model == "rational":
            raise CalibrationError(f"cannot export camera {cam.name!r} to Kalibr: Kalibr has no rational (8-coefficient) "
                                   "lens model; recalibrate it with --lens radtan or fisheye, or export to opencv or ros")
        if cam.model == "radtan" and cam.dist[4] != 0.0:
            raise CalibrationError(f"cannot export camera {cam.name!r} to Kalibr: its k3 = {cam.dist[4]:.6g} and Kalibr's "
                                   "radtan model has only k1, k2, p1, p2 (dropping k3 would move the image corners); "
                                   "export to opencv or ros, which carry k3")
    index = {name: i for i, name in enumerate(calibration.names)}
    overlaps: dict[int, set[int]] = {i: set() for i in index.values()}
    for pair in calibration.pairs:
        if pair.enabled and pair.n_shared > 0:
            overlaps[index[pair.a]].add(index[pair.b])
            overlaps[index[pair.b]].add(index[pair.a])
    lines: list[str] = []
    previous: CameraModel | None = None
    for i, cam in enumerate(calibration.cameras):
        K = np.asarray(cam.K, dtype=np.float64)
        dist = np.asarray(cam.dist, dtype=np.float64).ravel()
        lines.append(f"cam{i}:")
        if previous is not None:
            lines.append("  T_cn_cnm1:")
            lines += [f"  - {_yaml_list(row)}" for row in _relative_pose_m(previous, cam)]
        lines += [
            f"  cam_overlaps: {_yaml_list(sorted(overlaps[i]))}",
            "  camera_model: pinhole",
            f"  distortion_coeffs: {_yaml_list(dist[:4])}",
            f"  distortion_model: {'equidistant' if cam.model == 'fisheye' else 'radtan'}",
            f"  intrinsics: {_yaml_list([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])}",
            f"  resolution: {_yaml_list([int(cam.image_size[0]), int(cam.image_size[1])])}",
            f"  rostopic: {json.dumps('/' + cam.name + '/image_raw')}",
        ]
        if K[0, 1] != 0.0:
            lines.append(f"  # skew K[0][1] = {_yaml_number(K[0, 1])} dropped: Kalibr's pinhole model has none")
        previous = cam
    write_text(path, "\n".join(lines) + "\n")
    return path


def _relative_pose_m(previous: CameraModel, cam: CameraModel) -> np.ndarray:
    """4x4 T with x_cam = T x_previous, translation in metres."""
    R_prev, R = np.asarray(previous.R, dtype=np.float64), np.asarray(cam.R, dtype=np.float64)
    R_rel = R @ R_prev.T
    t_rel = np.asarray(cam.t, dtype=np.float64) - R_rel @ np.asarray(previous.t, dtype=np.float64)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_rel, t_rel / 1000.0
    return T


def _toml_key(name: str) -> str:
    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else tomli_w.dumps({"k": name})[4:].strip()


def _toml_line(key: str, value: object) -> str:
    return tomli_w.dumps({key: value}).strip()


def _toml_list(values) -> str:
    """Pose2Sim's spelling ``[ a, b, c]`` with round-trip float text (TOML and Python agree on repr)."""
    return "[ " + ", ".join(repr(float(v)) for v in np.asarray(values, dtype=np.float64).ravel()) + "]"


def _ros_matrix(key: str, M: np.ndarray) -> list[str]:
    return [f"{key}:", f"  rows: {M.shape[0]}", f"  cols: {M.shape[1]}", f"  data: {_yaml_list(M.ravel())}"]


def _yaml_list(values) -> str:
    return "[" + ", ".join(_yaml_number(v) for v in values) + "]"


def _yaml_number(value) -> str:
    """Number text that YAML 1.1 readers (PyYAML, rospy) also take as a float: ``1e-05`` -> ``1.0e-05``."""
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    text = repr(float(value))
    mantissa, e, exponent = text.partition("e")
    if e and "." not in mantissa:
        text = f"{mantissa}.0e{exponent}"
    return text
