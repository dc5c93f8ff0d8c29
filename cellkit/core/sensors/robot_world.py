"""The robot base in a rig's world frame, for an eye-in-hand camera.

An eye-in-hand calibration gives the camera on the flange (X) and the fixed board in the robot's base
(B, board -> base); the rig's calibration gives its cameras in ``world``. Neither alone links ``world``
to the robot: the board does when the rig's cameras see it where it lay for the hand-eye captures. Its
pose in the world W (board -> world: each rig camera's PnP, composed with that camera's world pose) and
in the base B give base -> world = W B^-1 (`robot_base_in_world`). Without such views (no rig camera
sees the board, or it was moved in between) nothing measured links them, and the export says so.
Eye-to-hand needs none of this: the camera is fixed in both frames (`handeye.robot_frame_in_world`).
"""

from __future__ import annotations

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.intrinsics import estimate_board_poses
from cellkit.core.errors import HandEyeError
from cellkit.core.geometry import compose, invert
from cellkit.core.sensors.handeye import mean_pose

#: Largest spread (mm, RMS of the board origin about its mean) of the board's world positions across
#: views and cameras before it counts as moved: a calibrated rig agrees to ~1 mm at 2 m.
MAX_BOARD_SPREAD_MM = 10.0


def board_pose_in_world(views: dict[str, np.ndarray], calibration, board: Board) -> tuple[np.ndarray, np.ndarray, int]:
    """The fixed board's pose in the rig's world frame from the rig's calibrated cameras.

    Parameters
    ----------
    views : dict of str -> ndarray, shape (n, P, 2), px
        Per rig camera (a camera of ``calibration``), its views of the board (NaN = not seen).
    calibration : cellkit.core.calib.calibration.Calibration
    board : Board

    Returns
    -------
    R : ndarray, shape (3, 3)
    t : ndarray, shape (3,), mm
        Board -> world, x_world = R x_board + t: the chordal mean over every view with a pose.
    n_views : int
        Views that gave a pose.

    Raises
    ------
    HandEyeError
        No view gives a pose (the rig does not see the board), or the views disagree by more than
        `MAX_BOARD_SPREAD_MM` (the board moved, or the rig's calibration does not hold).
    """
    Rs, ts = [], []
    for name, v in views.items():
        cam = calibration.camera(name)
        R, t, _ = estimate_board_poses(np.asarray(v, dtype=np.float64), board, cam.K, cam.dist, cam.model)
        ok = np.isfinite(t).all(axis=1)
        Rs.append(cam.R.T @ R[ok])                                       # board -> world
        ts.append(np.einsum("ji,nj->ni", cam.R, t[ok] - cam.t))
    R_all = np.concatenate(Rs) if Rs else np.empty((0, 3, 3))
    t_all = np.concatenate(ts) if ts else np.empty((0, 3))
    if len(t_all) == 0:
        raise HandEyeError(f"no view of {', '.join(views) or 'a rig camera'} shows the whole board with a pose: "
                           "the robot base cannot be placed in the rig's world")
    spread = float(np.sqrt(np.mean(np.sum((t_all - t_all.mean(axis=0)) ** 2, axis=1))))
    if spread > MAX_BOARD_SPREAD_MM:
        raise HandEyeError(f"the board's world position differs by {spread:.1f} mm RMS between the views of "
                           f"{', '.join(views)} (more than {MAX_BOARD_SPREAD_MM:g} mm): it moved, or the rig's "
                           "calibration does not hold; the robot base cannot be placed in the rig's world")
    R, t = mean_pose(R_all, t_all)
    return R, t, len(t_all)


def robot_base_in_world(board_in_world: tuple[np.ndarray, np.ndarray],
                        board_in_base: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Base -> world (x_world = R x_base + t, mm) from the board's pose in both: W B^-1.

    Parameters
    ----------
    board_in_world : (R (3, 3), t (3,))
        Board -> world (`board_pose_in_world`).
    board_in_base : (R (3, 3), t (3,))
        Board -> base (an eye-in-hand `HandEyeResult`'s ``board_R``, ``board_t``).

    Returns
    -------
    (R (3, 3), t (3,))
    """
    R_w, t_w = (np.asarray(a, dtype=np.float64) for a in board_in_world)
    R_b, t_b = (np.asarray(a, dtype=np.float64) for a in board_in_base)
    return compose(R_w, t_w, *invert(R_b, t_b))
