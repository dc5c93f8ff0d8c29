"""Read calibrations written by other tools: Pose2Sim/anipose TOML, Qualisys ``.qca``, cellkit's OpenCV YAML.

Every reader returns a `Calibration` in cellkit's convention (x_cam = R @ x_world + t, millimetres) and
raises `InputError` naming the file and the field on bad input. Imported calibrations keep the other
tool's world frame; ``reference`` is the camera with an identity pose if there is one, else the first.
Per-camera RMS values the other tool does not give in pixels are NaN.
"""

from __future__ import annotations

import os
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import Calibration, CameraModel
from cellkit.core.errors import BoardError, InputError
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.io._schema import camera_intrinsics, finite_array, rotation_matrix
from cellkit.io.exporters import storage_keys

# Qualisys cameras look along their -z axis with y up; OpenCV's look along +z with y down.
_QUALISYS_TO_OPENCV = np.diag([1.0, -1.0, -1.0])


def read_pose2sim_toml(path: str | os.PathLike, board: Board | None = None) -> Calibration:
    """Read a Pose2Sim / anipose ``Calib.toml``.

    Parameters
    ----------
    path : str or path-like
        Camera tables hold name, size [w, h], matrix (3x3), distortions [k1, k2, p1, p2(, k3)], rotation
        (Rodrigues, world -> camera) and translation (METRES); other tables (``metadata`` ...) are skipped.
    board : Board, optional
        The board to record in the calibration (the TOML file does not say).

    Returns
    -------
    calibration : Calibration
        Translations in millimetres; metrics ``method`` = ``"pose2sim import"``.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            document = tomllib.load(f)
    except FileNotFoundError:
        raise InputError(f"calibration file {path} does not exist") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise InputError(f"{path}: not a readable TOML file ({err})") from None
    cameras = []
    for key, table in document.items():
        if not (isinstance(table, dict) and "matrix" in table):
            continue
        where = f"[{key}]"
        for field in ("size", "matrix", "distortions", "rotation", "translation"):
            if field not in table:
                raise InputError(f"{path}: missing key '{field}' in table {where}")
        name = str(table.get("name", key))
        size = finite_array(table["size"], (2,), f"{where}.size", str(path))
        distortions = table["distortions"]
        model = "fisheye" if table.get("fisheye", False) else "rational" if isinstance(distortions, list) and len(distortions) == 8 else "radtan"
        counts = (4,) if model == "fisheye" else (4, 5, 8)
        if not (isinstance(distortions, list) and len(distortions) in counts):
            raise InputError(f"{path}: {where}.distortions must be a list of {' or '.join(map(str, counts))} numbers, "
                             f"got {distortions!r}")
        dist = list(distortions) + [0.0] * (5 - len(distortions)) if model == "radtan" else distortions  # k3 = 0 when absent
        K, dist = camera_intrinsics(table["matrix"], dist, where, str(path), model)
        rotvec = finite_array(table["rotation"], (3,), f"{where}.rotation", str(path))
        t_m = finite_array(table["translation"], (3,), f"{where}.translation", str(path))
        cameras.append(CameraModel(name, _image_size(size, where, path), K, dist, rotvec_to_matrix(rotvec), t_m * 1000.0,
                                   model=model))
    if not cameras:
        raise InputError(f"{path}: no camera tables (tables with a 'matrix' key) found")
    metrics = {}
    metadata = document.get("metadata")
    if isinstance(metadata, dict) and "error" in metadata:
        metrics["pose2sim_error"] = metadata["error"]
    return _imported(cameras, board, "pose2sim import", path, metrics)


def read_qualisys_qca(path: str | os.PathLike) -> Calibration:
    """Read a Qualisys ``.qca`` calibration (XML), e.g. the one Pose2Sim's demo ships.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    calibration : Calibration
        In the Qualisys lab frame (Z up), millimetres. Intrinsics are stored in 1/64 px:
        fx = focalLengthU / 64, cx = centerPointU / 64 - fov_video.left (likewise v / top); image size
        from ``fov_video``. ``transform`` holds the camera position (x, y, z, mm) and its rotation
        r_ij, whose rows are the camera axes in the lab frame; converted to x_cam = R x_world + t with
        OpenCV's camera axes. Distortion radialDistortion1..3 and tangentalDistortion1..2 are taken as
        written (k1, k2, k3, p1, p2), not divided by 64 as Pose2Sim's converter does: the checkerboard
        photos of the same cameras support raw values (k1 about -0.05). ``metrics`` keeps Qualisys'
        per-camera ``avg-residual`` (mm) as ``qualisys_avg_residual_mm``.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise InputError(f"calibration file {path} does not exist") from None
    except (OSError, ET.ParseError) as err:
        raise InputError(f"{path}: not a readable Qualisys XML calibration ({err})") from None
    cameras, residuals = [], {}
    for i, element in enumerate(root.iter("camera")):
        if element.get("active", "1") != "1":
            continue
        name = element.get("serial") or f"camera_{i + 1}"
        where = f"camera {name!r}"
        if element.get("viewrotation", "0") not in ("0", "0.0"):
            raise InputError(f"{path}: {where} has viewrotation {element.get('viewrotation')}; only 0 is supported")
        fov = _numbers(element, "fov_video", ("left", "top", "right", "bottom"), where, path)
        intr = _numbers(
            element,
            "intrinsic",
            ("focalLengthU", "focalLengthV", "centerPointU", "centerPointV", "radialDistortion1",
             "radialDistortion2", "radialDistortion3", "tangentalDistortion1", "tangentalDistortion2"),
            where,
            path,
        )
        skew = float(element.find("intrinsic").get("skew", "0"))
        pose = _numbers(
            element, "transform", ("x", "y", "z", *(f"r{a}{b}" for a in (1, 2, 3) for b in (1, 2, 3))), where, path
        )
        K = [
            [intr["focalLengthU"] / 64.0, skew / 64.0, intr["centerPointU"] / 64.0 - fov["left"]],
            [0.0, intr["focalLengthV"] / 64.0, intr["centerPointV"] / 64.0 - fov["top"]],
            [0.0, 0.0, 1.0],
        ]
        dist = [intr["radialDistortion1"], intr["radialDistortion2"], intr["tangentalDistortion1"],
                intr["tangentalDistortion2"], intr["radialDistortion3"]]
        K, dist = camera_intrinsics(K, dist, where, str(path))
        axes = [[pose[f"r{a}{b}"] for b in (1, 2, 3)] for a in (1, 2, 3)]
        R = _QUALISYS_TO_OPENCV @ rotation_matrix(axes, f"{where} transform r11..r33", str(path))
        center = np.array([pose["x"], pose["y"], pose["z"]])
        size = (int(round(fov["right"] - fov["left"] + 1)), int(round(fov["bottom"] - fov["top"] + 1)))
        cameras.append(CameraModel(name, size, K, dist, R, -R @ center))
        if element.get("avg-residual") is not None:
            residuals[name] = float(element.get("avg-residual"))
    if not cameras:
        raise InputError(f"{path}: no active <camera> elements found")
    return _imported(cameras, None, "qualisys import", path, {"qualisys_avg_residual_mm": residuals})


