"""Vectorised renderer of a planar checkerboard seen by a distorted pinhole camera.

Every pixel's ray is undistorted once per camera (cached), intersected with the board plane, and the
checker is shaded with a box filter over the board-aligned bounding box of the pixel's footprint (for
this separable pattern the box filter is exact per axis: differences of triangle waves). The filter is
symmetric about each pixel centre, so a square edge passes exactly through the pixels whose centre ray
hits it: the true projected corners are where the rendered corners are (measured < 0.02 px).
Only the pixels in the board's bounding box are shaded when that box is known to be safe.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.geometry import distort_normalized
from cellkit.core.triangulate import undistort_pixels

# (black, white, back) grey levels of the printed squares, the paper and the board's blank back.
DEFAULT_LEVELS = (30.0, 210.0, 140.0)


def _camera_key(camera: CameraModel) -> tuple:
    w, h = camera.image_size
    return (int(w), int(h), tuple(np.asarray(camera.K, float).ravel()), tuple(np.asarray(camera.dist, float).ravel()),
            camera.model)


@lru_cache(maxsize=16)
def _rays_cached(key: tuple) -> tuple[np.ndarray, np.ndarray, float]:
    w, h, K, dist, model = key
    K = np.array(K).reshape(3, 3)
    dist = np.array(dist)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    pixels = np.stack([xs, ys], axis=-1).reshape(-1, 1, 2)
    if model == "radtan":
        # OpenCV's iterative inverse of the lens model; 20 steps reach ~1e-15 (1e-12 px) for lens-like models.
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-15)
        xy = cv2.undistortPoints(pixels, K, dist, R=None, P=None, criteria=criteria).reshape(h, w, 2)
    else:  # wide-angle models: the checked inverse (NaN where no ray reaches the pixel)
        ideal = undistort_pixels(pixels.reshape(-1, 2), K, dist, model)
        xy = np.stack([(ideal[:, 0] - K[0, 2] - K[0, 1] * (ideal[:, 1] - K[1, 2]) / K[1, 1]) / K[0, 0],
                       (ideal[:, 1] - K[1, 2]) / K[1, 1]], axis=1).reshape(h, w, 2)
    corners = xy[[0, 0, -1, -1], [0, -1, 0, -1]]
    r_max = float(np.nanmax(np.sqrt((corners**2).sum(axis=1))))
    rx, ry = xy[..., 0].astype(np.float32), xy[..., 1].astype(np.float32)
    rx.setflags(write=False)
    ry.setflags(write=False)
    return rx, ry, r_max


def undistorted_rays(camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised ray of every pixel centre (cached per camera model).

    Parameters
    ----------
    camera : CameraModel

    Returns
    -------
    x, y : ndarray, shape (h, w), float32, read-only
        The pixel at row i, column j sees the direction (x[i, j], y[i, j], 1) in camera coordinates;
        ``distort_normalized`` maps it back onto the pixel to better than 1e-4 px (float32 storage).
    """
    rx, ry, _ = _rays_cached(_camera_key(camera))
    return rx, ry


def _triangle(u: np.ndarray, period_half: float) -> np.ndarray:
    """Integral of the +-1 square wave (+1 on [0, s), -1 on [s, 2s)): a triangle wave with F(0) = 0."""
    return period_half - np.abs(np.mod(u, 2.0 * period_half) - period_half)


def _masked_wave_box(u: np.ndarray, h: np.ndarray, s: float, lo: float, hi: float) -> np.ndarray:
    """Mean over [u - h, u + h] of the square wave restricted to [lo, hi] (zero outside).

    Exactly 0 on every edge u = k s inside, whatever h (the triangle wave is even about each edge).
    """
    a, b = np.clip(u - h, lo, hi), np.clip(u + h, lo, hi)
    return (_triangle(b, s) - _triangle(a, s)) / (2.0 * h)


