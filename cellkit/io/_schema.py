"""Validated fields of cellkit's file formats: finite arrays of a given shape, rotation matrices, intrinsics.

Each reader (`cellkit.io.calibration_file`, its ``hand_eye`` and ``depth`` entries in `cellkit.io.sensors`,
`cellkit.io.importers`) checks its fields with these; the message of the `InputError` names the file and
the field.
"""

from __future__ import annotations

import numpy as np

from cellkit.core.errors import InputError
from cellkit.core.lens import COEFFICIENT_NAMES, DEFAULT_MODEL, LENS_MODELS, n_coefficients

ROTATION_TOLERANCE = 1e-6


def finite_array(value: object, shape: tuple[int, ...], where: str, source: str) -> np.ndarray:
    """``value`` as a float64 array of exactly ``shape`` with only finite numbers, else `InputError`.

    ``where`` names the field (e.g. ``cameras[1] ('cam2').K``) and ``source`` the file.
    """
    wanted = "x".join(str(n) for n in shape)
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{source}: {where} must be a {wanted} array of numbers") from None
    if array.shape != shape:
        raise InputError(f"{source}: {where} must have shape {wanted}, got {_shape_text(value, array)}")
    if not np.all(np.isfinite(array)):
        raise InputError(f"{source}: {where} contains NaN or inf; a calibration needs finite numbers there")
    return array


def rotation_matrix(value: object, where: str, source: str) -> np.ndarray:
    """``value`` as a 3x3 rotation (det 1, R R^T = I within 1e-6), else `InputError` naming the field."""
    R = finite_array(value, (3, 3), where, source)
    det = float(np.linalg.det(R))
    off = float(np.abs(R @ R.T - np.eye(3)).max())
    if abs(det - 1.0) > ROTATION_TOLERANCE or off > ROTATION_TOLERANCE:
        raise InputError(
            f"{source}: {where} is not a rotation matrix (determinant {det:.9g}, "
            f"largest |R R^T - I| entry {off:.3g}; both must be within {ROTATION_TOLERANCE:g})"
        )
    return R


def camera_intrinsics(K: object, dist: object, where: str, source: str,
                      model: str = DEFAULT_MODEL) -> tuple[np.ndarray, np.ndarray]:
    """Validated (K (3, 3), dist (n,)): finite, positive focal lengths, last row of K = (0, 0, 1), and
    as many coefficients as lens ``model`` has (5 for radtan)."""
    K = finite_array(K, (3, 3), f"{where}.K", source)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise InputError(f"{source}: {where}.K must have positive fx, fy and last row (0, 0, 1), got {K.tolist()}")
    if model not in LENS_MODELS:
        raise InputError(f"{source}: {where}.model is {model!r}; expected one of {', '.join(LENS_MODELS)}")
    n = n_coefficients(model)
    try:
        return K, finite_array(dist, (n,), f"{where}.dist", source)
    except InputError as err:
        raise InputError(f"{err} (the {model} lens model has {n}: {', '.join(COEFFICIENT_NAMES[model])})") from None


def _shape_text(value: object, array: np.ndarray) -> str:
    return "x".join(str(n) for n in array.shape) if array.ndim else repr(value)
