"""Labelling a calibration board in a depth image as ATOM does: its plane points and its border ("limit") points.

The board pose seen by the colour camera, carried into the depth camera through the current estimate of the
depth-to-colour extrinsics, predicts where the board lies in the depth image. A RANSAC plane fit on the depth
points well inside that prediction finds the board plane; the board is then the connected set of pixels on
that plane around the seed, its plane points those pixels' 3-D points and its limit points the points of
its outer contour (pixels on the image border are dropped: there the board is cut, not bordered).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.errors import CalibrationError
from cellkit.core.geometry import project_points
from cellkit.core.triangulate import undistort_pixels


class DepthLabelError(CalibrationError):
    """The board was not found in a depth image (the caller adds the file name)."""


@dataclass(frozen=True)
class DepthNoise:
    """A stereo depth sensor's noise: std along the ray growing with the square of the distance.

    Parameters
    ----------
    sigma_at_1m_mm : float
        Depth std at 1 m, mm (about 1 mm for a D455, 95 mm baseline: 4 mm at 2 m).
    """

    sigma_at_1m_mm: float = 1.0

    def sigma_mm(self, z_mm: np.ndarray) -> np.ndarray:
        """Depth std (mm) at depth ``z_mm`` (any shape), the millimetre quantisation (0.29 mm) included."""
        z = np.asarray(z_mm, dtype=np.float64) / 1000.0
        return np.hypot(self.sigma_at_1m_mm * z * z, 1.0 / np.sqrt(12.0))


@dataclass(frozen=True)
class DepthLabel:
    """The board in one depth image.

    Attributes
    ----------
    plane_points : ndarray, shape (N, 3), mm
        Depth-camera coordinates of (a sample of) the board's pixels, as measured (depth scale not removed).
    limit_points : ndarray, shape (M, 3), mm
        The points of the board's outer contour, as measured.
    plane : ndarray, shape (4,)
        The RANSAC plane n . x = d of the board pixels (n unit, pointing away from the camera; d mm).
    n_pixels : int
        Pixels labelled as board.
    """

    plane_points: np.ndarray
    limit_points: np.ndarray
    plane: np.ndarray
    n_pixels: int


@lru_cache(maxsize=8)
def _rays(size: tuple[int, int], K: tuple, dist: tuple, model: str) -> np.ndarray:
    w, h = size
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    Km = np.array(K).reshape(3, 3)
    ideal = undistort_pixels(np.stack([xs.ravel(), ys.ravel()], axis=1), Km, np.array(dist), model)
    y = (ideal[:, 1] - Km[1, 2]) / Km[1, 1]
    x = (ideal[:, 0] - Km[0, 2] - Km[0, 1] * y) / Km[0, 0]
    rays = np.stack([x, y, np.ones_like(x)], axis=1).reshape(h, w, 3)
    rays.setflags(write=False)
    return rays


def pixel_rays(camera: CameraModel) -> np.ndarray:
    """Ray (x, y, 1) of every pixel centre of ``camera`` (cached), shape (h, w, 3); NaN where the lens
    model cannot be inverted. A pixel of depth z (mm along the optical axis) sees the point z * ray."""
    return _rays(tuple(int(v) for v in camera.image_size), tuple(np.asarray(camera.K, float).ravel()),
                 tuple(np.asarray(camera.dist, float).ravel()), camera.model)


def backproject(depth_mm: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Depth image -> points in the depth camera frame.

    Parameters
    ----------
    depth_mm : ndarray, shape (h, w), uint16 or float, mm along the optical axis; 0 = no depth
    camera : CameraModel
        The depth camera's intrinsics (its pose is not used).

    Returns
    -------
    ndarray, shape (h, w, 3), mm; NaN where there is no depth
    """
    z = np.asarray(depth_mm, dtype=np.float64)
    z = np.where(z > 0, z, np.nan)
    return pixel_rays(camera) * z[..., None]


def board_border(board: Board, margin_mm: float, per_side: int = 33) -> np.ndarray:
    """Points along the board's physical edge (the squares grown by the white margin), board frame.

    Returns
    -------
    ndarray, shape (4 * per_side, 3), mm, z = 0; in order around the rectangle (a closed polygon)
    """
    x0, y0, x1, y1 = border_rectangle(board, margin_mm)
    k = np.linspace(0.0, 1.0, per_side, endpoint=False)
    xs = np.concatenate([x0 + (x1 - x0) * k, np.full_like(k, x1), x1 - (x1 - x0) * k, np.full_like(k, x0)])
    ys = np.concatenate([np.full_like(k, y0), y0 + (y1 - y0) * k, np.full_like(k, y1), y1 - (y1 - y0) * k])
    return np.stack([xs, ys, np.zeros_like(xs)], axis=1)


def border_rectangle(board: Board, margin_mm: float) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) mm: the board's physical edge in the board frame (corner 0 at the origin)."""
    s = board.square_mm
    return (-s - margin_mm, -s - margin_mm, board.cols * s + margin_mm, board.rows * s + margin_mm)


