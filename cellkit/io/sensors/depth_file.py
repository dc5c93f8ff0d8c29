"""The optional ``depth`` entry of a ``cellkit.calibration/1`` file: one object per RGB-D camera.

Layout::

    depth: [{camera, aligned, image_size [w, h], model, K 3x3, dist [n], R 3x3, t [3] (mm), scale,
             nominal: {R, t}, std: {rotation_deg [3], translation_mm [3], scale}, n_views, views [n_views],
             before: {orthogonal_mm, longitudinal_mm, depth_to_colour_px, n_plane_points, n_limit_points,
                      view_orthogonal_mm [n_views], view_longitudinal_mm [n_views]},
             after: {...}}]

x_depth = R x_colour + t (the depth camera in the frame of the colour camera called ``camera``); measured
depth = scale x true depth. ``before`` holds ATOM's errors under the device's ``nominal`` extrinsics, ``after``
under the fitted ones; ``views`` names the labelled depth frames the per-view RMS lists follow (the lists
and ``views`` are optional: files written before them read as empty). NaN is written as null.
"""

from __future__ import annotations

import numpy as np

from cellkit.core.calib.calibration import CameraModel
from cellkit.core.sensors.depth_fit import DepthErrors, DepthResult
from cellkit.core.errors import InputError
from cellkit.core.lens import DEFAULT_MODEL, LENS_MODELS
from cellkit.io._schema import finite_array, rotation_matrix

_ERROR_KEYS = ("orthogonal_mm", "longitudinal_mm", "depth_to_colour_px")
_VIEW_KEYS = ("view_orthogonal_mm", "view_longitudinal_mm")


def _errors_to_dict(errors: DepthErrors) -> dict:
    return {**{k: float(getattr(errors, k)) for k in _ERROR_KEYS},
            "n_plane_points": int(errors.n_plane_points), "n_limit_points": int(errors.n_limit_points),
            **{k: [float(v) for v in getattr(errors, k)] for k in _VIEW_KEYS}}


def depth_to_list(results: tuple[DepthResult, ...]) -> list[dict]:
    """The JSON list of ``results`` (NaN kept; the writer turns it into null)."""
    return [{
        "camera": r.camera,
        "aligned": bool(r.aligned),
        "image_size": [int(v) for v in r.depth.image_size],
        "model": r.depth.model,
        "K": np.asarray(r.depth.K, float).tolist(),
        "dist": np.asarray(r.depth.dist, float).ravel().tolist(),
        "R": np.asarray(r.depth.R, float).tolist(),
        "t": np.asarray(r.depth.t, float).ravel().tolist(),
        "scale": float(r.scale),
        "nominal": {"R": np.asarray(r.nominal_R, float).tolist(), "t": np.asarray(r.nominal_t, float).ravel().tolist()},
        "std": {"rotation_deg": [float(v) for v in r.rotation_std_deg],
                "translation_mm": [float(v) for v in r.translation_std_mm], "scale": float(r.scale_std)},
        "n_views": int(r.n_views),
        "views": [str(v) for v in r.views],
        "before": _errors_to_dict(r.before),
        "after": _errors_to_dict(r.after),
    } for r in results]


def _number(value: object, where: str, source: str) -> float:
    if value is None:
        return float("nan")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{source}: {where} must be a number or null, got {value!r}")
    return float(value)


def _numbers(value: object, where: str, source: str, n: int | None) -> tuple[float, ...]:
    """A list of numbers or nulls (absent or empty: empty), of length ``n`` when given."""
    if value is None or value == []:
        return ()
    if not isinstance(value, list) or (n is not None and len(value) != n):
        raise InputError(f"{source}: {where} must be a list of {'' if n is None else f'{n} '}numbers or nulls, "
                         f"one per view, got {value!r}")
    return tuple(_number(v, f"{where}[{i}]", source) for i, v in enumerate(value))


