"""caliscope sessions and calibrations: import a caliscope recording as a cellkit session, read and write
caliscope's ``camera_array.toml``.

caliscope's recording folder: ``cam_<i>.mp4``, ``timestamps.csv`` (``sync_index, cam_id, frame_time`` in
seconds), ``charuco.toml`` (its board) and optionally ``camera_array.toml`` (its calibration: per camera
``matrix``, ``distortions``, ``rotation`` (3 x 3), ``translation`` in metres with x_cam = R x_world + t,
``size``, ``error`` = intrinsic RMS px, ``rotation_count`` = quarter turns for display only).
"""

from __future__ import annotations

import csv
import re
import shutil
import tomllib
from pathlib import Path

import numpy as np
import tomli_w

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import Calibration, CameraModel
from cellkit.core.errors import BoardError, CalibrationError, InputError
from cellkit.io.history import HISTORY_DIR, keep_previous, require_new_folder
from cellkit.io.writing import replacing

CALISCOPE_CALIBRATION = "caliscope_calibration.json"
_CM_PER_UNIT = {"cm": 1.0, "centimeter": 1.0, "mm": 0.1, "inch": 2.54, "in": 2.54, "m": 100.0}
_VIDEO = re.compile(r"cam_(\d+)\.mp4")


def _read_toml(path: Path) -> dict:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: missing (a caliscope session needs it)") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None


