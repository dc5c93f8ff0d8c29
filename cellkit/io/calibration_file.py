"""The ``cellkit.calibration/1`` JSON file: atomic writing, validated reading.

Layout::

    format: "cellkit.calibration/1"
    board: {inner_cols, inner_rows, square_mm} | null (null: imported from a tool that has no board)
    reference: camera name, units: "mm"
    cameras: [{name, image_size [w, h], model (optional), K 3x3, dist [n], R 3x3, t [3], rms_px, n_views,
               std (optional): {fx, fy, cx, cy, dist [n], rotation_deg [3], translation_mm [3], center_mm [3]}}]
    pairs: [{a, b, n_shared, rms_px, mse_px2, enabled}]
    metrics: {rms_px, per_camera_rms_px, method, warnings (optional): [{camera, kind, message}], ...}
    hand_eye (optional): {camera, mode, R, t, std, rms_px, n_views}  (cellkit.io.sensors.hand_eye_file)
    depth (optional): [{camera, aligned, depth intrinsics, R, t, scale, nominal, before, after, ...}]  (cellkit.io.sensors.depth_file)

``std`` holds 1-sigma uncertainties (px, deg about the camera axes, mm); ``null`` entries were held
fixed (or are not determined by the views). Files written before it existed have no ``std``.

``model`` is the lens model (`cellkit.core.lens`): "radtan" (dist k1, k2, p1, p2, k3), "rational"
(k1, k2, p1, p2, k3, k4, k5, k6) or "fisheye" (k1, k2, k3, k4). Files without it are radtan.

x_cam = R @ x_world + t, millimetres. Numbers that are not known (NaN) are written as ``null``; K, dist,
R and t must always be finite.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import Calibration, CameraModel, CameraStd, PairResult
from cellkit.core.errors import BoardError, CalibrationError, InputError
from cellkit.core.lens import DEFAULT_MODEL
from cellkit.io._schema import camera_intrinsics, finite_array, rotation_matrix
from cellkit.io.sensors.depth_file import depth_from_list, depth_to_list
from cellkit.io.sensors.hand_eye_file import hand_eye_from_dict, hand_eye_to_dict
from cellkit.io.writing import emit_json, replacing

FORMAT = "cellkit.calibration/1"
_TOP_LEVEL_KEYS = ("format", "board", "reference", "units", "cameras", "pairs", "metrics")
_CAMERA_KEYS = ("name", "image_size", "K", "dist", "R", "t", "rms_px", "n_views")
_STD_SCALARS = ("fx", "fy", "cx", "cy")
_STD_VECTORS = {"dist": 5, "rotation_deg": 3, "translation_mm": 3, "center_mm": 3}  # dist: the model's count


def write_calibration(calibration: Calibration, path: str | os.PathLike) -> Path:
    """Write a calibration as ``cellkit.calibration/1`` JSON, atomically.

    Parameters
    ----------
    calibration : Calibration
        K, dist, R and t of every camera must be finite and R a rotation; unknown RMS values (NaN) and
        NaN/inf inside ``metrics`` are written as ``null``. Extra ``metrics`` entries may be any nesting
        of dicts, lists, numpy arrays, numbers, strings, booleans and None.
    path : str or path-like
        Destination; missing parent folders are created. An existing file is replaced only once the new
        one is completely written.

    Returns
    -------
    path : Path

    Raises
    ------
    CalibrationError
        The calibration cannot be represented (non-finite K/dist/R/t, R not a rotation, unknown reference,
        a metrics value JSON cannot hold); the previous file, if any, is left as it was.
    """
    path = Path(path)
    document = calibration_to_dict(calibration)
    try:
        calibration_from_dict(document, source="the calibration to write")
    except InputError as err:
        raise CalibrationError(f"cannot write {path}: {err}") from None
    with replacing(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            for chunk in emit_json(document, 0, "calibration"):  # streamed: a bad value fails mid-file
                f.write(chunk)
            f.write("\n")
    return path


def read_calibration(path: str | os.PathLike) -> Calibration:
    """Read and validate a ``cellkit.calibration/1`` JSON file.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    calibration : Calibration
        Arrays are float64; ``null`` RMS values become NaN.

    Raises
    ------
    InputError
        Naming the file and the field: missing or unreadable file, invalid or truncated JSON, wrong or
        missing ``format``, missing keys, wrong shapes, NaN/inf in K/dist/R/t, R not a rotation
        (determinant and orthogonality within 1e-6), a reference or pair naming an unknown camera.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"calibration file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"cannot read calibration file {path}: {err}") from None
    try:
        document = json.loads(text)  # Python's json accepts NaN/Infinity; the field checks refuse them
    except json.JSONDecodeError as err:
        raise InputError(
            f"{path}: not valid JSON ({err.msg} at line {err.lineno}, column {err.colno}); "
            "the file may be truncated or not a calibration file"
        ) from None
    return calibration_from_dict(document, source=str(path))