def _errors_from(value: object, where: str, source: str, n_views: int | None) -> DepthErrors:
    if not isinstance(value, dict):
        raise InputError(f"{source}: {where} must be an object {{orthogonal_mm, longitudinal_mm, depth_to_colour_px, ...}}")
    numbers = [_number(value.get(k), f"{where}.{k}", source) for k in _ERROR_KEYS]
    counts = [value.get(k, 0) for k in ("n_plane_points", "n_limit_points")]
    if not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in counts):
        raise InputError(f"{source}: {where}.n_plane_points and n_limit_points must be whole numbers >= 0")
    views = [_numbers(value.get(k), f"{where}.{k}", source, n_views) for k in _VIEW_KEYS]
    return DepthErrors(*numbers, *counts, *views)


def depth_from_list(value: object, source: str, names: list[str]) -> tuple[DepthResult, ...]:
    """Validate a ``depth`` list (absent: empty); `InputError` naming ``source`` and the field otherwise."""
    if value is None:
        return ()
    if not isinstance(value, list):
        raise InputError(f"{source}: depth must be a list of objects {{camera, K, dist, R, t, ...}} or absent")
    results = []
    for i, entry in enumerate(value):
        where = f"depth[{i}]"
        if not isinstance(entry, dict):
            raise InputError(f"{source}: {where} must be an object")
        for key in ("camera", "image_size", "K", "dist", "R", "t", "nominal", "before", "after"):
            if key not in entry:
                raise InputError(f"{source}: missing key '{where}.{key}'")
        if entry["camera"] not in names:
            raise InputError(f"{source}: {where}.camera {entry['camera']!r} is not one of the cameras ({', '.join(names)})")
        model = entry.get("model", DEFAULT_MODEL)
        if model not in LENS_MODELS:
            raise InputError(f"{source}: {where}.model must be one of {', '.join(LENS_MODELS)}, got {model!r}")
        size = finite_array(entry["image_size"], (2,), f"{where}.image_size", source)
        dist = np.asarray(entry["dist"], dtype=object)
        dist = finite_array(entry["dist"], (dist.size,), f"{where}.dist", source)
        nominal = entry["nominal"]
        if not isinstance(nominal, dict):
            raise InputError(f"{source}: {where}.nominal must be an object {{R, t}}")
        std = entry.get("std") or {}
        vec = lambda k: tuple(_number(v, f"{where}.std.{k}", source) for v in (std.get(k) or [None] * 3))  # noqa: E731
        n_views = entry.get("n_views", 0)
        if not (isinstance(n_views, int) and not isinstance(n_views, bool) and n_views >= 0):
            raise InputError(f"{source}: {where}.n_views must be a whole number >= 0, got {n_views!r}")
        views = entry.get("views") or []
        if not (isinstance(views, list) and all(isinstance(v, str) for v in views) and len(views) in (0, n_views)):
            raise InputError(f"{source}: {where}.views must be a list of {n_views} frame names (one per view) "
                             f"or absent, got {views!r}")
        per_view = n_views if views else None
        try:
            depth = CameraModel(entry["camera"], (int(size[0]), int(size[1])),
                                finite_array(entry["K"], (3, 3), f"{where}.K", source), dist,
                                rotation_matrix(entry["R"], f"{where}.R", source),
                                finite_array(entry["t"], (3,), f"{where}.t", source), model=model)
        except ValueError as exc:
            raise InputError(f"{source}: {where}: {exc}") from None
        results.append(DepthResult(
            entry["camera"], depth, rotation_matrix(nominal.get("R"), f"{where}.nominal.R", source),
            finite_array(nominal.get("t"), (3,), f"{where}.nominal.t", source),
            _number(entry.get("scale", 1.0), f"{where}.scale", source), bool(entry.get("aligned", False)),
            _errors_from(entry["before"], f"{where}.before", source, per_view),
            _errors_from(entry["after"], f"{where}.after", source, per_view),
            n_views, vec("rotation_deg"), vec("translation_mm"), _number(std.get("scale"), f"{where}.std.scale", source),
            tuple(views)))
    return tuple(results)
