"""Synthetic RGB-D truth: depth images (16-bit mm) of the board and a floor and wall, D455-like noise.

An RGB-D camera is a colour camera (`CameraModel`, the calibration's) and a depth camera with its own
intrinsics and its pose relative to the colour camera (x_depth = R x_colour + t). The depth image is ray-cast
through the depth camera's lens: z of the nearest of the board (its physical extent, squares plus the white
margin), the wall and the floor; then the sensor's errors: Gaussian depth noise whose std grows with the
square of the distance (`DepthNoise`), a depth scale error (measured = scale x true), holes where depth
jumps (mostly on the far side, the stereo shadow) and on a fraction of the board's dark squares, rounding
to whole millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.sensors.depth_label import DepthNoise, border_rectangle, pixel_rays
from cellkit.core.geometry import compose, project_points, rotvec_to_matrix

MAX_RANGE_MM = 6000.0


@dataclass(frozen=True)
class SensorErrors:
    """What a D455-like depth sensor does to the true depth.

    Parameters
    ----------
    noise : DepthNoise
    scale : float
        Measured depth = scale x true depth (a D455 is within about 2 %).
    edge_hole_fraction : float
        Of the pixels on the far side of a depth jump (> 30 mm); a third of it on the near side.
    dark_hole_fraction : float
        Of the pixels on the board's black squares (a dark, textureless print returns no match).
    dropout_fraction : float
        Of all pixels, anywhere.
    """

    noise: DepthNoise = DepthNoise(1.0)
    scale: float = 1.0
    edge_hole_fraction: float = 0.6
    dark_hole_fraction: float = 0.3
    dropout_fraction: float = 0.01


@dataclass(frozen=True)
class RGBDScene:
    """The truth of a synthetic RGB-D capture: one colour + depth camera, a board in several poses, a room.

    Attributes
    ----------
    board : Board
    margin_mm : float
        White border beyond the squares.
    colour : CameraModel
        Colour camera; its frame is the scene frame (R = I, t = 0).
    depth : CameraModel
        The true depth camera: its intrinsics and x_depth = R x_colour + t.
    nominal : CameraModel
        The depth camera as the device reports it (same intrinsics, its factory extrinsics).
    board_R, board_t : ndarray, shapes (n, 3, 3) and (n, 3)
        Board -> colour camera poses, mm.
    planes : ndarray, shape (k, 4)
        Floor and wall, n . x = d in the colour frame (n unit, d mm).
    errors : SensorErrors
    seed : int
    """

    board: Board
    margin_mm: float
    colour: CameraModel
    depth: CameraModel
    nominal: CameraModel
    board_R: np.ndarray
    board_t: np.ndarray
    planes: np.ndarray
    errors: SensorErrors
    seed: int = 0


def render_depth(scene: RGBDScene, view: int, *, camera: CameraModel | None = None,
                 rng: np.random.Generator | None = None) -> np.ndarray:
    """The depth image of one view.

    Parameters
    ----------
    scene : RGBDScene
    view : int
    camera : CameraModel, optional
        The depth camera (default ``scene.depth``; pass the colour camera for a depth image aligned to it).
    rng : numpy Generator, optional
        Noise and holes; default seeded from the scene's seed and the view.

    Returns
    -------
    ndarray, shape (h, w), uint16, mm along the depth camera's optical axis; 0 = no depth
    """
    cam = scene.depth if camera is None else camera
    rng = np.random.default_rng([scene.seed, 7, view]) if rng is None else rng
    rays = pixel_rays(cam)
    R_bd, t_bd = compose(cam.R, cam.t, scene.board_R[view], scene.board_t[view])
    normal = R_bd[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        z_board = (normal @ t_bd) / (rays @ normal)
        local = (rays * z_board[..., None] - t_bd) @ R_bd  # board-frame coordinates of each hit
    x0, y0, x1, y1 = border_rectangle(scene.board, scene.margin_mm)
    on_board = (z_board > 0) & (local[..., 0] >= x0) & (local[..., 0] <= x1) & (local[..., 1] >= y0) & (local[..., 1] <= y1)
    z = np.where(on_board, z_board, np.inf)
    for plane in scene.planes:  # the room, in the depth camera's frame: n_d = R n, d_d = d + n_d . t
        n_d = cam.R @ plane[:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            z_plane = (plane[3] + n_d @ cam.t) / (rays @ n_d)
        z = np.where((z_plane > 0) & (z_plane < z), z_plane, z)
    z = np.where(np.isfinite(z) & (z < MAX_RANGE_MM), z, np.nan)
    s = scene.board.square_mm
    squares = np.floor(local[..., :2] / s) + 1  # square (0, 0), before corner 0, is black (as rendered)
    inside = (local[..., 0] >= -s) & (local[..., 0] < scene.board.cols * s) & (local[..., 1] >= -s) & \
        (local[..., 1] < scene.board.rows * s)
    with np.errstate(invalid="ignore"):
        dark = on_board & (z == z_board) & inside & (np.nansum(squares, axis=-1) % 2 == 0)
    e = scene.errors
    holes = (dark & (rng.random(z.shape) < e.dark_hole_fraction)) | (rng.random(z.shape) < e.dropout_fraction)
    holes |= _edge_holes(z, e.edge_hole_fraction, rng)
    sigma = e.noise.sigma_at_1m_mm * (np.nan_to_num(z) / 1000.0) ** 2  # the rounding below adds the quantisation
    measured = e.scale * (z + rng.normal(size=z.shape) * sigma)
    measured = np.where(holes | ~np.isfinite(measured), 0.0, np.round(measured))
    return np.clip(measured, 0, 65535).astype(np.uint16)


def _edge_holes(z: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Pixels beside a depth jump (> 30 mm) that lose their depth: ``fraction`` of the far side, a third of it near."""
    filled = np.nan_to_num(z, nan=MAX_RANGE_MM)
    far, near = np.zeros(z.shape, bool), np.zeros(z.shape, bool)
    for axis in (0, 1):
        for shift in (1, -1):
            other = np.roll(filled, shift, axis=axis)
            far |= filled - other > 30.0
            near |= other - filled > 30.0
    p = np.where(far, fraction, np.where(near, fraction / 3.0, 0.0))
    return rng.random(z.shape) < p