def calibration_to_dict(calibration: Calibration) -> dict:
    """The JSON document of a calibration (plain Python containers; NaN kept, written later as null)."""
    board = calibration.board
    return {
        "format": FORMAT,
        "board": None
        if board is None
        else {"inner_cols": int(board.cols), "inner_rows": int(board.rows), "square_mm": float(board.square_mm),
              **({"type": "charuco", "marker_mm": float(board.marker_mm), "dictionary": board.dictionary,
                  "legacy_pattern": bool(board.legacy_pattern), "inverted": bool(board.inverted)}
                 if board.is_charuco else {})},
        "reference": calibration.reference,
        "units": "mm",
        "cameras": [_camera_to_dict(cam) for cam in calibration.cameras],
        "pairs": [
            {
                "a": p.a,
                "b": p.b,
                "n_shared": int(p.n_shared),
                "rms_px": float(p.rms_px),
                "mse_px2": float(p.mse_px2),
                "enabled": bool(p.enabled),
            }
            for p in calibration.pairs
        ],
        "metrics": dict(calibration.metrics),
        **({} if calibration.hand_eye is None else {"hand_eye": hand_eye_to_dict(calibration.hand_eye)}),
        **({"depth": depth_to_list(calibration.depth)} if calibration.depth else {}),
    }


def _camera_to_dict(cam: CameraModel) -> dict:
    entry = {
        "name": cam.name,
        "image_size": [int(v) for v in cam.image_size],
        "model": cam.model,
        "K": np.asarray(cam.K, dtype=float).tolist(),
        "dist": np.asarray(cam.dist, dtype=float).ravel().tolist(),
        "R": np.asarray(cam.R, dtype=float).tolist(),
        "t": np.asarray(cam.t, dtype=float).ravel().tolist(),
        "rms_px": float(cam.rms_px),
        "n_views": int(cam.n_views),
    }
    if cam.std is not None:
        entry["std"] = {**{k: float(getattr(cam.std, k)) for k in _STD_SCALARS},
                        **{k: [float(v) for v in getattr(cam.std, k)] for k in _STD_VECTORS}}
    return entry


