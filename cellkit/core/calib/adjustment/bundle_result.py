"""What `cellkit.core.calib.adjustment.bundle.bundle_adjust` returns, and its assembly from the solver's blocks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellkit.core.calib.adjustment.jacobian import intrinsics_matrices
from cellkit.core.geometry import rotvec_to_matrix


@dataclass(frozen=True)
class BundleResult:
    """Refined rig from `bundle_adjust`.

    Attributes
    ----------
    K : ndarray, shape (C, 3, 3)
    dist : ndarray, shape (C, n), or tuple of C vectors
        Each camera's coefficients of its lens model (``models``; radtan: k1, k2, p1, p2, k3): an
        array when all cameras share one model, a tuple of vectors when their lengths differ.
    R, t : ndarray, shapes (C, 3, 3) and (C, 3), mm
        World -> camera; the world is the reference camera's frame (R = I, t = 0 there).
    board_R, board_t : ndarray, shapes (S, 3, 3) and (S, 3), mm
        Board -> world pose per set; NaN for sets no camera saw.
    residuals : ndarray, shape (C, S, P, 2), pixels
        Projection minus detection for every observation (outliers included); NaN where unseen.
    outliers : ndarray of bool, shape (C, S, P)
        Observations left out of the final least-squares pass.
    closeup_residuals : dict of int -> ndarray (V, P, 2)
        The same for the close-up views of each camera.
    rms_px : ndarray, shape (C,)
        Per-camera RMS of the residual length over its inlier observations (sets and close-ups).
    overall_rms_px : float
        The same over every inlier observation.
    n_iterations : int
        Trust-region iterations over both passes.
    cost : float
        Final least-squares cost, 0.5 * sum of squared inlier residuals, px^2.
    success : bool
        Both passes converged (`solve_levenberg_marquardt`); False when either hit the iteration cap
        or its damping blew up away from a minimum.
    message : str
        What each pass ended on.
    robust_converged, final_converged : bool
        The same per pass: the final pass makes the estimate, the robust one only picks the outliers.
    std : tuple of CameraStd
        Per-camera standard deviations from the final pass's covariance (reference pose fixed).
    sigma_px : float
        Residual standard deviation per coordinate at unit weight, px (scales the covariance).
    models : tuple of str
        Lens model of each camera.
    sensors : tuple of SensorFit
        One per point sensor given (`cellkit.core.calib.adjustment.board_points.SensorFit`), in their order.
    noise_px : ndarray, shape (C, 2)
        Noise per image coordinate of each camera's synchronised views (column 0) and close-ups
        (column 1), px, from the robust pass's residuals: what the outlier gate and the final
        pass's weights use (the pooled level where a group has fewer than `cellkit.core.calib.adjustment.noise.MIN_GROUP_CORNERS` corners).
    """

    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    board_R: np.ndarray
    board_t: np.ndarray
    residuals: np.ndarray
    outliers: np.ndarray
    closeup_residuals: dict
    rms_px: np.ndarray
    overall_rms_px: float
    n_iterations: int
    cost: float
    success: bool
    message: str
    std: tuple = ()
    sigma_px: float = float("nan")
    noise_px: np.ndarray | None = None
    robust_converged: bool = True
    final_converged: bool = True
    models: tuple = ()
    sensors: tuple = ()



def assemble_result(res, cam_i, inlier, intr, cam, board, first, final, shape, seen, used, closeup_slices, std,
            sigma_px, noise_px, models) -> BundleResult:
    """`BundleResult` from the final pass's residuals ``res`` (n_obs, 2) px and parameter blocks."""
    n_cam, n_sets, n_pts, _ = shape
    n_set_obs = int(seen.sum())
    residuals = np.full(shape, np.nan)
    residuals[seen] = res[:n_set_obs]
    outliers = np.zeros(shape[:3], dtype=bool)
    outliers[seen] = ~inlier[:n_set_obs]
    closeup_residuals = {}
    for c, (start, v_i, q_i, n_views) in closeup_slices.items():
        block = np.full((n_views, n_pts, 2), np.nan)
        block[v_i, q_i] = res[start : start + len(v_i)]
        closeup_residuals[c] = block
    sq = np.sum(res**2, axis=1)
    counts = np.bincount(cam_i[inlier], minlength=n_cam)
    sums = np.bincount(cam_i[inlier], weights=sq[inlier], minlength=n_cam)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(sums / counts)
    K, dist = intrinsics_matrices(intr, models)
    board_R = np.full((n_sets, 3, 3), np.nan)
    board_t = np.full((n_sets, 3), np.nan)
    board_R[used] = rotvec_to_matrix(board[: len(used), :3])
    board_t[used] = board[: len(used), 3:]
    return BundleResult(
        K=K, dist=dist, R=rotvec_to_matrix(cam[:n_cam, :3]), t=cam[:n_cam, 3:].copy(),
        board_R=board_R, board_t=board_t, residuals=residuals, outliers=outliers,
        closeup_residuals=closeup_residuals, rms_px=rms, overall_rms_px=float(np.sqrt(np.mean(sq[inlier]))),
        n_iterations=first.n_iterations + final.n_iterations, cost=final.cost,
        success=first.success and final.success,
        message=f"robust pass: {first.message}; final pass: {final.message}",
        std=std, sigma_px=sigma_px, noise_px=noise_px, robust_converged=first.success, final_converged=final.success,
        models=models,
    )
