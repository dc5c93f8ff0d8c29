"""Board poses by PnP for any lens model: of one view, and of every set of a rig (the refinement's start)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from cellkit.core.calib.board import Board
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


def initial_board_poses(
    corners: np.ndarray, board: Board, K: np.ndarray, dist, R: np.ndarray, t: np.ndarray,
    models: Sequence[str] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Board -> world pose per set from the camera that sees the board largest.

    Parameters
    ----------
    corners : ndarray, shape (C, S, P, 2), pixels, NaN = unseen
    board : Board
    K, dist : ndarray, shapes (C, 3, 3), (C, n) (or a sequence of C coefficient vectors)
    R, t : ndarray, shapes (C, 3, 3), (C, 3), mm
        World -> camera poses.
    models : sequence of str, optional
        Lens model per camera (all radtan by default).

    Returns
    -------
    board_R, board_t : ndarray, shapes (S, 3, 3), (S, 3), mm
        NaN for sets where no camera saw at least 4 corners.
    """
    corners = np.asarray(corners, dtype=np.float64)
    n_cam, n_sets = corners.shape[:2]
    obj = board.object_points()
    seen = np.isfinite(corners).all(axis=-1)
    # Board size in the image: the spread of its seen corners (robust to partial views).
    lo = np.where(seen[..., None], corners, np.inf).min(axis=2)
    hi = np.where(seen[..., None], corners, -np.inf).max(axis=2)
    spread = np.where(seen.sum(axis=2) >= 4, np.sum(hi - lo, axis=-1), -1.0)
    board_R = np.full((n_sets, 3, 3), np.nan)
    board_t = np.full((n_sets, 3), np.nan)
    for s in np.flatnonzero(spread.max(axis=0) > 0):
        c = int(np.argmax(spread[:, s]))
        m = seen[c, s]
        pose = solve_board_pose(obj[m], corners[c, s, m], K[c], dist[c], models[c] if models else DEFAULT_MODEL)
        if pose is None:
            continue
        rvec, tvec = pose
        R_bc = cv2.Rodrigues(rvec)[0]
        # board -> world = (world -> camera)^-1 o (board -> camera)
        board_R[s] = R[c].T @ R_bc
        board_t[s] = R[c].T @ (tvec.ravel() - t[c])
    return board_R, board_t