def _polygon_mask(camera: CameraModel, points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    w, h = camera.image_size
    px = project_points(points, camera.K, camera.dist, R, t, camera.model)
    mask = np.zeros((h, w), np.uint8)
    if np.isfinite(px).all():
        cv2.fillPoly(mask, [np.round(px * 4).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=2)
    return mask.astype(bool)


def _ransac_plane(points: np.ndarray, tol_mm: np.ndarray, rng: np.random.Generator,
                  iterations: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """Plane (4,) with the most points within ``tol_mm`` (per point), refined by least squares; inlier mask."""
    n = len(points)
    triplets = rng.integers(0, n, size=(iterations, 3))
    a, b, c = points[triplets[:, 0]], points[triplets[:, 1]], points[triplets[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-6
    normals, a = normals[good] / norms[good, None], a[good]
    if len(normals) == 0:
        raise DepthLabelError("the depth points where the board should be are collinear")
    d = np.einsum("ij,ij->i", normals, a)
    counts = (np.abs(points @ normals.T - d) < tol_mm[:, None]).sum(axis=0)
    best = int(np.argmax(counts))
    inliers = np.abs(points @ normals[best] - d[best]) < tol_mm
    for _ in range(2):  # least-squares refit on the inliers, then re-select
        centre = points[inliers].mean(axis=0)
        normal = np.linalg.svd(points[inliers] - centre, full_matrices=False)[2][-1]
        inliers = np.abs((points - centre) @ normal) < tol_mm
    if normal @ centre < 0:
        normal = -normal
    return np.append(normal, normal @ centre), inliers


def label_board(depth_mm: np.ndarray, camera: CameraModel, board: Board, margin_mm: float, R_board: np.ndarray,
                t_board: np.ndarray, noise: DepthNoise = DepthNoise(), *, max_plane_points: int = 600,
                seed: int = 0) -> DepthLabel:
    """Find the board in one depth image, seeded by its predicted pose.

    Parameters
    ----------
    depth_mm : ndarray, shape (h, w), mm along the optical axis, 0 = no depth
    camera : CameraModel
        The depth camera's intrinsics (pose unused).
    board : Board
    margin_mm : float
        The white border beyond the squares (the board's physical edge is the squares grown by it).
    R_board, t_board : ndarray, shapes (3, 3) and (3,)
        Predicted board -> depth camera pose (the colour camera's board pose through the current extrinsics).
    noise : DepthNoise
        Sets the plane tolerance (4 sigma at the board's depth, at least 4 mm).
    max_plane_points : int
        The plane points returned are an even sample of at most this many board pixels.
    seed : int
        RANSAC's sampling.

    Returns
    -------
    DepthLabel

    Raises
    ------
    DepthLabelError
        The image's size is not the intrinsics', the board is predicted outside the image, too few depth points lie where it should be, or what is
        found there is not the board (far too small or too large against the prediction).
    """
    depth = np.asarray(depth_mm)
    if depth.shape != (camera.image_size[1], camera.image_size[0]):
        raise DepthLabelError(f"the depth image is {depth.shape[1]} x {depth.shape[0]} px, its intrinsics are for "
                              f"{camera.image_size[0]} x {camera.image_size[1]}")
    R, t = np.asarray(R_board, float), np.asarray(t_board, float)
    border = board_border(board, margin_mm)
    predicted = _polygon_mask(camera, border, R, t)
    centre = border.mean(axis=0)
    seed_mask = _polygon_mask(camera, centre + 0.6 * (border - centre), R, t)
    if seed_mask.sum() < 12:
        raise DepthLabelError(f"the board is predicted (nearly) outside the depth image ({int(predicted.sum())} px)")
    xyz = backproject(depth, camera)
    valid = np.isfinite(xyz).all(axis=2)
    seeds = xyz[seed_mask & valid]
    if len(seeds) < 12:
        raise DepthLabelError(f"only {len(seeds)} pixels with depth where the board should be "
                              f"({int(seed_mask.sum())} predicted)")
    z_board = float(np.median(seeds[:, 2]))
    tol = max(4.0 * float(noise.sigma_mm(z_board)), 4.0)
    plane, inliers = _ransac_plane(seeds, np.full(len(seeds), tol), np.random.default_rng(seed))
    if inliers.mean() < 0.5:
        raise DepthLabelError(f"no plane holds most of the depth points where the board should be "
                              f"(best {inliers.mean():.0%} within {tol:.1f} mm)")
    # search a box twice the predicted board's size: the extrinsics' error moves the board by a few pixels
    grow = int(np.ceil(0.5 * np.sqrt(predicted.sum()))) + 3
    region = cv2.dilate(predicted.astype(np.uint8), np.ones((2 * grow + 1, 2 * grow + 1), np.uint8)) > 0
    with np.errstate(invalid="ignore"):
        on_plane = region & valid & (np.abs(xyz @ plane[:3] - plane[3]) < tol)
    count, components = cv2.connectedComponents(on_plane.astype(np.uint8), connectivity=8)
    overlap = np.bincount(components[seed_mask & on_plane], minlength=count)
    overlap[0] = 0
    mask = components == int(np.argmax(overlap))
    ratio = mask.sum() / max(predicted.sum(), 1)
    if not 0.3 < ratio < 2.0:
        raise DepthLabelError(f"what lies on the board's plane covers {ratio:.0%} of the predicted board "
                              f"({int(mask.sum())} of {int(predicted.sum())} px): not the board")
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    contour = max(contours, key=len).reshape(-1, 2)
    h, w = depth.shape
    inside = (contour[:, 0] > 0) & (contour[:, 1] > 0) & (contour[:, 0] < w - 1) & (contour[:, 1] < h - 1)
    contour = np.unique(contour[inside], axis=0)
    limit = xyz[contour[:, 1], contour[:, 0]]
    points = xyz[mask]
    step = max(1, int(np.ceil(len(points) / max_plane_points)))
    return DepthLabel(points[::step].copy(), limit[np.isfinite(limit).all(axis=1)], plane, int(mask.sum()))
