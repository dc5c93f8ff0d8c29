"""An RGB-D camera's depth frames in a session: ``<cam>/depth/<t_ms>.png`` and ``[depth]`` in ``cellkit.toml``.

Layout::

    SESSION/<cam>/<t_ms>.png            colour frames (as for every camera)
    SESSION/<cam>/depth/<t_ms>.png      depth frames: single-channel 16-bit PNG, millimetres, 0 = no depth

    # cellkit.toml
    [depth]
    board_margin_mm = 30          # the board's white border beyond the squares (its physical edge)
    sigma_at_1m_mm = 1.0          # optional: depth std at 1 m (D455: ~1 mm), grows with distance squared
    [depth.<cam>]                 # as the device reports them (rs2 depth stream profile)
    size = [848, 480]
    K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    dist = [k1, k2, p1, p2, k3]   # optional, default none
    R = [[...], [...], [...]]     # depth -> colour extrinsics, x_colour = R x_depth + t (row-major)
    t = [x, y, z]                 # mm (rs2 reports metres: multiply by 1000)
    # or, for depth registered to the colour image (rs2.align to colour):
    aligned = true

A depth frame is paired with the colour frame nearest in time, within the session's sync tolerance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from cellkit.core.calib.calibration import CameraModel
from cellkit.core.sensors.depth_label import DepthNoise
from cellkit.core.errors import CalibrationError, InputError
from cellkit.io.calib.session import CONFIG_NAME, Session, read_config
from cellkit.io.paths import refuse_outside

DEPTH_DIR = "depth"


@dataclass(frozen=True)
class DepthCamera:
    """One RGB-D camera's depth stream in a session.

    Attributes
    ----------
    camera : str
        The colour camera's name (its folder).
    frames : tuple of (float, Path)
        (time_ms, file) of every depth frame, by time.
    aligned : bool
        Registered to the colour image: the colour camera's intrinsics apply and the nominal extrinsics are identity.
    intrinsics : CameraModel or None
        The depth camera as the device reports it, pose x_depth = R x_colour + t; None when aligned (the
        colour calibration's camera is used).
    margin_mm : float
    noise : DepthNoise
    """

    camera: str
    frames: tuple
    aligned: bool
    intrinsics: CameraModel | None
    margin_mm: float
    noise: DepthNoise


def read_depth_png(path: str | Path) -> np.ndarray:
    """A depth frame.

    Returns
    -------
    ndarray, shape (h, w), uint16, mm

    Raises
    ------
    InputError
        Unreadable, or not a single-channel 16-bit image (naming the file and what it is instead).
    """
    path = Path(path)
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(f"{path}: cannot be read as an image")
    if image.dtype != np.uint16 or image.ndim != 2:
        channels = 1 if image.ndim == 2 else image.shape[2]
        raise InputError(f"{path}: a depth frame must be a single-channel 16-bit PNG in millimetres, this one is "
                         f"{image.dtype.itemsize * 8}-bit with {channels} channel{'s' if channels > 1 else ''}")
    return image


def _matrix(entry: dict, key: str, shape: tuple, where: str) -> np.ndarray:
    try:
        value = np.asarray(entry[key], dtype=np.float64).reshape(shape)
    except KeyError:
        raise InputError(f"{where} needs {key}") from None
    except (TypeError, ValueError):
        raise InputError(f"{where}: {key} must be {' x '.join(map(str, shape))} numbers") from None
    if not np.isfinite(value).all():
        raise InputError(f"{where}: {key} contains NaN or inf")
    return value


def _depth_camera(name: str, entry: dict, where: str) -> CameraModel | None:
    """The device's depth camera from ``[depth.<cam>]`` (None when aligned)."""
    if entry.get("aligned", False):
        return None
    for key in ("size", "K", "R", "t"):
        if key not in entry:
            raise InputError(f"{where} needs size, K, R and t (the depth stream's intrinsics and its extrinsics "
                             f"to colour) or aligned = true; {key} is missing")
    size = _matrix(entry, "size", (2,), where)
    K = _matrix(entry, "K", (3, 3), where)
    dist = np.zeros(5)
    given = np.asarray(entry.get("dist", []), dtype=np.float64).ravel()
    dist[: min(5, given.size)] = given[:5]
    R_dc, t_dc = _matrix(entry, "R", (3, 3), where), _matrix(entry, "t", (3,), where)
    if abs(np.linalg.det(R_dc) - 1.0) > 1e-4 or np.abs(R_dc @ R_dc.T - np.eye(3)).max() > 1e-4:
        raise InputError(f"{where}: R is not a rotation matrix")
    # stored the other way round: x_depth = R^T x_colour - R^T t
    return CameraModel(name, (int(size[0]), int(size[1])), K, dist, R_dc.T, -R_dc.T @ t_dc)


def read_depth_cameras(session: Session) -> tuple[DepthCamera, ...]:
    """Every camera of ``session`` with a ``depth/`` folder, with its settings from ``cellkit.toml``.

    Raises
    ------
    InputError
        A depth folder without ``[depth.<cam>]`` (or with incomplete intrinsics), ``[depth.<cam>]`` for a
        camera without a depth folder or for no camera of the session, no ``board_margin_mm``, an empty depth folder, file stems that are not times.
    """
    config = read_config(session.root)
    config_path = session.root / CONFIG_NAME
    section = config.get("depth") or {}
    unknown = [k for k, v in section.items() if isinstance(v, dict) and k not in session.cameras]
    if unknown:
        raise InputError(f"{config_path}: [depth.{unknown[0]}] names no camera of the session "
                         f"(cameras: {', '.join(session.cameras)})")
    cameras = []
    for name in session.cameras:
        folder = session.root / name / DEPTH_DIR
        where = f"{config_path}: [depth.{name}]"
        entry = section.get(name)
        if refuse_outside(folder, session.root) or not folder.is_dir():
            if isinstance(entry, dict):
                raise InputError(f"{where} is given but {folder} does not exist")
            continue
        if not isinstance(entry, dict):
            raise InputError(f"{folder}: camera '{name}' has depth frames but {config_path} has no [depth.{name}] "
                             "with the depth stream's size, K, dist, R, t (or aligned = true)")
        margin = section.get("board_margin_mm")
        if not isinstance(margin, (int, float)) or not margin >= 0:
            raise InputError(f"{config_path}: [depth] needs board_margin_mm, the board's white border beyond the "
                             f"squares in mm (>= 0), got {margin!r}")
        sigma = section.get("sigma_at_1m_mm", 1.0)
        if not isinstance(sigma, (int, float)) or not (math.isfinite(sigma) and sigma > 0):
            raise InputError(f"{config_path}: [depth] sigma_at_1m_mm must be a positive number, got {sigma!r}")
        frames = []
        for path in sorted(folder.iterdir()):
            if path.name.startswith(".") or path.suffix.lower() != ".png" or refuse_outside(path, session.root):
                continue
            try:
                frames.append((float(int(path.stem)), path))
            except ValueError:
                raise InputError(f"{path}: a depth frame's stem must be its capture time in integer milliseconds") from None
        if not frames:
            raise InputError(f"{folder}: holds no depth frames (<t_ms>.png, 16-bit millimetres)")
        try:
            intrinsics = _depth_camera(name, entry, where)
        except CalibrationError as exc:
            raise InputError(f"{where}: {exc}") from None
        cameras.append(DepthCamera(name, tuple(sorted(frames, key=lambda f: f[0])), intrinsics is None, intrinsics,
                                   float(margin), DepthNoise(float(sigma))))
    return tuple(cameras)


def match_depth_frames(depth: DepthCamera, colour_times_ms: np.ndarray, tolerance_ms: float) -> np.ndarray:
    """For each colour frame, the index of the depth frame nearest in time within ``tolerance_ms``, else -1.

    Parameters
    ----------
    depth : DepthCamera
    colour_times_ms : ndarray, shape (n,)
    tolerance_ms : float

    Returns
    -------
    ndarray, shape (n,), int
    """
    times = np.array([t for t, _ in depth.frames])
    nearest = np.abs(np.asarray(colour_times_ms, float)[:, None] - times[None, :]).argmin(axis=1)
    close = np.abs(times[nearest] - colour_times_ms) <= tolerance_ms
    return np.where(close, nearest, -1)
