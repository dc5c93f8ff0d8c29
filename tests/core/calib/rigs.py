"""Synthetic ground truth for calibration tests: known cameras and board poses, projected with noise.

Conventions as in cellkit: x_cam = R x_world + t, mm, pixels (x, y). The board's printed side faces
its -z axis (a camera sees it when the board's z axis points away from the camera), its back is blank.
Also the corners of OpenCV's stereo samples (sample_data/opencv_stereo) in one consistent order.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.geometry import project_points, rotvec_to_matrix
from cellkit.core.calib.observations import Observations

IMAGE_SIZE = (1280, 720)
DIST = np.array([-0.05, 0.06, 0.0008, -0.0005, 0.0])


@dataclass(frozen=True)
class TrueCamera:
    name: str
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    image_size: tuple[int, int] = IMAGE_SIZE


@dataclass(frozen=True)
class SyntheticRig:
    cameras: tuple[TrueCamera, ...]
    board_R: np.ndarray  # (S, 3, 3) board -> world
    board_t: np.ndarray  # (S, 3)
    observations: Observations

    def relative_pose(self, a: str, b: str) -> tuple[np.ndarray, np.ndarray]:
        """True x_b = R_ab x_a + t_ab."""
        ca, cb = (next(c for c in self.cameras if c.name == n) for n in (a, b))
        R_ab = cb.R @ ca.R.T
        return R_ab, cb.t - R_ab @ ca.t


def intrinsic_matrix(fx: float = 640.0, fy: float | None = None, size: tuple[int, int] = IMAGE_SIZE) -> np.ndarray:
    fy = fx * 1.002 if fy is None else fy
    return np.array([[fx, 0.0, size[0] / 2 + 3.7], [0.0, fy, size[1] / 2 - 2.9], [0.0, 0.0, 1.0]])


def look_at(centre, target, up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera pose of a camera at ``centre`` looking at ``target`` (image y towards -up)."""
    centre, target, up = (np.asarray(v, dtype=np.float64) for v in (centre, target, up))
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ centre


def project_view(board, K, dist, R_cb, t_cb, noise_px, rng, image_size=IMAGE_SIZE, max_angle_deg=70.0, margin=5.0):
    """Noisy corners of one board->camera pose, (P, 2); all NaN when not fully visible from the front."""
    obj = board.object_points()
    centre = R_cb @ obj.mean(axis=0) + t_cb
    cos_angle = (R_cb[:, 2] @ centre) / np.linalg.norm(centre)
    px = project_points(obj, K, dist, R_cb, t_cb)
    w, h = image_size
    inside = (
        np.isfinite(px).all()
        and px[:, 0].min() >= margin
        and px[:, 1].min() >= margin
        and px[:, 0].max() <= w - 1 - margin
        and px[:, 1].max() <= h - 1 - margin
    )
    if not inside or cos_angle < np.cos(np.radians(max_angle_deg)):
        return np.full_like(px, np.nan)
    return px + rng.normal(0.0, noise_px, px.shape)


def closeup_views(board, K, dist, n_views, noise_px, rng, image_size=IMAGE_SIZE, depth_mm=(200.0, 400.0), tilt_deg=60.0):
    """Board views spread over the image at varied depth and tilt, as intrinsics captures.

    Returns views (V, P, 2) and the true board->camera R (V, 3, 3), t (V, 3).
    """
    obj_centre = board.object_points().mean(axis=0)
    views, Rs, ts = [], [], []
    while len(views) < n_views:
        tilt = rng.uniform(-1, 1, 2) * np.radians(tilt_deg)
        R = rotvec_to_matrix(np.array([tilt[0], tilt[1], 0.0])) @ rotvec_to_matrix(np.array([0, 0, rng.uniform(-0.4, 0.4)]))
        u = rng.uniform(0.12, 0.88) * image_size[0]
        v = rng.uniform(0.12, 0.88) * image_size[1]
        ray = np.linalg.solve(K, [u, v, 1.0])
        centre = ray * rng.uniform(*depth_mm)
        t = centre - R @ obj_centre
        px = project_view(board, K, dist, R, t, noise_px, rng, image_size)
        if np.isfinite(px).all():
            views.append(px)
            Rs.append(R)
            ts.append(t)
    return np.array(views), np.array(Rs), np.array(ts)


def ring_cameras(n: int, radius: float = 1000.0, heights=(600.0, 1000.0), fx: float = 640.0, name="cam") -> list[TrueCamera]:
    """``n`` cameras evenly around the origin at alternating heights, looking at the table centre."""
    cams = []
    for i in range(n):
        az = 2 * np.pi * i / n
        centre = np.array([radius * np.cos(az), radius * np.sin(az), heights[i % len(heights)]])
        R, t = look_at(centre, [0.0, 0.0, 0.0])
        K = intrinsic_matrix(fx + 1.5 * i)
        dist = DIST * (1 + 0.1 * i)
        cams.append(TrueCamera(f"{name}{i + 1}", K, dist, R, t))
    return cams


