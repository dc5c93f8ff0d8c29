"""Multi-view triangulation (weighted DLT, with per-point view rejection) and the known-distance check."""

from __future__ import annotations

import numpy as np

from cellkit.core.lens import undistort

REJECT_THRESHOLD_PX = 15.0
"""Default threshold of `triangulate_rejecting`: largest mean reprojection error (px) of a point's views.

Pose2Sim's default ``reproj_error_threshold_triangulation``."""


def undistort_pixels(points: np.ndarray, K: np.ndarray, dist: np.ndarray, model: str = "radtan") -> np.ndarray:
    """Remove lens distortion: distorted pixels -> ideal pinhole pixels of the same K.

    The inverse is checked (`cellkit.core.lens.undistort`): a pixel that no ray in front of the fold of
    the lens polynomial reaches comes back NaN rather than at a folded-back, wrong place.

    Parameters
    ----------
    points : ndarray, shape (N, 2), px (NaN allowed, kept NaN)
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (n_coefficients,)
        Of ``model``.
    model : {"radtan", "rational", "fisheye"}

    Returns
    -------
    ndarray, shape (N, 2), px
        NaN where the lens model cannot be inverted.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    K = np.asarray(K, dtype=np.float64)
    yd = (points[:, 1] - K[1, 2]) / K[1, 1]
    xd = (points[:, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    xy = undistort(np.stack([xd, yd], axis=1), dist, model)
    return np.stack([K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2], K[1, 1] * xy[:, 1] + K[1, 2]], axis=1)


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


def reprojection_errors_px(projections: np.ndarray, points: np.ndarray, world: np.ndarray) -> np.ndarray:
    """Pixel distance between each view's observation and the projection of the world point.

    Parameters
    ----------
    projections : ndarray, shape (V, 3, 4)
        K [R | t] per view (undistorted pixels).
    points : ndarray, shape (V, N, 2)
        Undistorted pixels; NaN where the view does not see the point.
    world : ndarray, shape (N, 3)
        World points (NaN allowed).

    Returns
    -------
    ndarray, shape (V, N), px
        NaN where the view has no observation or the point is NaN; inf where the point lies on or
        behind the camera (no projection).
    """
    P = np.asarray(projections, dtype=np.float64)
    X = np.asarray(world, dtype=np.float64)
    Xh = np.concatenate([X, np.ones((len(X), 1))], axis=1)
    proj = np.einsum("vij,nj->vni", P, Xh)                      # (V, N, 3)
    depth = proj[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.linalg.norm(proj[..., :2] / depth[..., None] - np.asarray(points, dtype=np.float64), axis=-1)
    return np.where(depth > 0, err, np.where(np.isnan(err) | np.isnan(depth), np.nan, np.inf))


def _mean_error(projections: np.ndarray, points: np.ndarray, world: np.ndarray, used: np.ndarray) -> np.ndarray:
    """Mean reprojection error (px) over the used views of each point, (N,); NaN where none is used."""
    err = np.where(used, reprojection_errors_px(projections, points, world), np.nan)
    n = used.sum(axis=0)
    with np.errstate(invalid="ignore"):
        return np.where(n > 0, np.nansum(err, axis=0) / np.maximum(n, 1), np.nan)


def triangulate_rejecting(projections: np.ndarray, points: np.ndarray, weights: np.ndarray | None = None,
                          threshold_px: float | None = REJECT_THRESHOLD_PX, min_views: int = 2,
                          drop_unresolved: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Weighted DLT that leaves out, per point, the views that disagree with the others (Pose2Sim's rule).

    After a `triangulate_weighted`, while the mean reprojection error over a point's views is over
    ``threshold_px`` and more than ``min_views`` views remain, the view whose removal lowers that mean
    the most is dropped and the point is triangulated again. Pose2Sim tries every subset with one view
    fewer, then two fewer, ...; this backward elimination is the same search for the first dropped view
    and needs at most V triangulations per round instead of C(V, k). Dropping the view with the largest
    residual is not the same: one wrong view pulls the point towards itself, so a good view often shows
    the largest residual (on Pose2Sim's balancing trial that rule lands 17.6 mm from Pose2Sim's own
    triangulation, this one 2.1 mm). Errors are measured in the undistorted pixels the DLT works in.
    Vectorised over points: each round re-solves only the points still over the threshold.

    Parameters
    ----------
    projections : ndarray, shape (V, 3, 4)
        K [R | t] per view (undistorted pixels).
    points : ndarray, shape (V, N, 2)
        Undistorted pixels; NaN where the view does not see the point.
    weights : ndarray, shape (V, N), optional
        Confidence per observation (default 1); 0 drops the observation.
    threshold_px : float or None
        Largest mean reprojection error of a point's views, px (default `REJECT_THRESHOLD_PX`, 15 px,
        Pose2Sim's default ``reproj_error_threshold_triangulation``). None or 0 = no rejection: the
        result is exactly `triangulate_weighted`'s.
    min_views : int
        Never drop below this many views (at least 2).
    drop_unresolved : bool
        A point whose remaining views still disagree by more than ``threshold_px`` is returned as NaN
        (as Pose2Sim does, before it interpolates the gap) instead of at the wrong place: two views that
        miss each other by tens of px usually place a joint metres off. Its ``used`` column is all False.

    Returns
    -------
    world : ndarray, shape (N, 3)
        World points; NaN where fewer than two views with positive weight see the point (or unresolved).
    used : ndarray, shape (V, N) bool
        The views each point was finally triangulated from.
    """
    P = np.asarray(projections, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64)
    V, N = pts.shape[:2]
    w = np.ones((V, N)) if weights is None else np.asarray(weights, dtype=np.float64)
    used = np.isfinite(pts).all(axis=-1) & np.isfinite(w) & (w > 0)
    w = np.where(used, w, 0.0)
    X = triangulate_weighted(P, pts, w)
    if not threshold_px or threshold_px <= 0:
        return X, used
    min_views = max(int(min_views), 2)
    score = _mean_error(P, pts, X, used)
    todo = np.flatnonzero((score > threshold_px) & (used.sum(axis=0) > min_views))
    while len(todo):
        best = np.full(len(todo), np.inf)
        best_view = np.full(len(todo), -1)
        best_X = np.full((len(todo), 3), np.nan)
        for v in range(V):
            has = np.flatnonzero(used[v, todo])
            if not len(has):
                continue
            idx = todo[has]
            wv = w[:, idx].copy()
            wv[v] = 0.0
            Xv = triangulate_weighted(P, pts[:, idx], wv)
            sv = np.nan_to_num(_mean_error(P, pts[:, idx], Xv, wv > 0), nan=np.inf)
            better = sv < best[has]
            best[has[better]], best_view[has[better]], best_X[has[better]] = sv[better], v, Xv[better]
        improved = best < score[todo]
        todo, view = todo[improved], best_view[improved]
        used[view, todo] = False
        w[view, todo] = 0.0
        X[todo], score[todo] = best_X[improved], best[improved]
        todo = todo[(score[todo] > threshold_px) & (used[:, todo].sum(axis=0) > min_views)]
    if drop_unresolved:
        unresolved = score > threshold_px
        X[unresolved] = np.nan
        used[:, unresolved] = False
    return X, used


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
    und = np.stack([undistort_pixels(points[v], cam.K, cam.dist, cam.model) for v, cam in enumerate(cameras)])
    P = np.stack([cam.projection_matrix for cam in cameras])
    return triangulate_weighted(P, und, weights)


def distance_error(point_a: np.ndarray, point_b: np.ndarray, known_mm: float) -> tuple[float, float]:
    """Measured distance between two triangulated points and its error against a known length (mm)."""
    measured = float(np.linalg.norm(np.asarray(point_a) - np.asarray(point_b)))
    return measured, measured - known_mm