def read_opencv_yaml(path: str | os.PathLike) -> Calibration:
    """Read back the ``opencv`` export of `cellkit.io.exporters.export_calibration`.

    Parameters
    ----------
    path : str or path-like
        A ``cv2.FileStorage`` file with ``camera_names`` and per camera ``<key>_camera_matrix``,
        ``<key>_distortion_coefficients``, ``<key>_R``, ``<key>_T`` (mm), ``<key>_image_width``,
        ``<key>_image_height``.

    Returns
    -------
    calibration : Calibration
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"calibration file {path} does not exist")
    try:
        fs = cv2.FileStorage(str(path), cv2.FileStorage_READ)
    except cv2.error as err:
        raise InputError(f"{path}: not a readable OpenCV FileStorage file ({err.err})") from None
    try:
        if not fs.isOpened():
            raise InputError(f"{path}: not a readable OpenCV FileStorage file")
        names_node = fs.getNode("camera_names")
        if names_node.empty() or not names_node.isSeq():
            raise InputError(f"{path}: missing 'camera_names' (a list of camera names)")
        names = [names_node.at(i).string() for i in range(names_node.size())]
        units = fs.getNode("units").string() if not fs.getNode("units").empty() else "mm"
        if units != "mm":
            raise InputError(f"{path}: 'units' is {units!r}; only 'mm' is supported")
        cameras = []
        for name, key in zip(names, storage_keys(names)):
            field = {part: _node_value(fs, f"{key}_{part}", path) for part in
                     ("camera_matrix", "distortion_coefficients", "R", "T", "image_width", "image_height")}
            where = f"camera {name!r}"
            dist = np.asarray(field["distortion_coefficients"], dtype=np.float64).ravel()
            model_node = fs.getNode(f"{key}_distortion_model")
            model = model_node.string() if not model_node.empty() else "rational" if dist.size == 8 else "radtan"
            if dist.size == 4 and model == "radtan":
                dist = np.append(dist, 0.0)
            K, dist = camera_intrinsics(field["camera_matrix"], dist, where, str(path), model)
            R = rotation_matrix(field["R"], f"{key}_R", str(path))
            t = finite_array(np.asarray(field["T"], dtype=np.float64).ravel(), (3,), f"{key}_T", str(path))
            size = _image_size(np.array([field["image_width"], field["image_height"]]), where, path)
            rms = fs.getNode(f"{key}_avg_reprojection_error")
            n_views = fs.getNode(f"{key}_nr_of_frames")
            cameras.append(CameraModel(name, size, K, dist, R, t, rms.real() if not rms.empty() else float("nan"),
                                       int(n_views.real()) if not n_views.empty() else 0, model=model))
        board = None
        if not fs.getNode("board_width").empty():
            try:
                board = Board(int(fs.getNode("board_width").real()), int(fs.getNode("board_height").real()),
                              fs.getNode("square_size").real())
            except BoardError as err:
                raise InputError(f"{path}: invalid board_width/board_height/square_size: {err}") from None
        reference = fs.getNode("reference").string() if not fs.getNode("reference").empty() else None
    finally:
        fs.release()
    if reference is not None and reference not in names:
        raise InputError(f"{path}: 'reference' {reference!r} is not one of the cameras ({', '.join(names)})")
    return _imported(cameras, board, "opencv import", path, {}, reference)


def _imported(cameras, board, method, path, extra, reference=None) -> Calibration:
    if reference is None:
        identity = [c.name for c in cameras if np.allclose(c.R, np.eye(3), atol=1e-9) and np.allclose(c.t, 0, atol=1e-9)]
        reference = identity[0] if identity else cameras[0].name
    names = [c.name for c in cameras]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise InputError(f"{path}: camera names must be unique; repeated: {', '.join(duplicates)}")
    metrics = {
        "rms_px": float("nan"),
        "per_camera_rms_px": {c.name: float(c.rms_px) for c in cameras},
        "method": method,
        "source": Path(path).name,
        **extra,
    }
    return Calibration(board=board, reference=reference, cameras=tuple(cameras), pairs=(), metrics=metrics)


def _image_size(size: np.ndarray, where: str, path: Path) -> tuple[int, int]:
    if not all(float(v).is_integer() and v > 0 for v in size):
        raise InputError(f"{path}: {where} image size must be whole positive pixels, got {list(size)}")
    return int(size[0]), int(size[1])


def _numbers(element: ET.Element, child: str, names: tuple[str, ...], where: str, path: Path) -> dict[str, float]:
    node = element.find(child)
    if node is None:
        raise InputError(f"{path}: {where} has no <{child}> element")
    values = {}
    for name in names:
        text = node.get(name)
        try:
            values[name] = float(text)
        except (TypeError, ValueError):
            raise InputError(f"{path}: {where} <{child}> attribute {name!r} is missing or not a number") from None
    return values


def _node_value(fs: cv2.FileStorage, key: str, path: Path):
    node = fs.getNode(key)
    if node.empty():
        raise InputError(f"{path}: missing '{key}'")
    if node.isInt() or node.isReal():
        return node.real()
    value = node.mat()
    if value is None:
        raise InputError(f"{path}: '{key}' is not a matrix")
    return value
