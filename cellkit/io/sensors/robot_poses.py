"""Robot flange poses from a CSV file, and their matching to a camera's captures.

The file (one row per pose, a header row)::

    time_ms,x,y,z,qx,qy,qz,qw        or        file,x,y,z,qx,qy,qz,qw
    1000,412.5,-80.2,530.0,0.0,1.0,0.0,0.0

x, y, z: the flange origin in the robot base frame, mm; qx qy qz qw: the flange orientation in the base
(a unit quaternion, scalar last as ROS writes it). ``time_ms`` is matched to capture times as cameras are
matched to each other (nearest, strictly within the session's sync tolerance); ``file`` names the
capture (its file name, e.g. ``1000.png``, or its stem).
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cellkit.core.sensors.handeye import match_robot_poses, quaternions_to_matrices
from cellkit.core.errors import HandEyeError, RobotPoseError

POSE_COLUMNS = ("x", "y", "z", "qx", "qy", "qz", "qw")


@dataclass(frozen=True)
class RobotPoses:
    """Flange -> base poses read from a file.

    Parameters
    ----------
    path : Path
    R : ndarray, shape (n, 3, 3)
    t : ndarray, shape (n, 3), mm
        x_base = R x_flange + t.
    time_ms : ndarray, shape (n,) or None
    files : tuple of str or None
        One of ``time_ms`` and ``files`` is given, as the file's key column.
    """

    path: Path
    R: np.ndarray
    t: np.ndarray
    time_ms: np.ndarray | None = None
    files: tuple[str, ...] | None = None


def read_robot_poses(path: str | os.PathLike) -> RobotPoses:
    """Read a robot pose CSV.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    RobotPoses

    Raises
    ------
    RobotPoseError
        Missing file, no ``time_ms``/``file`` column or a pose column missing, a value that is not a
        number, a non-unit quaternion, no rows; each names the file and the row (line number).
    """
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            reader = csv.DictReader(handle)
            header = [h.strip() for h in (reader.fieldnames or [])]
            rows = [{(k or "").strip(): v for k, v in row.items()} for row in reader]
    except FileNotFoundError:
        raise RobotPoseError(f"robot pose file {path} does not exist") from None
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise RobotPoseError(f"cannot read robot pose file {path}: {err}") from None
    key = "time_ms" if "time_ms" in header else "file" if "file" in header else None
    missing = [c for c in POSE_COLUMNS if c not in header]
    if key is None or missing:
        raise RobotPoseError(f"{path}: needs a time_ms or file column and {', '.join(POSE_COLUMNS)} "
                             f"(missing: {', '.join(([] if key else ['time_ms or file']) + missing)})")
    if not rows:
        raise RobotPoseError(f"{path}: no poses (only a header)")
    values = np.empty((len(rows), 7))
    for i, row in enumerate(rows):
        try:
            values[i] = [float(row[c]) for c in POSE_COLUMNS]
        except (TypeError, ValueError):
            raise RobotPoseError(f"{path}, line {i + 2}: x, y, z, qx, qy, qz, qw must be numbers, "
                                 f"got {[row.get(c) for c in POSE_COLUMNS]}") from None
    if not np.isfinite(values).all():
        bad = int(np.flatnonzero(~np.isfinite(values).all(axis=1))[0])
        raise RobotPoseError(f"{path}, line {bad + 2}: a pose value is NaN or inf")
    try:
        R = quaternions_to_matrices(values[:, 3:])
    except ValueError as err:
        row = int(str(err).split("row ")[1].split(" ")[0])
        raise RobotPoseError(f"{path}, line {row + 2}: {str(err).replace(f'of row {row} ', '')}; "
                             "expected qx, qy, qz, qw of a unit quaternion") from None
    if key == "time_ms":
        try:
            times = np.array([float(row["time_ms"]) for row in rows])
        except (TypeError, ValueError):
            raise RobotPoseError(f"{path}: the time_ms column must hold numbers (ms)") from None
        return RobotPoses(path, R, values[:, :3], time_ms=times)
    return RobotPoses(path, R, values[:, :3], files=tuple((row["file"] or "").strip() for row in rows))


def match_captures(poses: RobotPoses, frames, tolerance_ms: float) -> np.ndarray:
    """The robot pose of each capture of one camera.

    Parameters
    ----------
    poses : RobotPoses
    frames : sequence of cellkit.io.calib.session.Frame
        The camera's captures.
    tolerance_ms : float
        For ``time_ms`` files: |t_capture - t_pose| < tolerance.

    Returns
    -------
    index : ndarray, shape (n_frames,), int
        Row of ``poses`` per capture, -1 where none matches.

    Raises
    ------
    HandEyeError
        No capture matches any pose (naming the file and what was compared).
    """
    if poses.time_ms is not None:
        try:
            return match_robot_poses(np.array([f.time_ms for f in frames]), poses.time_ms, tolerance_ms)
        except HandEyeError as err:
            raise HandEyeError(f"{poses.path}: {err}") from None
    lookup = {}
    for i, name in enumerate(poses.files):
        lookup.setdefault(name, i)
        lookup.setdefault(Path(name).stem, i)
    index = np.array([lookup.get(f.label, lookup.get(f.path.stem, -1)) for f in frames], dtype=np.int64)
    if (index < 0).all():
        raise HandEyeError(f"{poses.path}: no 'file' entry names a capture (e.g. {poses.files[0]!r} vs "
                           f"{frames[0].label!r})" if frames else f"{poses.path}: the camera has no captures")
    return index
