"""Pure numpy behind `SkeletonView3D`: an orbiting orthographic view of the rig and a skeleton (mm, world frame)."""

from __future__ import annotations

import numpy as np

from cellkit.widgets._rig_geometry import view_axes


def horizontal_axes(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit axes (3,) spanning the plane normal to ``up``; the first is the world axis most normal to it."""
    up = np.asarray(up, dtype=float) / np.linalg.norm(up)
    helper = np.eye(3)[np.argmin(np.abs(up))]
    a = helper - np.dot(helper, up) * up
    a /= np.linalg.norm(a)
    return a, np.cross(up, a)


def orbit_axes(up: np.ndarray, azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Screen axes (3, 3) (columns: right, up, toward the eye) of a view from ``azimuth_deg`` around ``up``
    and ``elevation_deg`` above the horizontal plane (90 = straight down from above)."""
    up = np.asarray(up, dtype=float) / np.linalg.norm(up)
    a, b = horizontal_axes(up)
    az, el = np.radians(azimuth_deg), np.radians(np.clip(elevation_deg, -89.0, 89.0))
    toward_eye = np.cos(el) * (np.cos(az) * a + np.sin(az) * b) + np.sin(el) * up
    return view_axes(up, toward_eye)


def project(points: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Screen coordinates (..., 2), mm, of world points (..., 3) in the view ``axes`` (orthographic)."""
    return np.asarray(points, dtype=float) @ axes[:, :2]


def floor_square(points: np.ndarray, up: np.ndarray, margin_mm: float = 300.0) -> np.ndarray:
    """Corners (4, 3), mm, of a square normal to ``up`` under the finite ``points``, at the lowest one's height."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    up = np.asarray(up, dtype=float) / np.linalg.norm(up)
    a, b = horizontal_axes(up)
    u, v, h = p @ a, p @ b, (p @ up).min()
    cu, cv = (u.min() + u.max()) / 2, (v.min() + v.max()) / 2
    half = max(np.ptp(u), np.ptp(v)) / 2 + margin_mm
    corners = [(cu - half, cv - half), (cu + half, cv - half), (cu + half, cv + half), (cu - half, cv + half)]
    return np.array([x * a + y * b + h * up for x, y in corners])
