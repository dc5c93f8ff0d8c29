"""Calibration error metrics: per-camera RMS, per-pair cross-camera MSE, per-set and per-corner residuals."""

from __future__ import annotations

import cv2
import numpy as np

from cellkit.core.calib.board import Board, usable_corners
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.geometry import invert, rotvec_to_matrix


def residual_norms(residuals: np.ndarray) -> np.ndarray:
    """Per-corner error lengths, shape (C, S, P), px (NaN unseen), from residuals (C, S, P, 2)."""
    return np.linalg.norm(residuals, axis=-1)


def rms(residuals: np.ndarray, axis=None) -> np.ndarray:
    """Root mean square of the per-corner error lengths over ``axis``, ignoring NaN (px).

    Parameters
    ----------
    residuals : ndarray, shape (..., 2)
    axis : int or tuple, optional
        Axes of ``residuals[..., 0]`` to reduce; all when None.
    """
    sq = np.sum(np.square(residuals), axis=-1)
    # nanmean warns on all-NaN slices (a camera that saw nothing): count / sum by hand instead.
    count = np.sum(np.isfinite(sq), axis=axis)
    total = np.nansum(sq, axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.where(count > 0, total / np.maximum(count, 1), np.nan))


def per_camera_rms(residuals: np.ndarray) -> np.ndarray:
    """RMS per camera, shape (C,), px, from residuals (C, S, P, 2)."""
    return rms(residuals, axis=(1, 2))


def per_set_rms(residuals: np.ndarray) -> np.ndarray:
    """RMS per camera and set, shape (C, S), px (NaN where the camera did not see the set)."""
    return rms(residuals, axis=2)


def board_pose_in_camera(corners: np.ndarray, board: Board, camera: CameraModel) -> tuple[np.ndarray, np.ndarray] | None:
    """Board -> camera pose from one view by PnP, or None when it fails or its corners cannot fix a pose
    (fewer than 4, or collinear). corners: (P, 2) px, NaN = unseen (a partial view uses the rest)."""
    seen = np.isfinite(corners).all(axis=-1)
    if not usable_corners(corners, board):
        return None
    ok, rvec, tvec = cv2.solvePnP(board.object_points()[seen], corners[seen].reshape(-1, 1, 2), camera.K, camera.dist,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    return rotvec_to_matrix(rvec.ravel()), tvec.ravel()


def cross_camera_mse(corners_a: np.ndarray, corners_b: np.ndarray, board: Board, cam_a: CameraModel, cam_b: CameraModel) -> float:
    """The seed's cross-camera MSE (Table 5.1), px^2.

    For every set both cameras saw (each with any subset of the corners), the board pose is estimated from camera ``a`` alone (PnP), its
    corners are carried through the rig's extrinsics into camera ``b`` and compared with ``b``'s
    detections: it measures how well the two cameras agree, not how well each fits on its own.

    Parameters
    ----------
    corners_a, corners_b : ndarray, shape (S, P, 2), px, NaN = unseen
    board : Board
    cam_a, cam_b : CameraModel (poses in a common world frame)

    Returns
    -------
    float
        Mean squared distance over the corners ``b`` saw in all shared sets; NaN when they share none.
    """
    shared = usable_corners(corners_a, board) & np.isfinite(corners_b).all(axis=-1).any(axis=-1)
    errors = []
    R_wa, t_wa = invert(cam_a.R, cam_a.t)  # camera a -> world
    for s in np.flatnonzero(shared):
        pose = board_pose_in_camera(corners_a[s], board, cam_a)
        if pose is None:
            continue
        R_ab, t_ab = pose
        world = (board.object_points() @ R_ab.T + t_ab) @ R_wa.T + t_wa
        seen_b = np.isfinite(corners_b[s]).all(axis=1)
        errors.append(np.sum((cam_b.project(world[seen_b]) - corners_b[s][seen_b]) ** 2, axis=1))
    return float(np.mean(np.concatenate(errors))) if errors else float("nan")


def pair_mse_table(corners: np.ndarray, board: Board, cameras: list[CameraModel], pairs: list[tuple[int, int]]) -> dict[tuple[int, int], float]:
    """`cross_camera_mse` for each (a, b) index pair, px^2. corners: (C, S, P, 2)."""
    return {(a, b): cross_camera_mse(corners[a], corners[b], board, cameras[a], cameras[b]) for a, b in pairs}
