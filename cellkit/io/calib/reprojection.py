"""The residuals of a calibration read from a file (``cellkit calibrate``'s ``calibration.json``), which holds
the cameras but no board poses: each set's board pose is fitted to the cameras that saw it, then every detected
corner is reprojected. What the review shows for a calibration that was not made in it.
"""

from __future__ import annotations

import cv2
import numpy as np

from cellkit.core.calib.board import Board, usable_corners
from cellkit.core.calib.metrics import rms
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.stereo import fit_board_poses
from cellkit.core.geometry import rotvec_to_matrix


def reproject_calibration(calibration, observations: Observations, board: Board) -> dict:
    """Board poses and reprojection residuals of ``calibration`` on ``observations``.

    Per set, the board pose is found by PnP in each camera that saw enough corners (on undistorted pixels, so
    every lens model works), the one that fits all of the set's cameras best is kept, and with radtan lenses
    the poses are then fitted to all cameras at once (`cellkit.core.calib.stereo.fit_board_poses`), as a
    calibration's own board poses are.

    Parameters
    ----------
    calibration : Calibration
        Names every camera of ``observations``.
    observations : Observations
        Corners (C, S, P, 2), px, NaN = unseen.
    board : Board

    Returns
    -------
    dict
        ``residuals`` (C, S, P, 2) px, reprojected minus detected, NaN where unseen or no pose;
        ``board_R`` (S, 3, 3) and ``board_t`` (S, 3) mm, board to world, NaN for sets without a pose.
    """
    cams = [calibration.camera(n) for n in observations.cameras]
    corners = np.asarray(observations.corners, float)
    n_sets = corners.shape[1]
    obj = board.object_points()
    board_R, board_t = np.full((n_sets, 3, 3), np.nan), np.full((n_sets, 3), np.nan)
    for s in range(n_sets):
        best = np.inf
        for c, cam in enumerate(cams):
            pose = _pnp(corners[c, s], obj, cam, board)
            if pose is None:
                continue
            R_w, t_w = cam.R.T @ pose[0], cam.R.T @ (pose[1] - cam.t)
            err = float(rms(_project(cams, obj @ R_w.T + t_w) - corners[:, s]))
            if np.isfinite(err) and err < best:
                best, board_R[s], board_t[s] = err, R_w, t_w
    if all(cam.model == "radtan" for cam in cams) and np.isfinite(board_t).any():
        board_R, board_t = fit_board_poses(corners, board, np.stack([c.K for c in cams]),
                                           np.stack([c.dist for c in cams]), np.stack([c.R for c in cams]),
                                           np.stack([c.t for c in cams]), board_R, board_t)
    residuals = np.full(corners.shape, np.nan)
    for s in np.flatnonzero(np.isfinite(board_t).all(axis=1)):
        residuals[:, s] = _project(cams, obj @ board_R[s].T + board_t[s]) - corners[:, s]
    residuals[~np.isfinite(corners)] = np.nan
    return dict(residuals=residuals, board_R=board_R, board_t=board_t)


def reproject_file(calibration, observations: Observations, board: Board, path, cache: dict, lock) -> dict:
    """`reproject_calibration` of the calibration read from file ``path``, computed once per version of the
    file (its modification time and size) and kept in ``cache`` (a dict the caller owns, guarded by ``lock``)."""
    stat = path.stat()
    key = (str(path), stat.st_mtime_ns, stat.st_size)
    with lock:
        arrays = cache.get(key)
    if arrays is None:
        arrays = reproject_calibration(calibration, observations, board)
        with lock:
            cache.clear()
            cache[key] = arrays
    return arrays


def _pnp(corners: np.ndarray, obj: np.ndarray, cam, board: Board):
    """Board -> camera (R, t) of one view, or None when its corners cannot fix a pose."""
    if not usable_corners(corners, board):
        return None
    seen = np.isfinite(corners).all(axis=1)
    pinhole = cam.undistort(corners[seen])
    ok_px = np.isfinite(pinhole).all(axis=1)
    if ok_px.sum() < 4:
        return None
    ok, rvec, tvec = cv2.solvePnP(obj[seen][ok_px], pinhole[ok_px].reshape(-1, 1, 2), cam.K, None,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
    return (rotvec_to_matrix(rvec.ravel()), tvec.ravel()) if ok else None


def _project(cams, world: np.ndarray) -> np.ndarray:
    """(C, P, 2) px of world points (P, 3) mm in every camera."""
    return np.stack([cam.project(world) for cam in cams])
