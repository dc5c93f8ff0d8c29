"""Multi-view triangulation (weighted DLT) and the known-distance check."""

from __future__ import annotations

import cv2
import numpy as np


def undistort_pixels(points: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Remove lens distortion: distorted pixels -> ideal pinhole pixels of the same K.

    Parameters
    ----------
    points : ndarray, shape (N, 2), px (NaN allowed, kept NaN)
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (5,)

    Returns
    -------
    ndarray, shape (N, 2), px
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    out = np.full_like(points, np.nan)
    ok = np.isfinite(points).all(axis=1)
    if ok.any():
        und = cv2.undistortPoints(
            points[ok].reshape(-1, 1, 2), K, dist, None, None, K,
            (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10),
        )
        out[ok] = und.reshape(-1, 2)
    return out


def triangulate_weighted(projections: np.ndarray, points: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Confidence-weighted linear (DLT) triangulation over any number of views.

    Each view contributes the two rows w (u P3 - P1) and w (v P3 - P2) (seed eq. 4.9, Pose2Sim's
    weighting); the point is the right singular vector of the stacked system. The rows are not
    normalised: on Pose2Sim's balancing trial normalised rows raise the reprojection error from
    13.6 to 19.4 px (the row norm grows with depth, so plain rows favour the nearer, sharper views).

    Parameters
    ----------
    projections : ndarray, shape (V, 3, 4)
        K [R | t] per view (undistorted pixels).
    points : ndarray, shape (V, N, 2)
        Undistorted pixels; NaN where the view does not see the point.
    weights : ndarray, shape (V, N), optional
        Confidence per observation (default 1); 0 drops the observation.

    Returns
    -------
    ndarray, shape (N, 3)
        World points; NaN where fewer than two views with positive weight see the point.
    """
    P = np.asarray(projections, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64)
    V, N = pts.shape[:2]
    w = np.ones((V, N)) if weights is None else np.asarray(weights, dtype=np.float64).copy()
    valid = np.isfinite(pts).all(axis=-1) & np.isfinite(w) & (w > 0)
    w = np.where(valid, w, 0.0)
    uv = np.where(valid[..., None], pts, 0.0)
    # rows (V, N, 2, 4): u * P[2] - P[0], v * P[2] - P[1]
    rows = (uv[..., :, None] * P[:, None, 2:3, :] - P[:, None, 0:2, :]) * w[..., None, None]
    A = rows.transpose(1, 0, 2, 3).reshape(N, 2 * V, 4)
    _, _, vt = np.linalg.svd(A)
    X = vt[:, -1, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = X[:, :3] / X[:, 3:4]
    out[valid.sum(axis=0) < 2] = np.nan
    return out


def triangulate_cameras(cameras, points: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Triangulate distorted pixel observations from calibrated cameras.

    Parameters
    ----------
    cameras : sequence of CameraModel, length V
    points : ndarray, shape (V, N, 2), distorted px, NaN = unseen
    weights : ndarray, shape (V, N), optional

    Returns
    -------
    ndarray, shape (N, 3), mm in the calibration's world frame
    """
    points = np.asarray(points, dtype=np.float64)
    und = np.stack([undistort_pixels(points[v], cam.K, cam.dist) for v, cam in enumerate(cameras)])
    P = np.stack([cam.projection_matrix for cam in cameras])
    return triangulate_weighted(P, und, weights)


def distance_error(point_a: np.ndarray, point_b: np.ndarray, known_mm: float) -> tuple[float, float]:
    """Measured distance between two triangulated points and its error against a known length (mm)."""
    measured = float(np.linalg.norm(np.asarray(point_a) - np.asarray(point_b)))
    return measured, measured - known_mm
