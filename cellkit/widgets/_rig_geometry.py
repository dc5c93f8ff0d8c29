"""Pure numpy geometry behind `RigView3D`: frustum corners, board outlines, the frustum size that suits
the rig, the rig's "up", the floor under the board cloud and where the camera names go (mm, world frame)."""

from __future__ import annotations

import numpy as np

FRUSTUM_FRACTION = 0.18  # frustum depth / median nearest-neighbour distance between camera centres


def frustum_points(camera, depth_mm: float) -> np.ndarray:
    """World coordinates (5, 3), mm, of a camera centre and its image corners pushed to ``depth_mm``."""
    w, h = camera.image_size
    pix = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    if getattr(camera, "model", "radtan") != "radtan":
        # a wide-angle lens sees far wider than its K alone says: the corner rays through the lens model
        # (kept as pinhole where the model cannot be inverted there)
        ideal = camera.undistort(pix)
        pix = np.where(np.isfinite(ideal), ideal, pix)
    rays = np.linalg.solve(camera.K, np.c_[pix, np.ones(4)].T).T  # z = 1 in the camera frame
    cam_pts = np.vstack([np.zeros(3), rays * depth_mm])
    return (cam_pts - camera.t) @ camera.R  # R^T (x_cam - t), row-wise


def board_outline(board, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World corners (4, 3), mm, of the board's outer squares for a board -> world pose."""
    s = board.square_mm
    corners = np.array([[-s, -s, 0], [board.cols * s, -s, 0], [board.cols * s, board.rows * s, 0],
                        [-s, board.rows * s, 0]])
    return corners @ R.T + t


def frustum_depth(centers: np.ndarray, fraction: float = FRUSTUM_FRACTION, fallback_mm: float = 100.0) -> float:
    """Frustum depth that keeps neighbouring cameras apart: ``fraction`` of the median distance from each
    camera centre to its nearest neighbour.

    Parameters
    ----------
    centers : ndarray, shape (N, 3), mm
        Camera centres.
    fraction : float
        Depth as a fraction of the median nearest-neighbour distance (0.18: neighbouring frusta, even
        pointed at each other, stay far apart; never more than that fraction of the rig's diameter).
    fallback_mm : float
        Depth when there are fewer than two distinct centres.

    Returns
    -------
    depth : float, mm
    """
    c = np.asarray(centers, dtype=float).reshape(-1, 3)
    if len(c) < 2:
        return float(fallback_mm)
    d = np.linalg.norm(c[:, None] - c[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    nearest = d.min(axis=1)
    nearest = nearest[nearest > 0]
    if nearest.size == 0:
        return float(fallback_mm)
    return float(fraction * np.median(nearest))


def rig_up(rotations: np.ndarray) -> np.ndarray:
    """Unit "up" (3,) of the rig in the world frame: the mean of the cameras' up axes (-y of each image).

    Parameters
    ----------
    rotations : ndarray, shape (N, 3, 3)
        World -> camera rotations. Cameras mounted upright around a scene (pitched down at it, any
        azimuth) average to the vertical; a lone or degenerate set falls back to the first camera's up.
    """
    R = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
    ups = -R[:, 1, :]  # the camera's -y axis in world coordinates
    mean = ups.mean(axis=0)
    norm = np.linalg.norm(mean)
    return mean / norm if norm > 0.3 else ups[0] / np.linalg.norm(ups[0])


def _plane_axes(up: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit axes (3,) spanning the plane normal to ``up``, the first along the points' main spread."""
    helper = np.eye(3)[np.argmin(np.abs(up))]
    a = np.cross(up, helper)
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    flat = np.c_[points @ a, points @ b]
    flat = flat - flat.mean(axis=0)
    if len(flat) > 1 and np.ptp(flat, axis=0).max() > 0:
        _, _, vt = np.linalg.svd(flat, full_matrices=False)
        a, b = vt[0, 0] * a + vt[0, 1] * b, vt[1, 0] * a + vt[1, 1] * b
    return a, np.cross(up, a)


def floor_rectangle(points: np.ndarray, up: np.ndarray, margin: float = 0.08) -> np.ndarray:
    """Corners (4, 3), mm, of a rectangle normal to ``up`` under ``points``, spanning their footprint.

    Parameters
    ----------
    points : ndarray, shape (n, 3), mm
        E.g. the corners of every board pose (NaN rows are ignored).
    up : ndarray, shape (3,)
        The rig's up (unit).
    margin : float
        Extra size on every side, as a fraction of the longer side.

    Returns
    -------
    corners : ndarray, shape (4, 3), mm
        In order around the rectangle, at the height of the lowest point; aligned with the footprint's
        main spread. Every point projects (along ``up``) inside it.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) == 0:
        raise ValueError("floor_rectangle needs at least one finite point")
    up = np.asarray(up, dtype=float) / np.linalg.norm(up)
    a, b = _plane_axes(up, p)
    u, v, h = p @ a, p @ b, (p @ up).min()
    pad = margin * max(np.ptp(u), np.ptp(v), 1.0)
    (u0, u1), (v0, v1) = (u.min() - pad, u.max() + pad), (v.min() - pad, v.max() + pad)
    uv = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]])
    return uv[:, :1] * a + uv[:, 1:] * b + h * up


def convex_footprint(points: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Convex hull (m, 3), mm, of ``points`` projected along ``up`` onto the plane of the lowest point,
    counter-clockwise seen from above (for a rig known by its cameras only)."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    up = np.asarray(up, dtype=float) / np.linalg.norm(up)
    a, b = _plane_axes(up, p)
    uv = np.unique(np.round(np.c_[p @ a, p @ b], 6), axis=0)  # sorted by u, then v
    h = (p @ up).min()

    def half(pts):
        out: list[np.ndarray] = []
        for q in pts:
            while len(out) >= 2 and _turn(out[-2], out[-1], q) <= 0:
                out.pop()
            out.append(q)
        return out[:-1]

    hull = np.array(half(uv) + half(uv[::-1])) if len(uv) > 2 else uv
    return hull[:, :1] * a + hull[:, 1:] * b + h * up


def _turn(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """z of the cross product (a - o) x (b - o) of 2-D points: > 0 for a left turn."""
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def nice_step(length_mm: float, cells: int = 6) -> float:
    """A round grid step (1, 2 or 5 x 10^k mm) that cuts ``length_mm`` into about ``cells`` cells."""
    raw = max(float(length_mm), 1e-9) / cells
    k = np.floor(np.log10(raw))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10 ** k >= raw:
            return float(m * 10 ** k)
    return float(10 ** (k + 1))


def view_axes(up: np.ndarray, toward_eye: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) whose columns are the screen's right, up and out-of-screen axes for a view from
    direction ``toward_eye`` (focal point -> eye) with ``up`` kept upright: text drawn in its local x-y
    plane reads left to right, upright, facing that view."""
    n = np.asarray(toward_eye, dtype=float) / np.linalg.norm(toward_eye)
    u = np.asarray(up, dtype=float) - (np.dot(up, n)) * n
    u /= np.linalg.norm(u)
    return np.stack([np.cross(u, n), u, n], axis=1)
