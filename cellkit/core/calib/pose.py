"""Board pose from one view (PnP) for any lens model."""

from __future__ import annotations

import cv2
import numpy as np

from cellkit.core.lens import DEFAULT_MODEL
from cellkit.core.triangulate import undistort_pixels


def solve_board_pose(object_points: np.ndarray, pixels: np.ndarray, K: np.ndarray, dist: np.ndarray,
                     model: str = DEFAULT_MODEL) -> tuple[np.ndarray, np.ndarray] | None:
    """Board -> camera pose by IPPE then Levenberg-Marquardt (OpenCV), for one view.

    OpenCV's PnP takes radtan and rational coefficients directly; for the fisheye model the corners
    are first undistorted to the ideal pinhole image of the same K (`undistort_pixels`), where the
    pose is the same.

    Parameters
    ----------
    object_points : ndarray, shape (P, 3), mm
    pixels : ndarray, shape (P, 2), px (all finite)
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (n,)
        Coefficients of ``model``.
    model : {"radtan", "rational", "fisheye"}

    Returns
    -------
    (rvec (3, 1), tvec (3, 1)) or None
        None when fewer than 4 corners remain (or PnP fails).
    """
    obj = np.asarray(object_points, dtype=np.float64)
    px = np.asarray(pixels, dtype=np.float64)
    coefficients = np.asarray(dist, dtype=np.float64)
    if model == "fisheye":
        px = undistort_pixels(px, K, dist, model)
        keep = np.isfinite(px).all(axis=1)
        obj, px, coefficients = obj[keep], px[keep], None
    if len(px) < 4:
        return None
    ok, rvec, tvec = cv2.solvePnP(obj, px, K, coefficients, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    return cv2.solvePnPRefineLM(obj, px, K, coefficients, rvec, tvec)
