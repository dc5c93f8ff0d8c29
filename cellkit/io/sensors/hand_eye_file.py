"""The optional ``hand_eye`` entry of a ``cellkit.calibration/1`` file.

Layout::

    hand_eye: {camera, mode: "eye-in-hand" | "eye-to-hand", R 3x3, t [3] (mm),
               std: {rotation_deg [3], translation_mm [3]}, rms_px, n_views,
               base_in_world: {R 3x3, t [3] (mm),           (optional)
                               std: {rotation_deg [3], translation_mm [3]}},  (optional)
               flange_poses: {R [n] 3x3, t [n] [3] (mm)}}   (optional)

eye-in-hand: x_flange = R x_cam + t (camera on the flange); eye-to-hand: x_base = R x_cam + t (camera
fixed, board on the flange). ``std`` holds 1-sigma values (degrees about the camera axes, mm); null = unknown.
``base_in_world`` (eye-in-hand, when the rig's cameras saw the board too): x_world = R x_base + t; its
``std``: 1 sigma about the world's axes (degrees) and of ``t`` (mm).
``flange_poses``: the robot's reported flange -> base poses of the fit's captures, x_base = R_i x_flange + t_i.
"""

from __future__ import annotations

import numpy as np

from cellkit.core.calib.calibration import HandEye
from cellkit.core.sensors.handeye import MODES
from cellkit.core.errors import InputError
from cellkit.io._schema import finite_array, rotation_matrix


def hand_eye_to_dict(hand_eye: HandEye) -> dict:
    """The JSON object of ``hand_eye`` (NaN kept; the writer turns it into null)."""
    return {
        "camera": hand_eye.camera,
        "mode": hand_eye.mode,
        "R": np.asarray(hand_eye.R, dtype=float).tolist(),
        "t": np.asarray(hand_eye.t, dtype=float).ravel().tolist(),
        "std": _std_dict(hand_eye.rotation_std_deg, hand_eye.translation_std_mm),
        "rms_px": float(hand_eye.rms_px),
        "n_views": int(hand_eye.n_views),
    } | ({} if hand_eye.base_in_world is None else {"base_in_world": {
        "R": np.asarray(hand_eye.base_in_world[0], dtype=float).tolist(),
        "t": np.asarray(hand_eye.base_in_world[1], dtype=float).ravel().tolist()} | (
            {} if hand_eye.base_in_world_std is None else {"std": _std_dict(*hand_eye.base_in_world_std)})}) | (
        {} if hand_eye.flange_poses is None else {"flange_poses": {
            "R": np.asarray(hand_eye.flange_poses[0], dtype=float).tolist(),
            "t": np.asarray(hand_eye.flange_poses[1], dtype=float).tolist()}})


def _std_dict(rotation_deg, translation_mm) -> dict:
    return {"rotation_deg": [float(v) for v in rotation_deg], "translation_mm": [float(v) for v in translation_mm]}


def hand_eye_from_dict(value: object, source: str, names: list[str]) -> HandEye:
    """Validate a ``hand_eye`` object; `InputError` naming ``source`` and the field otherwise."""
    if not isinstance(value, dict):
        raise InputError(f"{source}: hand_eye must be an object {{camera, mode, R, t, ...}} or absent")
    for key in ("camera", "mode", "R", "t"):
        if key not in value:
            raise InputError(f"{source}: missing key 'hand_eye.{key}'")
    if value["camera"] not in names:
        raise InputError(f"{source}: hand_eye.camera {value['camera']!r} is not one of the cameras ({', '.join(names)})")
    if value["mode"] not in MODES:
        raise InputError(f"{source}: hand_eye.mode must be one of {', '.join(MODES)}, got {value['mode']!r}")
    std = _std_from_dict(value.get("std"), "hand_eye.std", source)

    rms = value.get("rms_px")
    n_views = value.get("n_views", 0)
    if not (isinstance(n_views, int) and not isinstance(n_views, bool) and n_views >= 0):
        raise InputError(f"{source}: hand_eye.n_views must be a whole number >= 0, got {n_views!r}")
    base = value.get("base_in_world")
    if base is not None:
        if not (isinstance(base, dict) and "R" in base and "t" in base):
            raise InputError(f"{source}: hand_eye.base_in_world must be an object {{R, t}} or absent")
        base_std = None if base.get("std") is None else _std_from_dict(base["std"], "hand_eye.base_in_world.std",
                                                                        source)
        base = (rotation_matrix(base["R"], "hand_eye.base_in_world.R", source),
                finite_array(base["t"], (3,), "hand_eye.base_in_world.t", source))
    else:
        base_std = None
    return HandEye(value["camera"], value["mode"], rotation_matrix(value["R"], "hand_eye.R", source),
                   finite_array(value["t"], (3,), "hand_eye.t", source), *std,
                   float("nan") if rms is None else float(rms), n_views, base,
                   _flange_poses(value.get("flange_poses"), source), base_std)


def _std_from_dict(std: object, key: str, source: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(rotation_deg, translation_mm) of a ``{rotation_deg, translation_mm}`` object (NaN: null or absent)."""
    std = std or {}
    if not isinstance(std, dict):
        raise InputError(f"{source}: {key} must be an object {{rotation_deg, translation_mm}}")

    def vector(name):
        v = std.get(name)
        if v is None:
            return (float("nan"),) * 3
        if not (isinstance(v, list) and len(v) == 3 and all(x is None or isinstance(x, (int, float)) for x in v)):
            raise InputError(f"{source}: {key}.{name} must be a list of 3 numbers or nulls, got {v!r}")
        return tuple(float("nan") if x is None else float(x) for x in v)

    return vector("rotation_deg"), vector("translation_mm")


def _flange_poses(value: object, source: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``hand_eye.flange_poses`` as (R (n, 3, 3), t (n, 3)), None when absent; `InputError` otherwise."""
    if value is None:
        return None
    if not (isinstance(value, dict) and isinstance(value.get("R"), list) and isinstance(value.get("t"), list)
            and len(value["R"]) == len(value["t"])):
        raise InputError(f"{source}: hand_eye.flange_poses must be an object {{R: [n 3x3], t: [n [3]]}} with "
                         "as many rotations as translations, or absent")
    R = [rotation_matrix(r, f"hand_eye.flange_poses.R[{i}]", source) for i, r in enumerate(value["R"])]
    t = [finite_array(v, (3,), f"hand_eye.flange_poses.t[{i}]", source) for i, v in enumerate(value["t"])]
    return np.array(R).reshape(-1, 3, 3), np.array(t).reshape(-1, 3)