def read_caliscope_board(path: str | Path) -> Board:
    """The ChArUco board of a caliscope ``charuco.toml``.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    Board
        ``columns`` x ``rows`` squares; square side from ``square_size_override_cm`` when given, else
        ``board_height / rows`` in ``units``; marker side ``aruco_scale`` x square; ``dictionary``,
        ``inverted``, ``legacy_pattern`` as given.

    Raises
    ------
    InputError
        Missing file, missing or invalid fields (naming the file).
    """
    path = Path(path)
    spec = _read_toml(path)
    try:
        columns, rows = int(spec["columns"]), int(spec["rows"])
        if spec.get("square_size_override_cm") is not None:
            square_mm = 10.0 * float(spec["square_size_override_cm"])
        else:
            unit = str(spec.get("units", "inch")).lower()
            square_mm = 10.0 * _CM_PER_UNIT[unit] * float(spec["board_height"]) / rows
        return Board.charuco(columns, rows, square_mm, marker_ratio=float(spec.get("aruco_scale", 0.75)),
                             dictionary=str(spec.get("dictionary", "DICT_4X4_50")),
                             legacy_pattern=bool(spec.get("legacy_pattern", False)),
                             inverted=bool(spec.get("inverted", False)))
    except KeyError as exc:
        raise InputError(f"{path}: missing field {exc} (or unknown units)") from None
    except (BoardError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: invalid board ({exc})") from None


def read_camera_array(path: str | Path, board: Board | None = None) -> Calibration:
    """A caliscope ``camera_array.toml`` as a `Calibration` (lengths in mm, caliscope's world frame).

    Parameters
    ----------
    path : path-like
    board : Board, optional
        Recorded in the result.

    Returns
    -------
    Calibration
        Cameras ``cam_<id>`` in id order; ``rms_px`` = caliscope's ``error``; reference = the camera
        whose pose is closest to the world frame (caliscope anchors its world on one camera).
    """
    path = Path(path)
    doc = _read_toml(path)
    cams = []
    for key, entry in sorted((doc.get("cameras") or {}).items(), key=lambda kv: int(kv[0])):
        where = f"{path}: [cameras.{key}]"
        try:
            K = np.asarray(entry["matrix"], dtype=np.float64).reshape(3, 3)
            dist = np.zeros(5)
            given = np.asarray(entry["distortions"], dtype=np.float64).ravel()[:5]
            dist[: given.size] = given
            R = np.asarray(entry["rotation"], dtype=np.float64).reshape(3, 3)
            t = 1000.0 * np.asarray(entry["translation"], dtype=np.float64).reshape(3)
            size = tuple(int(v) for v in entry["size"])
        except KeyError as exc:
            raise InputError(f"{where} missing {exc} (the camera is not calibrated)") from None
        except (TypeError, ValueError) as exc:
            raise InputError(f"{where} invalid ({exc})") from None
        if not all(np.isfinite(a).all() for a in (K, dist, R, t)):
            raise InputError(f"{where} contains NaN or inf")
        cams.append(CameraModel(f"cam_{int(entry.get('cam_id', key))}", size, K, dist, R, t,
                                float(entry.get("error", float("nan"))), int(entry.get("grid_count", 0))))
    if not cams:
        raise InputError(f"{path}: no [cameras.<id>] tables")
    reference = min(cams, key=lambda c: float(np.linalg.norm(c.R - np.eye(3)) + np.linalg.norm(c.t) / 1000.0)).name
    return Calibration(board, reference, tuple(cams), (), {"method": "caliscope", "source": str(path)})


def _caliscope_times(path: Path, names: list[str]) -> dict[str, list[float]]:
    """frame_time (s) per camera from caliscope's timestamps.csv, in video frame order (sorted by time)."""
    times: dict[str, list[float]] = {}
    try:
        with path.open(newline="") as handle:
            for line, row in enumerate(csv.DictReader(handle), start=2):
                try:
                    times.setdefault(f"cam_{int(row['cam_id'])}", []).append(float(row["frame_time"]))
                except (KeyError, TypeError, ValueError):
                    raise InputError(f"{path}: line {line}: needs columns cam_id, frame_time (seconds)") from None
    except FileNotFoundError:
        raise InputError(f"{path}: missing (a caliscope session needs it)") from None
    missing = [n for n in names if n not in times]
    if missing:
        raise InputError(f"{path}: no frame times for {', '.join(missing)}")
    return {n: sorted(times[n]) for n in names}


def import_caliscope(src: str | Path, out: str | Path, *, force: bool = False) -> dict:
    """Turn a caliscope recording folder into a cellkit session.

    Parameters
    ----------
    src : path-like
        Holds ``cam_<i>.mp4``, ``timestamps.csv``, ``charuco.toml`` and optionally ``camera_array.toml``.
    out : path-like
        The session folder to write: new or empty, unless ``force``.
    force : bool
        Write into a folder that holds files; each file replaced is kept first in ``OUT/.cellkit/history/``
        (`cellkit.io.history.keep_previous`).

    Returns
    -------
    dict
        ``{"cameras": [...], "board": Board, "frames": {cam: n}, "calibration": Path or None,
        "kept": [Path, ...]}`` (``kept``: the earlier versions of replaced files).

    Notes
    -----
    Writes ``OUT/cam_<i>.mp4`` (copies), ``OUT/timestamps.csv`` (camera, frame, time_ms: each camera's
    frame times sorted, so row k is the video's frame k, as caliscope reads them), ``OUT/cellkit.toml``
    (``[board]`` type charuco, ``[rig]`` cameras in id order, ``[factory.<cam>]`` from camera_array.toml)
    and, with a camera_array.toml, ``OUT/caliscope_calibration.json`` to compare against.

    Raises
    ------
    InputError
        ``src`` missing, a required file missing (named), a video whose frame count differs from its
        timestamps; ``out`` holds files and ``force`` is not given.
    """
    import cv2

    from cellkit.io.calibration_file import write_calibration

    src, out = Path(src), Path(out)
    if not src.is_dir():
        raise InputError(f"{src}: the caliscope session folder does not exist")
    if not force:
        try:
            require_new_folder(out, "an imported caliscope session")
        except InputError as exc:
            raise InputError(f"{exc}, or give --force (each file replaced is kept in {out / HISTORY_DIR})") from None
    videos = sorted((int(m.group(1)), p) for p in src.iterdir() if (m := _VIDEO.fullmatch(p.name)))
    if not videos:
        raise InputError(f"{src}: no cam_<i>.mp4 videos (a caliscope recording has one per camera)")
    names = [f"cam_{i}" for i, _ in videos]
    board = read_caliscope_board(src / "charuco.toml")
    times = _caliscope_times(src / "timestamps.csv", names)
    for name, (_, video) in zip(names, videos):
        capture = cv2.VideoCapture(str(video))
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) if capture.isOpened() else 0
        capture.release()
        if count != len(times[name]):
            raise InputError(f"{video}: {count} frames but {src / 'timestamps.csv'} lists {len(times[name])} "
                             f"frame times for {name}")
    array = src / "camera_array.toml"
    calibration = read_camera_array(array, board) if array.exists() else None
    out.mkdir(parents=True, exist_ok=True)
    names_written = [v.name for _, v in videos] + ["timestamps.csv", "cellkit.toml", CALISCOPE_CALIBRATION]
    kept = [copy for name in names_written if (copy := keep_previous(out / name))]
    for _, video in videos:
        shutil.copyfile(video, out / video.name)
    with replacing(out / "timestamps.csv") as tmp, tmp.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["camera", "frame", "time_ms"])
        for name in names:
            writer.writerows([name, k, repr(1000.0 * t)] for k, t in enumerate(times[name]))
    config: dict = {"board": board_table(board), "rig": {"cameras": names}}
    if calibration is not None:
        config["factory"] = {c.name: {"K": np.asarray(c.K).tolist(), "dist": np.asarray(c.dist).tolist()}
                             for c in calibration.cameras if c.name in names}
    with replacing(out / "cellkit.toml") as tmp:
        tmp.write_text("# imported from the caliscope session " + str(src.resolve()) + "\n" + tomli_w.dumps(config),
                       encoding="utf-8")
    written = None
    if calibration is not None:
        written = write_calibration(calibration, out / CALISCOPE_CALIBRATION)
    return {"cameras": names, "board": board, "frames": {n: len(times[n]) for n in names}, "calibration": written,
            "kept": kept}


