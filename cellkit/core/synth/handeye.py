"""Synthetic hand-eye sessions with known truth: a camera on a robot's flange or beside it, a board.

Conventions as `cellkit.core.sensors.handeye` (flange -> base robot poses, mm). Each view holds the board
centred near the optical axis 450-1000 mm away, turned from facing the camera by 5-45 degrees about a
random axis (the range of OpenCV's own hand-eye test); the robot pose follows from the chain
x_cam = X^-1 G_i B x_board. The robot reports its poses with noise (default 0.001 rad and 1 mm per
axis, applied in the flange frame); the board-to-camera poses may carry noise too (OpenCV's test:
0.002 rad, 5 mm), and the corners pixel noise, or come from rendered images (`render_hand_eye_views`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.calib.detection.detect import detect_corners
from cellkit.core.sensors.handeye import chain_motions, require_mode
from cellkit.core.geometry import project_points, rotvec_to_matrix
from cellkit.core.synth.rig import default_rig
from cellkit.core.synth.render import render_view

HAND_EYE_BOARD = Board(9, 6, 30.0)


@dataclass(frozen=True)
class HandEyeSession:
    """A synthetic hand-eye session and its truth.

    Parameters
    ----------
    mode : {"eye-in-hand", "eye-to-hand"}
    board : Board
    camera : CameraModel
        Intrinsics and image size (its pose is unused).
    X_R, X_t : ndarray, shapes (3, 3), (3,)
        True camera -> flange (eye-in-hand) or camera -> base (eye-to-hand), mm.
    board_R, board_t : ndarray, shapes (3, 3), (3,)
        True board -> base (eye-in-hand) or board -> flange (eye-to-hand), mm.
    robot_R, robot_t : ndarray, shapes (n, 3, 3), (n, 3)
        Flange -> base poses as the robot reports them (with noise).
    true_robot_R, true_robot_t : ndarray
        The poses the flange really had.
    cam_R, cam_t : ndarray, shapes (n, 3, 3), (n, 3)
        True board -> camera poses.
    views : ndarray, shape (n, P, 2), px
        Corners projected through the (noisy) board -> camera poses, plus pixel noise.
    view_R, view_t : ndarray, shapes (n, 3, 3), (n, 3)
        Those noisy board -> camera poses (``cam_R``, ``cam_t`` without camera noise).
    """

    mode: str
    board: Board
    camera: CameraModel
    X_R: np.ndarray
    X_t: np.ndarray
    board_R: np.ndarray
    board_t: np.ndarray
    robot_R: np.ndarray
    robot_t: np.ndarray
    true_robot_R: np.ndarray
    true_robot_t: np.ndarray
    cam_R: np.ndarray
    cam_t: np.ndarray
    views: np.ndarray
    view_R: np.ndarray | None = None
    view_t: np.ndarray | None = None


def _random_axis(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _truth(mode: str, board: Board, rng: np.random.Generator):
    """X and B of a plausible cell: camera 60-100 mm off the flange / 1.2 m from the base; board 150 mm out."""
    center = np.array([(board.cols - 1) * board.square_mm / 2, (board.rows - 1) * board.square_mm / 2, 0.0])
    if mode == "eye-in-hand":
        X_R = rotvec_to_matrix(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)]) + rng.normal(0, 0.1, 3))
        X_t = np.array([rng.uniform(-100, 100), rng.uniform(-100, 100), rng.uniform(20, 80)])
        B_R = np.diag([1.0, -1.0, -1.0]) @ rotvec_to_matrix(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)]))
        B_t = np.array([rng.uniform(400, 700), rng.uniform(-200, 200), 0.0]) - B_R @ center
    else:
        X_R = rotvec_to_matrix(np.array([-2.2, 0.0, 0.0]) + rng.normal(0, 0.1, 3))
        X_t = np.array([rng.uniform(-200, 200), -1200.0, rng.uniform(600, 900)])
        B_R = rotvec_to_matrix(rng.normal(0, 0.2, 3))
        B_t = np.array([0.0, 0.0, 150.0]) - B_R @ center
    return X_R, X_t, B_R, B_t, center


def synthesize_hand_eye(mode: str = "eye-in-hand", n_poses: int = 10, seed: int = 0, *,
                        robot_noise: tuple[float, float] = (0.001, 1.0),
                        camera_noise: tuple[float, float] = (0.0, 0.0), pixel_noise_px: float = 0.0,
                        rotation_deg: tuple[float, float] = (5.0, 45.0), board: Board = HAND_EYE_BOARD,
                        camera: CameraModel | None = None) -> HandEyeSession:
    """A hand-eye session with known truth.

    Parameters
    ----------
    mode : {"eye-in-hand", "eye-to-hand"}
    n_poses : int
    seed : int
    robot_noise : (float, float)
        Sigma of the reported flange pose per axis: rotation (rad), translation (mm).
    camera_noise : (float, float)
        Sigma added to the board -> camera pose the corners are projected through (rad, mm).
    pixel_noise_px : float
        Sigma of Gaussian noise on every corner, px.
    rotation_deg : (float, float)
        Range of the board's turn away from facing the camera, degrees.
    board : Board
    camera : CameraModel, optional
        Default: the first camera of the synthetic cell (1280 x 720, D455-like).

    Returns
    -------
    HandEyeSession
    """
    require_mode(mode)
    rng = np.random.default_rng([seed, 7])
    camera = default_rig(2, seed)[0] if camera is None else camera
    X_R, X_t, B_R, B_t, center = _truth(mode, board, rng)
    cam_R, cam_t, chain_R, chain_t = [], [], [], []
    for _ in range(n_poses):
        R_A = rotvec_to_matrix(_random_axis(rng) * np.radians(rng.uniform(*rotation_deg)))
        on_axis = np.array([rng.uniform(-60, 60), rng.uniform(-40, 40), rng.uniform(450, 1000 if mode == "eye-to-hand" else 700)])
        t_A = on_axis - R_A @ center
        # G = X A B^-1, then F = G^-1 (eye-in-hand) or G (eye-to-hand)
        G_R = X_R @ R_A @ B_R.T
        G_t = X_R @ (t_A - R_A @ B_R.T @ B_t) + X_t
        cam_R.append(R_A)
        cam_t.append(t_A)
        chain_R.append(G_R)
        chain_t.append(G_t)
    cam_R, cam_t = np.array(cam_R), np.array(cam_t)
    true_R, true_t = chain_motions(np.array(chain_R), np.array(chain_t), mode)  # F = G^-1 or G
    noise = rng.normal(size=(n_poses, 6)) * np.repeat(robot_noise, 3)
    meas_R = true_R @ rotvec_to_matrix(noise[:, :3])
    meas_t = true_t + np.einsum("nij,nj->ni", true_R, noise[:, 3:])
    views = np.empty((n_poses, board.n_corners, 2))
    view_R, view_t = np.empty_like(cam_R), np.empty_like(cam_t)
    obj = board.object_points()
    for i in range(n_poses):
        n = rng.normal(size=6) * np.repeat(camera_noise, 3)
        view_R[i], view_t[i] = rotvec_to_matrix(n[:3]) @ cam_R[i], cam_t[i] + n[3:]
        views[i] = project_points(obj, camera.K, camera.dist, view_R[i], view_t[i], camera.model)
    views += rng.normal(size=views.shape) * pixel_noise_px
    return HandEyeSession(mode, board, camera, X_R, X_t, B_R, B_t, meas_R, meas_t, true_R, true_t, cam_R, cam_t, views,
                          view_R, view_t)


def render_hand_eye_views(session: HandEyeSession, seed: int = 0) -> np.ndarray:
    """Render every view of ``session`` and detect its corners: real corner noise.

    Parameters
    ----------
    session : HandEyeSession
    seed : int
        Image noise.

    Returns
    -------
    views : ndarray, shape (n, P, 2), px
        Detected corners, NaN for a view where the board was not found.
    """
    rng = np.random.default_rng([seed, 8])
    views = np.full((len(session.cam_R), session.board.n_corners, 2), np.nan)
    for i, (R, t) in enumerate(zip(session.cam_R, session.cam_t)):
        image = render_view(session.camera, session.board, R, t, rng=rng, blur_sigma_px=0.8, noise_sigma=2.0)
        found = detect_corners(image, session.board)
        if found.found:
            views[i] = found.corners
    return views


def rig_views_of_board(session: HandEyeSession, base_R: np.ndarray, base_t: np.ndarray, n_views: int,
                       noise_px: float, rng: np.random.Generator) -> tuple[CameraModel, np.ndarray]:
    """A rig camera 900 mm in front of an eye-in-hand session's fixed board, with the robot base at
    ``base_R``, ``base_t`` in the world (x_world = R x_base + t, mm).

    Returns
    -------
    rig : CameraModel
        Named "rig", the session camera's intrinsics, its world pose.
    views : ndarray, shape (n_views, P, 2), px
        Its views of the board, with Gaussian noise of ``noise_px`` per axis.
    """
    camera, board = session.camera, session.board
    center = board.object_points().mean(axis=0)
    R_bc = rotvec_to_matrix(np.array([0.2, -0.3, 0.1]))                  # board -> camera
    t_bc = np.array([20.0, -10.0, 900.0]) - R_bc @ center
    R_bw, t_bw = base_R @ session.board_R, base_R @ session.board_t + base_t  # board -> world (truth)
    R_cw = R_bw @ R_bc.T                                                  # camera -> world
    rig = CameraModel("rig", camera.image_size, camera.K, camera.dist, R_cw.T, -R_cw.T @ (t_bw - R_cw @ t_bc))
    view = project_points(board.object_points(), camera.K, camera.dist, R_bc, t_bc)
    return rig, view[None] + rng.normal(size=(n_views, *view.shape)) * noise_px