def board_poses_facing(board, n_sets, rng, spread_mm=150.0, elevation_deg=(15.0, 40.0)):
    """Board->world poses near the origin whose printed side faces a random azimuth, tilted upwards."""
    obj_centre = board.object_points().mean(axis=0)
    Rs, ts = [], []
    for _ in range(n_sets):
        az = rng.uniform(0, 2 * np.pi)
        el = np.radians(rng.uniform(*elevation_deg))
        front = np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])
        z = -front
        helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z], axis=1) @ rotvec_to_matrix(np.array([0, 0, rng.uniform(-0.5, 0.5)]))
        centre = rng.uniform(-1, 1, 3) * np.array([spread_mm, spread_mm, 0.5 * spread_mm]) + [0, 0, 150.0]
        Rs.append(R)
        ts.append(centre - R @ obj_centre)
    return np.array(Rs), np.array(ts)


def synthetic_rig(board, cameras, board_R, board_t, noise_px, rng, max_angle_deg=60.0) -> SyntheticRig:
    """Project every set into every camera (NaN where the board is not fully visible from the front)."""
    n_cam, n_sets = len(cameras), len(board_R)
    corners = np.full((n_cam, n_sets, board.n_corners, 2), np.nan)
    for c, cam in enumerate(cameras):
        for s in range(n_sets):
            R_cb = cam.R @ board_R[s]
            t_cb = cam.R @ board_t[s] + cam.t
            corners[c, s] = project_view(board, cam.K, cam.dist, R_cb, t_cb, noise_px, rng, cam.image_size, max_angle_deg)
    obs = Observations(
        cameras=tuple(c.name for c in cameras),
        image_sizes=tuple(c.image_size for c in cameras),
        corners=corners,
        set_times_ms=np.arange(n_sets) * 500.0,
    )
    return SyntheticRig(tuple(cameras), board_R, board_t, obs)


BOARD = Board(7, 4, 25.0)


OPENCV_STEREO = Path(__file__).resolve().parents[3] / "sample_data" / "opencv_stereo"


def side_by_side_rig(K_of, tilt_deg, n_sets=16, n_closeups=8, seed=0, board=None):
    """Two cameras 300 mm apart looking the same way (camera i has matrix ``K_of(i)``), every board within
    ``tilt_deg`` of facing them, 0.2 px noise, close-ups as tilted: (cameras, Observations)."""
    board = board or BOARD
    rng = np.random.default_rng(seed)
    cams = [TrueCamera(f"cam{i + 1}", K_of(i), DIST, np.eye(3), np.array([-300.0 * i, 0, 0])) for i in range(2)]
    centre = board.object_points().mean(axis=0)
    Rs, ts = [], []
    for _ in range(n_sets):
        R = rotvec_to_matrix(np.r_[rng.uniform(-1, 1, 2) * np.radians(tilt_deg), rng.uniform(-0.3, 0.3)])
        Rs.append(R)
        ts.append(np.r_[rng.uniform(-100, 400), rng.uniform(-150, 150), rng.uniform(700, 1300)] - R @ centre)
    o = synthetic_rig(board, cams, np.array(Rs), np.array(ts), 0.2, rng).observations
    closeups = {c.name: closeup_views(board, c.K, c.dist, n_closeups, 0.2, rng, tilt_deg=tilt_deg)[0] for c in cams}
    return cams, Observations(o.cameras, o.image_sizes, o.corners, o.set_times_ms, closeups)


def opencv_stereo_views() -> tuple[np.ndarray, np.ndarray, dict]:
    """OpenCV's stereo sample corners as (13, 54, 2) left and right views in one consistent order.

    findChessboardCorners may start a 9 x 6 board from either end; a right view whose first-to-last
    corner direction opposes the left view's is reversed (a half turn of the board).
    Returns left, right and the parsed reference.json.
    """
    corners = json.loads((OPENCV_STEREO / "corners.json").read_text())["corners_xy_px"]
    reference = json.loads((OPENCV_STEREO / "reference.json").read_text())
    pairs = reference["stereoCalibrate_fix_intrinsic"]["pairs_used"]
    left = np.array([corners[a] for a, _ in pairs], dtype=np.float64)
    right = np.array([corners[b] for _, b in pairs], dtype=np.float64)
    for i in range(len(pairs)):
        if np.dot(left[i, -1] - left[i, 0], right[i, -1] - right[i, 0]) < 0:
            right[i] = right[i, ::-1]
    return left, right, reference


def jacobian_mismatch(problem, x: np.ndarray) -> float:
    """Largest difference between a problem's analytic Jacobian and central differences at ``x``,
    relative to each column's largest entry (a correct Jacobian gives ~1e-8)."""
    analytic = problem.jacobian(x).toarray()
    numeric = np.empty_like(analytic)
    for k in range(len(x)):
        step = 1e-6 * max(1.0, abs(x[k]))
        up, down = x.copy(), x.copy()
        up[k] += step
        down[k] -= step
        numeric[:, k] = (problem.residuals(up) - problem.residuals(down)) / (2 * step)
    column_scale = np.abs(numeric).max(axis=0, keepdims=True) + 1e-12
    return float((np.abs(analytic - numeric) / column_scale).max())