def _board_poses(board: Board, margin_mm: float, colour: CameraModel, depth: CameraModel, n: int,
                 distance_mm: tuple[float, float], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Board -> colour poses, tilted 10-40 deg about varied axes, whole in both images."""
    x0, y0, x1, y1 = border_rectangle(board, margin_mm)
    outline = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], float)
    centre = outline.mean(axis=0)
    Rs, ts = [], []
    while len(Rs) < n:
        axis = rng.normal(size=3)
        axis[2] = 0.0
        tilt = rotvec_to_matrix(axis / np.linalg.norm(axis) * np.radians(rng.uniform(10.0, 40.0)))
        R = tilt @ rotvec_to_matrix(np.array([0.0, 0.0, rng.uniform(-0.5, 0.5)]))
        distance = rng.uniform(*distance_mm)
        where = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), 1.0]) * distance
        t = where - R @ centre
        ok = True
        for cam in (colour, depth):
            R_c, t_c = compose(cam.R, cam.t, R, t)
            px = project_points(outline, cam.K, cam.dist, R_c, t_c, cam.model)
            w, h = cam.image_size
            ok &= bool(np.isfinite(px).all() and (px > 3).all() and (px[:, 0] < w - 4).all() and (px[:, 1] < h - 4).all())
        if ok:
            Rs.append(R)
            ts.append(t)
    return np.array(Rs), np.array(ts)


def _lens(size: tuple[int, int], hfov: float, vfov: float, k1: float, rng: np.random.Generator):
    """K (3, 3) of a ``hfov`` x ``vfov`` deg camera of ``size`` px, principal point up to size / 400 off centre, and dist."""
    w, h = size
    fx, fy = w / 2 / np.tan(np.radians(hfov / 2)), h / 2 / np.tan(np.radians(vfov / 2))
    K = np.array([[fx, 0, w / 2 - 0.5 + rng.uniform(-1, 1) * w / 400], [0, fy, h / 2 - 0.5 + rng.uniform(-1, 1) * h / 400],
                  [0, 0, 1]])
    return K, np.array([k1, 0.0, 0.0, 0.0, 0.0])


def d455_depth_camera(colour: CameraModel, depth_size: tuple[int, int], nominal_error: tuple[float, float],
                      rng: np.random.Generator) -> tuple[CameraModel, CameraModel]:
    """The depth camera of a D455-like RGB-D camera beside the colour camera ``colour``: truth and as the device says.

    Parameters
    ----------
    colour : CameraModel
        Its name is given to both results (their poses are relative to it).
    depth_size : (int, int)
        (width, height) px of the depth image; 87 x 58 deg whatever the size.
    nominal_error : (float, float)
        How far the device's extrinsics are from the truth: degrees, mm (random directions).
    rng : numpy Generator

    Returns
    -------
    depth, nominal : CameraModel
        Same intrinsics; poses x_depth = R x_colour + t (mm): the truth, some 59 mm to the colour camera's left
        (within 0.3 deg and 0.5 mm per axis of it), and the device's.
    """
    # D455: the depth frame is the left imager's, the colour imager some 59 mm to its right... so x_colour ~ x_depth + 59
    R_true = rotvec_to_matrix(rng.normal(size=3) * np.radians(0.3))
    t_true = np.array([-59.0, 0.0, 0.0]) + rng.normal(size=3) * np.array([0.5, 0.5, 0.5])
    K_d, dist_d = _lens(depth_size, 87.0, 58.0, 0.0, rng)
    depth = CameraModel(colour.name, tuple(depth_size), K_d, dist_d, R_true, t_true)
    axis = rng.normal(size=3)
    R_nom = rotvec_to_matrix(axis / np.linalg.norm(axis) * np.radians(nominal_error[0])) @ R_true
    shift = rng.normal(size=3)
    t_nom = t_true + shift / np.linalg.norm(shift) * nominal_error[1]
    nominal = CameraModel(colour.name, tuple(depth_size), K_d, dist_d, R_nom, t_nom)
    return depth, nominal


def synthesize_rgbd(seed: int = 0, n_views: int = 6, *, depth_size: tuple[int, int] = (848, 480),
                    colour_size: tuple[int, int] = (1280, 720), board: Board | None = None, margin_mm: float = 30.0,
                    errors: SensorErrors | None = None, nominal_error: tuple[float, float] = (0.6, 4.0),
                    distance_mm: tuple[float, float] = (800.0, 2000.0)) -> RGBDScene:
    """A D455-like RGB-D camera in front of a wall above a floor, and a board in ``n_views`` poses.

    Parameters
    ----------
    seed : int
    n_views : int
    depth_size, colour_size : (int, int)
        (width, height) px; the depth camera sees 87 x 58 deg, the colour camera 90 x 59 deg (D455), whatever the size.
    board : Board, optional
        Default 7 x 4 inner corners, 60 mm squares (a depth camera needs a large board).
    margin_mm : float
    errors : SensorErrors, optional
        Default: D455-like, 1 mm at 1 m, and a depth scale drawn in 1 +- (0.3-0.8) %.
    nominal_error : (float, float)
        How far the device's reported extrinsics are from the truth: degrees, mm.
    distance_mm : (float, float)
        Range of the board's distance from the camera.

    Returns
    -------
    RGBDScene
    """
    rng = np.random.default_rng([seed, 8])
    board = board or Board(7, 4, 60.0)
    if errors is None:
        errors = SensorErrors(scale=1.0 + rng.choice([-1.0, 1.0]) * rng.uniform(0.003, 0.008))

    colour = CameraModel("rgbd", tuple(colour_size), *_lens(colour_size, 90.0, 59.0, -0.05, rng))
    depth, nominal = d455_depth_camera(colour, depth_size, nominal_error, rng)
    board_R, board_t = _board_poses(board, margin_mm, colour, depth, n_views, distance_mm, rng)
    # a wall 2.6 m ahead, slightly turned, and the floor 0.9 m below the camera (y down)
    wall_n = rotvec_to_matrix(np.array([0.0, 0.15, 0.0])) @ np.array([0.0, 0.0, 1.0])
    planes = np.array([[*wall_n, 2600.0], [0.0, 1.0, 0.0, 900.0]])
    return RGBDScene(board, margin_mm, colour, depth, nominal, board_R, board_t, planes, errors, seed)


# The synthetic cell's room in its table frame (z up, mm): the floor 0.8 m below the table top, a wall 2.6 m away.
ROOM_PLANES = np.array([[0.0, 0.0, 1.0, -800.0], [0.0, 1.0, 0.0, 2600.0]])


def cell_rgbd_scene(cell, camera_index: int, depth_size: tuple[int, int], *,
                    nominal_error: tuple[float, float] = (0.6, 4.0)) -> RGBDScene:
    """One camera of a synthetic cell as an RGB-D camera: its D455-like depth camera and every set's board pose.

    Parameters
    ----------
    cell : cellkit.core.synth.cell.SynthCell
    camera_index : int
    depth_size : (int, int)
        (width, height) px of the depth image.
    nominal_error : (float, float)
        The device's extrinsics' error: degrees, mm.

    Returns
    -------
    RGBDScene
        Colour camera = the cell's camera (its frame the scene's), board poses = one per set (board -> colour, mm),
        planes = `ROOM_PLANES` in the colour frame, a depth scale drawn in 1 +- (0.3-0.8) %; render view ``s`` with
        `render_depth` for set ``s``. Deterministic from the cell's seed and ``camera_index``.
    """
    from cellkit.core.synth.cell import board_to_camera

    camera = cell.cameras[camera_index]
    rng = np.random.default_rng([cell.seed, 10, camera_index])
    errors = SensorErrors(scale=1.0 + rng.choice([-1.0, 1.0]) * rng.uniform(0.003, 0.008))
    colour = CameraModel(camera.name, camera.image_size, camera.K, camera.dist, model=camera.model)
    depth, nominal = d455_depth_camera(colour, depth_size, nominal_error, rng)
    poses = [board_to_camera(cell, s, camera_index) for s in range(len(cell.sets))]
    n_c = ROOM_PLANES[:, :3] @ camera.R.T  # n . x_world = d -> (R n) . x_cam = d + (R n) . t
    planes = np.column_stack([n_c, ROOM_PLANES[:, 3] + n_c @ camera.t])
    board_R = np.array([R for R, _ in poses]).reshape(-1, 3, 3)
    board_t = np.array([t for _, t in poses]).reshape(-1, 3)
    return RGBDScene(cell.board, cell.margin_mm, colour, depth, nominal, board_R, board_t, planes, errors, cell.seed)