def calibration_from_dict(document: object, source: str) -> Calibration:
    """Validate a parsed ``cellkit.calibration/1`` document and build the `Calibration`.

    ``source`` (the file name) starts every error message.
    """
    if not isinstance(document, dict):
        raise InputError(f"{source}: expected a JSON object at the top level, got {type(document).__name__}")
    fmt = document.get("format")
    if fmt != FORMAT:
        found = "no 'format' key" if "format" not in document else f"'format' is {fmt!r}"
        raise InputError(f"{source}: not a cellkit calibration file ({found}, expected {FORMAT!r})")
    for key in _TOP_LEVEL_KEYS:
        if key not in document:
            raise InputError(f"{source}: missing key {key!r}")
    if document["units"] != "mm":
        raise InputError(f"{source}: 'units' is {document['units']!r}; only 'mm' is supported")
    board = _board_from(document["board"], source)
    if not isinstance(document["cameras"], list) or not document["cameras"]:
        raise InputError(f"{source}: 'cameras' must be a non-empty list")
    cameras = tuple(_camera_from(entry, f"cameras[{i}]", source) for i, entry in enumerate(document["cameras"]))
    names = [cam.name for cam in cameras]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise InputError(f"{source}: camera names must be unique; repeated: {', '.join(duplicates)}")
    reference = document["reference"]
    if reference not in names:
        raise InputError(f"{source}: 'reference' {reference!r} is not one of the cameras ({', '.join(names)})")
    if not isinstance(document["pairs"], list):
        raise InputError(f"{source}: 'pairs' must be a list")
    pairs = tuple(_pair_from(entry, f"pairs[{i}]", source, names) for i, entry in enumerate(document["pairs"]))
    metrics = document["metrics"]
    if not isinstance(metrics, dict):
        raise InputError(f"{source}: 'metrics' must be an object")
    metrics = dict(metrics)
    if "rms_px" in metrics:
        metrics["rms_px"] = _optional_float(metrics["rms_px"], "metrics.rms_px", source)
    if isinstance(metrics.get("per_camera_rms_px"), dict):
        metrics["per_camera_rms_px"] = {
            k: _optional_float(v, f"metrics.per_camera_rms_px.{k}", source)
            for k, v in metrics["per_camera_rms_px"].items()
        }
    if "warnings" in metrics:
        metrics["warnings"] = _warnings_from(metrics["warnings"], source, names)
    hand_eye = document.get("hand_eye")
    hand_eye = None if hand_eye is None else hand_eye_from_dict(hand_eye, source, names)
    return Calibration(board=board, reference=reference, cameras=cameras, pairs=pairs, metrics=metrics,
                       hand_eye=hand_eye, depth=depth_from_list(document.get("depth"), source, names))


def _board_from(value: object, source: str) -> Board | None:
    if value is None:
        return None
    if not isinstance(value, dict):
        raise InputError(f"{source}: 'board' must be an object {{inner_cols, inner_rows, square_mm}} or null")
    for key in ("inner_cols", "inner_rows", "square_mm"):
        if key not in value:
            raise InputError(f"{source}: missing key 'board.{key}'")
    cols, rows = value["inner_cols"], value["inner_rows"]
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in (cols, rows)):
        raise InputError(f"{source}: board.inner_cols and board.inner_rows must be integers")
    try:
        if value.get("type", "checkerboard") == "charuco":  # ChArUco: the same inner corners plus the markers
            return Board(cols, rows, float(value["square_mm"]), "charuco", float(value["marker_mm"]),
                         str(value["dictionary"]), bool(value.get("legacy_pattern", False)),
                         bool(value.get("inverted", False)))
        return Board(cols, rows, float(value["square_mm"]))
    except KeyError as err:
        raise InputError(f"{source}: missing key 'board.{err.args[0]}' of a ChArUco board") from None
    except (BoardError, TypeError, ValueError) as err:
        raise InputError(f"{source}: invalid 'board': {err}") from None


def _camera_from(entry: object, where: str, source: str) -> CameraModel:
    if not isinstance(entry, dict):
        raise InputError(f"{source}: {where} must be an object")
    for key in _CAMERA_KEYS:
        if key not in entry:
            raise InputError(f"{source}: missing key '{where}.{key}'")
    name = entry["name"]
    if not isinstance(name, str) or not name:
        raise InputError(f"{source}: {where}.name must be a non-empty string")
    where = f"{where} ({name!r})"
    size = entry["image_size"]
    if not (isinstance(size, list) and len(size) == 2 and all(_is_positive_int(v) for v in size)):
        raise InputError(f"{source}: {where}.image_size must be [width, height] in whole pixels, got {size!r}")
    model = entry.get("model", DEFAULT_MODEL)  # files from before lens models are radtan
    if not isinstance(model, str):
        raise InputError(f"{source}: {where}.model must be a string, got {model!r}")
    K, dist = camera_intrinsics(entry["K"], entry["dist"], where, source, model)
    R = rotation_matrix(entry["R"], f"{where}.R", source)
    t = finite_array(entry["t"], (3,), f"{where}.t", source)
    n_views = entry["n_views"]
    if not (isinstance(n_views, int) and not isinstance(n_views, bool) and n_views >= 0):
        raise InputError(f"{source}: {where}.n_views must be a whole number >= 0, got {n_views!r}")
    rms = _optional_float(entry["rms_px"], f"{where}.rms_px", source)
    std = _std_from(entry["std"], f"{where}.std", source, len(dist)) if entry.get("std") is not None else None
    return CameraModel(name, (int(size[0]), int(size[1])), K, dist, R, t, rms, n_views, std, model)