def _interval_box(u: np.ndarray, h: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Fraction of [u - h, u + h] inside [lo, hi]."""
    return (np.clip(u + h, lo, hi) - np.clip(u - h, lo, hi)) / (2.0 * h)


def board_outline(board: Board, pad_mm: float = 0.0, per_side: int = 9) -> np.ndarray:
    """Points along the outline of the squares grown by ``pad_mm``.

    Returns
    -------
    points : ndarray, shape (4 * per_side, 3), mm, board frame (z = 0)
    """
    s = board.square_mm
    lo_u, hi_u = -s - pad_mm, board.cols * s + pad_mm
    lo_v, hi_v = -s - pad_mm, board.rows * s + pad_mm
    k = np.linspace(0.0, 1.0, per_side)
    u = np.concatenate([lo_u + (hi_u - lo_u) * k, lo_u + (hi_u - lo_u) * k, np.full_like(k, lo_u), np.full_like(k, hi_u)])
    v = np.concatenate([np.full_like(k, lo_v), np.full_like(k, hi_v), lo_v + (hi_v - lo_v) * k, lo_v + (hi_v - lo_v) * k])
    return np.stack([u, v, np.zeros_like(u)], axis=1)


def _board_window(camera: CameraModel, board: Board, R: np.ndarray, t: np.ndarray, margin_mm: float):
    """Pixel box (x0, x1, y0, y1) holding the board, None when it misses the image, 'full' when unsure."""
    edges = board_outline(board, margin_mm, 33)
    cam = edges @ R.T + t
    if (cam[:, 2] <= 1e-6).any():
        return "full"
    xy = cam[:, :2] / cam[:, 2:3]
    _, _, r_max = _rays_cached(_camera_key(camera))
    if (np.hypot(xy[:, 0], xy[:, 1]) > 1.2 * r_max).any():
        return "full"  # beyond the image the distortion polynomial may fold back: shade everything
    xd = distort_normalized(xy, camera.dist, camera.model)
    K = camera.K
    px = K[0, 0] * xd[:, 0] + K[0, 1] * xd[:, 1] + K[0, 2]
    py = K[1, 1] * xd[:, 1] + K[1, 2]
    w, h = camera.image_size
    x0, x1 = int(np.floor(px.min())) - 3, int(np.ceil(px.max())) + 4
    y0, y1 = int(np.floor(py.min())) - 3, int(np.ceil(py.max())) + 4
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x0 >= x1 or y0 >= y1:
        return None
    return x0, x1, y0, y1


def _board_coords(rx: np.ndarray, ry: np.ndarray, R: np.ndarray, t: np.ndarray):
    """Board-plane coordinates (u, v) mm hit by the rays (rx, ry, 1), float32; ``valid`` = hit in front."""
    n0, n1, n2 = (float(x) for x in R[:, 2])
    denom = n0 * rx + n1 * ry + n2
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.float32(R[:, 2] @ t) / denom
    valid = np.isfinite(lam) & (lam > 0)
    lam = np.where(valid, lam, np.float32(1e9))
    a0, a1, a2 = (float(x) for x in R[:, 0])
    b0, b1, b2 = (float(x) for x in R[:, 1])
    u = lam * (a0 * rx + a1 * ry + a2) - np.float32(R[:, 0] @ t)
    v = lam * (b0 * rx + b1 * ry + b2) - np.float32(R[:, 1] @ t)
    return u, v, valid


def _shade(u, v, valid, board, R, t, margin_mm, levels, background) -> np.ndarray:
    """Board radiance at board coordinates (u, v) blended over ``background``, float32."""
    black, white, back = (float(x) for x in levels)
    s = board.square_mm
    if u.shape[0] > 1 and u.shape[1] > 1:
        du_y, du_x = np.gradient(u)
        dv_y, dv_x = np.gradient(v)
        # Half-size of the pixel footprint's bounding box on the board; symmetric, so edges stay put.
        h_u = np.maximum(0.5 * (np.abs(du_x) + np.abs(du_y)), np.float32(1e-4))
        h_v = np.maximum(0.5 * (np.abs(dv_x) + np.abs(dv_y)), np.float32(1e-4))
    else:
        h_u = h_v = np.full(u.shape, 1e-4, np.float32)
    coverage = _interval_box(u, h_u, -s - margin_mm, board.cols * s + margin_mm)
    coverage *= _interval_box(v, h_v, -s - margin_mm, board.rows * s + margin_mm)
    coverage[~valid] = 0.0
    camera_in_board = -R.T @ t
    if camera_in_board[2] < 0:  # the printed side faces the camera (board z points away from it)
        # Black = inside the checker where both square waves agree; square (0, 0), diagonally before
        # corner 0, has both at -1. The box filter of this separable pattern is exact per axis.
        lo, hi_u, hi_v = -s, board.cols * s, board.rows * s
        checker = _interval_box(u, h_u, lo, hi_u) * _interval_box(v, h_v, lo, hi_v)
        agree = _masked_wave_box(u, h_u, s, lo, hi_u) * _masked_wave_box(v, h_v, s, lo, hi_v)
        albedo = white - (white - black) * 0.5 * (checker + agree)
    else:
        albedo = np.float32(back)
    return background + coverage * (albedo - background)


def _hit_window(u, v, valid, board: Board, margin_mm: float):
    """Pixel box around the rays that land on (or within a square of) the board; None if none do."""
    s = board.square_mm
    pad = margin_mm + 2.0 * s
    near = valid & (u > -s - pad) & (u < board.cols * s + pad) & (v > -s - pad) & (v < board.rows * s + pad)
    rows, cols = np.flatnonzero(near.any(axis=1)), np.flatnonzero(near.any(axis=0))
    if rows.size == 0:
        return None
    h, w = u.shape
    return max(cols[0] - 2, 0), min(cols[-1] + 3, w), max(rows[0] - 2, 0), min(rows[-1] + 3, h)


def _motion_kernel(length_px: float, angle_deg: float) -> np.ndarray:
    """Normalised, point-symmetric line kernel (so it blurs without moving edges)."""
    half = int(np.ceil(length_px / 2.0)) + 1
    kernel = np.zeros((2 * half + 1, 2 * half + 1), np.float64)
    steps = np.linspace(-length_px / 2.0, length_px / 2.0, 4 * half + 1)
    xs = half + steps * np.cos(np.radians(angle_deg))
    ys = half + steps * np.sin(np.radians(angle_deg))
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(kernel, (y0 + dy, x0 + dx), wgt)
    kernel = 0.5 * (kernel + kernel[::-1, ::-1])
    return (kernel / kernel.sum()).astype(np.float32)


def render_view(
    camera: CameraModel,
    board: Board,
    R_board_to_cam: np.ndarray,
    t_board_to_cam: np.ndarray,
    *,
    rng: np.random.Generator | None = None,
    blur_sigma_px: float = 0.8,
    noise_sigma: float = 2.0,
    background: np.ndarray | None = None,
    margin_mm: float | None = None,
    levels: tuple[float, float, float] = DEFAULT_LEVELS,
    motion_blur_px: float = 0.0,
    motion_angle_deg: float = 0.0,
) -> np.ndarray:
    """Render one grey image of the board seen by ``camera``.

    Parameters
    ----------
    camera : CameraModel
        Intrinsics, distortion and image size (its pose is not used).
    board : Board
        Inner corners cols x rows; square (0, 0), diagonally before corner 0, is black.
    R_board_to_cam : ndarray, shape (3, 3)
    t_board_to_cam : ndarray, shape (3,), mm
        x_cam = R x_board + t, board points as in ``Board.object_points``.
    rng : numpy Generator, optional
        Source of the image noise (required when ``noise_sigma`` > 0).
    blur_sigma_px : float
        Gaussian optical blur, px (0 = none).
    noise_sigma : float
        Additive Gaussian noise, grey levels.
    background : ndarray, shape (h, w), optional
        Scene behind the board (grey levels); uniform grey when None. Not modified.
    margin_mm : float, optional
        White paper around the squares; one square when None.
    levels : (black, white, back)
        Grey levels of the squares, the paper and the blank back of the board.
    motion_blur_px, motion_angle_deg : float
        Length and direction of an optional symmetric motion blur.

    Returns
    -------
    image : ndarray, shape (h, w), uint8
    """
    w, h = camera.image_size
    R = np.asarray(R_board_to_cam, dtype=np.float64)
    t = np.asarray(t_board_to_cam, dtype=np.float64)
    margin = board.square_mm if margin_mm is None else float(margin_mm)
    if background is None:
        image = np.full((h, w), 110.0, np.float32)
    else:
        if background.shape != (h, w):
            raise ValueError(f"background must be {(h, w)}, got {background.shape}")
        image = background.astype(np.float32)  # a copy: the caller's array is left alone
    window = _board_window(camera, board, R, t, margin)
    rx, ry = undistorted_rays(camera)
    if window == "full":  # find the board from every pixel's ray instead (cheap), then shade only there
        u, v, valid = _board_coords(rx, ry, R, t)
        window = _hit_window(u, v, valid, board, margin)
        if window is not None:
            x0, x1, y0, y1 = window
            u, v, valid = u[y0:y1, x0:x1], v[y0:y1, x0:x1], valid[y0:y1, x0:x1]
    elif window is not None:
        x0, x1, y0, y1 = window
        u, v, valid = _board_coords(rx[y0:y1, x0:x1], ry[y0:y1, x0:x1], R, t)
    if window is not None:
        image[y0:y1, x0:x1] = _shade(u, v, valid, board, R, t, margin, levels, image[y0:y1, x0:x1])
    if motion_blur_px > 0:
        image = cv2.filter2D(image, -1, _motion_kernel(motion_blur_px, motion_angle_deg), borderType=cv2.BORDER_REFLECT)
    if blur_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_sigma_px, borderType=cv2.BORDER_REFLECT)
    if noise_sigma > 0:
        if rng is None:
            raise ValueError("render_view needs an rng when noise_sigma > 0")
        noise = rng.standard_normal((h, w), dtype=np.float32)
        noise *= np.float32(noise_sigma)
        image += noise
    image += np.float32(0.5)  # round to nearest on the cast below
    np.clip(image, 0, 255, out=image)
    return image.astype(np.uint8)


def render_background(image_size: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A cluttered, deterministic scene to put behind the board.

    Parameters
    ----------
    image_size : (w, h)
    rng : numpy Generator

    Returns
    -------
    background : ndarray, shape (h, w), uint8
        A lit wall/floor gradient with boxes, panels, cables and disks of random grey, softly blurred.
    """
    w, h = image_size
    ys = np.linspace(0.0, 1.0, h, dtype=np.float32)[:, None]
    xs = np.linspace(0.0, 1.0, w, dtype=np.float32)[None, :]
    top, bottom = rng.uniform(70, 150), rng.uniform(50, 130)
    image = (top + (bottom - top) * ys + rng.uniform(-25, 25) * (xs - 0.5)).astype(np.float32)
    image = np.broadcast_to(image, (h, w)).copy()
    for _ in range(int(rng.integers(40, 70))):
        grey = float(rng.uniform(20, 235))
        kind = rng.random()
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        if kind < 0.5:
            size = rng.uniform(15, 260, size=2)
            box = cv2.boxPoints(((cx, cy), (size[0], size[1]), rng.uniform(-30, 30) if rng.random() < 0.4 else 0.0))
            cv2.fillConvexPoly(image, np.round(box * 16).astype(np.int32), grey, cv2.LINE_AA, 4)
        elif kind < 0.75:
            cv2.circle(image, (int(cx * 16), int(cy * 16)), int(rng.uniform(5, 90) * 16), grey, -1, cv2.LINE_AA, 4)
        else:
            end = (int((cx + rng.uniform(-400, 400)) * 16), int((cy + rng.uniform(-200, 200)) * 16))
            cv2.line(image, (int(cx * 16), int(cy * 16)), end, grey, int(rng.integers(1, 6)), cv2.LINE_AA, 4)
    texture = cv2.GaussianBlur(rng.standard_normal((h, w), dtype=np.float32), (0, 0), 2.0)
    image = cv2.GaussianBlur(image, (0, 0), 1.2) + 12.0 * texture
    return np.clip(image + 0.5, 0, 255).astype(np.uint8)
