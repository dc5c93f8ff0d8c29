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
from cellkit.core.geometry import compose, invert, matrix_to_rotvec, rotvec_to_matrix
from cellkit.core.sensors.handeye import mean_pose

#: Largest spread (mm, RMS of the board origin about its mean) of the board's world positions across
#: views and cameras before it counts as moved: a calibrated rig agrees to ~1 mm at 2 m.
MAX_BOARD_SPREAD_MM = 10.0


def board_pose_in_world(views: dict[str, np.ndarray], calibration, board: Board
                        ) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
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
    cov : ndarray, shape (6, 6)
        Covariance of that mean (rotation about the board's axes, rad, R exp([d]x); then ``t``, mm): the
        views' scatter (none from a single view) and each rig camera's pose std (`CameraStd`; where the
        calibration has none, or NaN, that camera adds nothing), common to all its views.

    Raises
    ------
    HandEyeError
        No view gives a pose (the rig does not see the board), or the views disagree by more than
        `MAX_BOARD_SPREAD_MM` (the board moved, or the rig's calibration does not hold).
    """
    Rs, ts, per_camera = [], [], []
    for name, v in views.items():
        cam = calibration.camera(name)
        R, t, _ = estimate_board_poses(np.asarray(v, dtype=np.float64), board, cam.K, cam.dist, cam.model)
        ok = np.isfinite(t).all(axis=1)
        Rs.append(cam.R.T @ R[ok])                                       # board -> world
        ts.append(np.einsum("ji,nj->ni", cam.R, t[ok] - cam.t))
        if ok.any():
            per_camera.append((cam, *mean_pose(R[ok], t[ok]), int(ok.sum())))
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
    n = len(t_all)
    scatter = np.hstack([matrix_to_rotvec(np.einsum("ji,njk->nik", R, R_all)), t_all - t])  # (n, 6)
    cov = scatter.T @ scatter / (n - 1) / n if n > 1 else np.zeros((6, 6))
    for cam, R_bc, t_bc, n_cam in per_camera:  # a camera's pose error moves all its views alike
        cov += (n_cam / n) ** 2 * _camera_pose_cov(cam, R_bc, t_bc)
    return R, t, n, cov


def _camera_pose_cov(cam, R_bc: np.ndarray, t_bc: np.ndarray) -> np.ndarray:
    """Covariance (6, 6) of the board's world pose (board axes, rad; mm) from ``cam``'s pose std, with the
    board at R_bc, t_bc (board -> camera): its turn about the camera's axes turns the board and swings
    it round the camera centre, its centre's error shifts it."""
    std = cam.std
    if std is None:
        return np.zeros((6, 6))
    rot = np.nan_to_num(np.radians(np.asarray(std.rotation_deg, dtype=np.float64)))
    centre = np.nan_to_num(np.asarray(std.center_mm, dtype=np.float64))
    R_cw = cam.R.T
    skew = np.array([[0.0, -t_bc[2], t_bc[1]], [t_bc[2], 0.0, -t_bc[0]], [-t_bc[1], t_bc[0], 0.0]])
    J = np.zeros((6, 6))          # d (board rotation, board translation) / d (camera rotation, centre)
    J[:3, :3] = R_bc.T            # R_cw exp(d) R_bc = R_cw R_bc exp(R_bc^T d)
    J[3:, :3] = -R_cw @ skew      # R_cw exp(d) t_bc ~ R_cw (t_bc + d x t_bc)
    J[3:, 3:] = np.eye(3)
    return J @ np.diag(np.r_[rot, centre] ** 2) @ J.T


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


def base_in_world_std(board_in_world: tuple[np.ndarray, np.ndarray], world_cov: np.ndarray,
                      board_in_base: tuple[np.ndarray, np.ndarray], base_cov: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """1 sigma of `robot_base_in_world`, first order, from the two board poses' covariances.

    Parameters
    ----------
    board_in_world, board_in_base : (R (3, 3), t (3,))
        As `robot_base_in_world`.
    world_cov, base_cov : ndarray, shape (6, 6)
        Their covariances: rotation about the board's axes (rad, R exp([d]x)), then translation (mm)
        (`board_pose_in_world`'s ``cov``; an eye-in-hand `HandEyeResult`'s ``board_cov``).

    Returns
    -------
    rotation_std_deg : ndarray, shape (3,)
        About the world's axes (R' = exp([e]x) R).
    translation_std_mm : ndarray, shape (3,)
        Of ``t``, in the world frame.
    """
    R0, t0 = robot_base_in_world(board_in_world, board_in_base)

    def moved(d: np.ndarray) -> np.ndarray:  # the base pose's change for board-pose changes d (12,)
        (R_w, t_w), (R_b, t_b) = board_in_world, board_in_base
        R, t = robot_base_in_world((R_w @ rotvec_to_matrix(d[:3]), t_w + d[3:6]),
                                   (R_b @ rotvec_to_matrix(d[6:9]), t_b + d[9:12]))
        return np.r_[matrix_to_rotvec(R @ R0.T), t - t0]

    h = np.r_[[1e-6] * 3, [1e-3] * 3, [1e-6] * 3, [1e-3] * 3]
    J = np.stack([(moved(np.eye(12)[k] * h[k]) - moved(-np.eye(12)[k] * h[k])) / (2 * h[k]) for k in range(12)],
                 axis=1)
    cov = np.zeros((12, 12))
    cov[:6, :6], cov[6:, 6:] = world_cov, base_cov
    std = np.sqrt(np.clip(np.diag(J @ cov @ J.T), 0.0, None))
    return np.degrees(std[:3]), std[3:]