def board_table(board: Board) -> dict:
    """The ``[board]`` table of ``cellkit.toml`` for ``board``."""
    if not board.is_charuco:
        return {"type": "checkerboard", "cols": board.cols, "rows": board.rows, "square_mm": board.square_mm}
    return {"type": "charuco", "columns": board.squares[0], "rows": board.squares[1], "square_mm": board.square_mm,
            "marker_mm": board.marker_mm, "dictionary": board.dictionary, "legacy_pattern": board.legacy_pattern,
            "inverted": board.inverted}


def write_camera_array(calibration: Calibration, path: str | Path) -> Path:
    """Write ``calibration`` as a caliscope ``camera_array.toml``.

    Parameters
    ----------
    calibration : Calibration
    path : path-like

    Returns
    -------
    Path

    Notes
    -----
    One ``[cameras.<id>]`` per camera: ``cam_id`` (the trailing digits of the name, else the position),
    ``size``, ``rotation_count = 0``, ``error`` (rms px), ``matrix``, ``distortions`` (5), ``rotation``
    (3 x 3) and ``translation`` (metres), x_cam = R x_world + t, as caliscope reads them.
    """
    path = Path(path)
    for cam in calibration.cameras:
        if cam.model != "radtan":
            # camera_array.toml holds OpenCV's 5 radtan coefficients only: writing k1..k5 of another model
            # there would make caliscope read a different lens.
            raise CalibrationError(f"cannot export camera {cam.name!r} to caliscope: its lens model is {cam.model!r} "
                                   "and caliscope's camera_array.toml holds the 5-coefficient radtan model only; "
                                   "export to opencv or ros, which carry every model")
    cameras = {}
    for position, cam in enumerate(calibration.cameras):
        digits = re.search(r"(\d+)$", cam.name)
        cam_id = int(digits.group(1)) if digits else position
        if str(cam_id) in cameras:
            cam_id = position
        rms = float(cam.rms_px)
        cameras[str(cam_id)] = {
            "cam_id": cam_id, "size": [int(v) for v in cam.image_size], "rotation_count": 0,
            "error": rms if np.isfinite(rms) else 0.0, "matrix": np.asarray(cam.K, dtype=float).tolist(),
            "distortions": np.asarray(cam.dist, dtype=float).ravel()[:5].tolist(), "exposure": 0, "grid_count": int(cam.n_views),
            "ignore": False, "translation": (np.asarray(cam.t, dtype=float).ravel() / 1000.0).tolist(),
            "rotation": np.asarray(cam.R, dtype=float).tolist(),
        }
    with replacing(path) as tmp:
        tmp.write_text(tomli_w.dumps({"cameras": cameras}), encoding="utf-8")
    return path
