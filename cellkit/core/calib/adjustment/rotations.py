"""Derivatives of rotation vectors: the cross-product matrix and the left Jacobian of SO(3).

``d(R(r) v)/dr = -[R(r) v]_x J_l(r)``: the projection (`cellkit.core.calib.adjustment.jacobian`), the point
sensors' residuals (`cellkit.core.calib.adjustment.sensor_residuals`) and the pose covariances
(`cellkit.core.calib.adjustment.uncertainty`) differentiate their rotations with these.
"""

from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices [v]_x, shape (..., 3, 3), of vectors (..., 3)."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    return np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(v.shape[:-1] + (3, 3))


def left_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3), shape (..., 3, 3), for rotation vectors (..., 3) in radians."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    theta2 = np.sum(rotvec * rotvec, axis=-1)[..., None, None]
    theta = np.sqrt(theta2)
    small = theta2 < 1e-12
    safe = np.where(small, 1.0, theta)
    # Series expansions near zero avoid 0/0: (1 - cos)/t^2 -> 1/2, (t - sin)/t^3 -> 1/6.
    a = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    b = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (safe - np.sin(safe)) / (safe * safe * safe))
    S = skew(rotvec)
    return np.eye(3) + a * S + b * (S @ S)