def _std_from(value: object, where: str, source: str, n_dist: int = 5) -> CameraStd:
    """A camera's ``std`` object: numbers >= 0 or null (-> NaN), vectors of the documented lengths
    (``dist``: one per coefficient of the camera's model, ``n_dist``)."""
    if not isinstance(value, dict):
        raise InputError(f"{source}: {where} must be an object {{{', '.join(_STD_SCALARS + tuple(_STD_VECTORS))}}}")
    for key in _STD_SCALARS + tuple(_STD_VECTORS):
        if key not in value:
            raise InputError(f"{source}: missing key '{where}.{key}'")

    def number(v, at):
        x = _optional_float(v, at, source)
        if x < 0:
            raise InputError(f"{source}: {at} is a standard deviation and cannot be negative, got {x!r}")
        return x

    vectors = {}
    for key, n in {**_STD_VECTORS, "dist": n_dist}.items():
        v = value[key]
        if not isinstance(v, list) or len(v) != n:
            raise InputError(f"{source}: {where}.{key} must be a list of {n} numbers or nulls, got {v!r}")
        vectors[key] = tuple(number(x, f"{where}.{key}[{i}]") for i, x in enumerate(v))
    return CameraStd(*(number(value[k], f"{where}.{k}") for k in _STD_SCALARS), **vectors)


def _warnings_from(value: object, source: str, names: list[str]) -> list[dict]:
    """``metrics.warnings``: a list of {camera: a camera name or null, kind: str, message: str}."""
    if not isinstance(value, list):
        raise InputError(f"{source}: metrics.warnings must be a list, got {type(value).__name__}")
    for i, w in enumerate(value):
        where = f"metrics.warnings[{i}]"
        if not (isinstance(w, dict) and isinstance(w.get("message"), str) and isinstance(w.get("kind"), str)):
            raise InputError(f"{source}: {where} must be an object with text 'kind' and 'message'")
        if w.get("camera") is not None and w["camera"] not in names:
            raise InputError(f"{source}: {where}.camera {w['camera']!r} is not one of the cameras ({', '.join(names)})")
    return [dict(w) for w in value]


def _pair_from(entry: object, where: str, source: str, names: list[str]) -> PairResult:
    if not isinstance(entry, dict):
        raise InputError(f"{source}: {where} must be an object")
    for key in ("a", "b", "n_shared"):
        if key not in entry:
            raise InputError(f"{source}: missing key '{where}.{key}'")
    for key in ("a", "b"):
        if entry[key] not in names:
            raise InputError(f"{source}: {where}.{key} {entry[key]!r} is not one of the cameras ({', '.join(names)})")
    n_shared = entry["n_shared"]
    if not (isinstance(n_shared, int) and not isinstance(n_shared, bool) and n_shared >= 0):
        raise InputError(f"{source}: {where}.n_shared must be a whole number >= 0, got {n_shared!r}")
    enabled = entry.get("enabled", True)
    if not isinstance(enabled, bool):
        raise InputError(f"{source}: {where}.enabled must be true or false, got {enabled!r}")
    return PairResult(
        entry["a"],
        entry["b"],
        n_shared,
        _optional_float(entry.get("rms_px"), f"{where}.rms_px", source),
        _optional_float(entry.get("mse_px2"), f"{where}.mse_px2", source),
        enabled,
    )


def _optional_float(value: object, where: str, source: str) -> float:
    """A number or null (-> NaN)."""
    if value is None:
        return float("nan")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{source}: {where} must be a number or null, got {value!r}")
    return float(value)


def _is_positive_int(value: object) -> bool:
    if isinstance(value, bool):
        return False
    return (isinstance(value, int) and value > 0) or (isinstance(value, float) and value.is_integer() and value > 0)
