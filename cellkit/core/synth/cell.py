"""Deterministic synthetic calibration cell: a six-camera rig around a table and a hand-carried board.

World frame = table frame: origin at the centre of the table top, z up, millimetres. The rig follows
the seed's cell (six RealSense D455 at two heights, 1280 x 720); a person walks around the table holding
a 7 x 4 board (25 mm squares) towards one camera or between two neighbours, so each synchronised set is
seen by some cameras and not others (blank back, out of frame, too oblique, or small and far).
The board is held still while a set is captured; only the capture times jitter (up to +-20 ms).
Render the views with `cellkit.core.synth.render.render_view`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.geometry import compose, project_points, rotvec_to_matrix
from cellkit.core.lens import fold_radius
from cellkit.core.calib.observations import Observations
from cellkit.core.synth.render import board_outline
from cellkit.core.synth.rig import default_rig

SET_SPACING_MS = 500
FIRST_SET_MS = 1000
JITTER_MS = 20
MISSED_CAPTURE_PROBABILITY = 0.03


@dataclass(frozen=True)
class SynthSet:
    """One synchronised set: where the board was and when each camera captured it.

    Parameters
    ----------
    index : int
    time_ms : int
        Nominal time of the set.
    R : ndarray, shape (3, 3)
    t : ndarray, shape (3,), mm
        Board -> world pose: x_world = R x_board + t.
    capture_ms : tuple of (int or None)
        Per camera, the actual (jittered) capture time; None when that camera missed the set.
    """

    index: int
    time_ms: int
    R: np.ndarray
    t: np.ndarray
    capture_ms: tuple


@dataclass(frozen=True)
class Closeup:
    """A close-up capture for intrinsics: board -> camera pose (x_cam = R x_board + t, mm)."""

    R: np.ndarray
    t: np.ndarray


@dataclass(frozen=True)
class SynthCell:
    """The ground truth of a synthetic session.

    Parameters
    ----------
    board : Board
    cameras : tuple of CameraModel
        True intrinsics and world -> camera poses (world = table frame).
    sets : tuple of SynthSet
    closeups : tuple of tuple of Closeup
        Per camera (same order as ``cameras``), its close-up captures.
    margin_mm : float
        White paper around the squares.
    blur_sigma_px, noise_sigma : float
        Gaussian optical blur (px) and additive noise (grey levels) used when rendering.
    seed : int
    """

    board: Board
    cameras: tuple[CameraModel, ...]
    sets: tuple[SynthSet, ...]
    closeups: tuple[tuple[Closeup, ...], ...]
    margin_mm: float = 25.0
    blur_sigma_px: float = 1.0
    noise_sigma: float = 2.0
    seed: int = 0


@dataclass(frozen=True)
class ViewTruth:
    """What one camera sees of the board in one view.

    Attributes
    ----------
    corners : ndarray, shape (n_corners, 2)
        True pixel position of every inner corner (NaN behind the camera), board order.
    facing : bool
        The printed side faces the camera.
    in_frame : bool
        The whole checker (all squares) lies inside the image with the margin.
    view_angle_deg : float
        Angle between the board normal and the ray to the board centre.
    square_px : float
        Smallest distance between neighbouring corners, px.
    visible : bool
        facing, in_frame, view angle below the limit and squares not too small: a detector should find it.
    """

    corners: np.ndarray
    facing: bool
    in_frame: bool
    view_angle_deg: float
    square_px: float
    visible: bool


def _board_axes(normal_back: np.ndarray, in_plane_rad: float) -> np.ndarray:
    """Board -> world rotation whose z axis is ``normal_back`` (the back side), x roughly horizontal."""
    z = normal_back / np.linalg.norm(normal_back)
    ref = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    return R @ rotvec_to_matrix(np.array([0.0, 0.0, in_plane_rad]))


def _tilted(direction: np.ndarray, max_rad: float, rng: np.random.Generator) -> np.ndarray:
    """``direction`` turned by up to ``max_rad`` about a random perpendicular axis."""
    axis = np.cross(direction, rng.normal(size=3))
    axis /= np.linalg.norm(axis)
    return rotvec_to_matrix(axis * rng.uniform(0.0, max_rad)) @ direction


def _board_center_local(board: Board) -> np.ndarray:
    return np.array([(board.cols - 1) * board.square_mm / 2.0, (board.rows - 1) * board.square_mm / 2.0, 0.0])


def _trajectory(board: Board, cameras: tuple[CameraModel, ...], n_sets: int, seed: int) -> tuple[SynthSet, ...]:
    rng = np.random.default_rng([seed, 1])
    centers = np.array([c.center for c in cameras])
    order = np.argsort(np.arctan2(centers[:, 1], centers[:, 0]))
    phase = rng.uniform(0, 2 * np.pi)
    sets = []
    for s in range(n_sets):  # draws in a fixed order per set, so a shorter trajectory is a prefix
        walk = phase + 2.0 * np.pi * s / 37.0 + rng.uniform(-0.15, 0.15)
        reach = rng.uniform(0.2, 1.5)  # from over the table centre to beyond its edge, near the cameras
        center = np.array([900.0 * reach * np.cos(walk), 650.0 * reach * np.sin(walk), rng.uniform(50.0, 950.0)])
        pick = rng.random()
        k = int(rng.integers(len(cameras)))
        near, neighbour = order[k], order[(k + 1) % len(cameras)]  # neighbours by azimuth
        if rng.random() < 0.4:  # the person steps up to camera `near` and shows it the board from close by
            inward = -centers[near] * np.array([1.0, 1.0, 0.0])
            center = centers[near] + inward / np.linalg.norm(inward) * rng.uniform(600.0, 1300.0)
            center[2] = rng.uniform(50.0, 950.0)
        if pick < 0.75:  # between two neighbouring cameras: both see it
            target = 0.5 * (centers[near] + centers[neighbour])
        elif pick < 0.95:
            target = centers[near]
        else:  # towards nobody in particular
            target = center + rng.normal(size=3) * 1000.0
        facing = _tilted((target - center) / np.linalg.norm(target - center), np.radians(15.0), rng)
        in_plane = rng.uniform(-0.6, 0.6) + (np.pi / 2 if rng.random() < 0.15 else 0.0)
        R = _board_axes(-facing, in_plane)
        t = center - R @ _board_center_local(board)
        time_ms = FIRST_SET_MS + SET_SPACING_MS * s
        jitter = rng.integers(-JITTER_MS, JITTER_MS + 1, size=len(cameras))
        missed = rng.random(len(cameras)) < MISSED_CAPTURE_PROBABILITY
        capture = tuple(None if m else int(time_ms + j) for m, j in zip(missed, jitter))
        sets.append(SynthSet(s, time_ms, R, t, capture))
    return tuple(sets)


def _closeups(board: Board, camera: CameraModel, n: int, seed: int, index: int) -> tuple[Closeup, ...]:
    rng = np.random.default_rng([seed, 2, index])
    w, h = camera.image_size
    anchors = [(-1, -1), (1, 1), (1, -1), (-1, 1), (0, 0), (0, -1), (1, 0), (0, 1), (-1, 0)]
    found = []
    for i in range(n):
        ax, ay = anchors[i % len(anchors)]
        pulls = np.array([0.85 * 0.97**attempt for attempt in range(80)])
        targets = np.stack([w / 2 + ax * pulls * w / 2, h / 2 + ay * pulls * h / 2], axis=1)
        ideal = targets if camera.model == "radtan" else camera.undistort(targets)  # the ray of each pixel
        for attempt in range(80):  # redraw, sliding towards the image centre, until the whole checker fits
            depth = rng.uniform(260.0, 520.0)
            tilt_axis = rng.normal(size=2)
            tilt = np.append(tilt_axis / np.linalg.norm(tilt_axis), 0.0) * np.radians(rng.uniform(25.0, 50.0))
            spin = rng.uniform(-0.7, 0.7) + (np.pi / 2 if rng.random() < 0.25 else 0.0)
            R = rotvec_to_matrix(tilt) @ rotvec_to_matrix(np.array([0.0, 0.0, spin]))
            ray = np.linalg.solve(camera.K, np.append(ideal[attempt], 1.0))
            t = ray * depth - R @ _board_center_local(board)
            if view_truth(camera, board, R, t, margin_px=6.0, max_angle_deg=55.0).visible:
                break
        else:
            raise AssertionError("no close-up pose fits the image")  # cannot happen for lens-like cameras
        found.append(Closeup(R, t))
    return tuple(found)


def synthesize_cell(seed: int = 0, n_sets: int = 60, n_closeups: int = 12, n_cameras: int = 6,
                    lens: str = "radtan", board: Board | None = None) -> SynthCell:
    """The full ground truth of a synthetic session, deterministic from ``seed``.

    Parameters
    ----------
    seed : int
    n_sets : int
        Synchronised sets, 500 ms apart (the first ``k`` sets do not depend on ``n_sets``).
    n_closeups : int
        Close-up captures per camera (board 0.26-0.52 m away, tilted 25-50 deg, reaching the image corners).
    n_cameras : int
    lens : {"radtan", "rational", "fisheye"}
        The lens of every camera (`default_rig`).
    board : Board, optional
        7 x 4 inner corners, 25 mm squares by default (wide-angle lenses see that board small: a
        larger one keeps the far sets visible).

    Returns
    -------
    SynthCell
    """
    board = board or Board(7, 4, 25.0)
    cameras = default_rig(n_cameras, seed, lens)
    cell_sets = _trajectory(board, cameras, n_sets, seed)
    closeups = tuple(_closeups(board, cam, n_closeups, seed, i) for i, cam in enumerate(cameras))
    return SynthCell(board, cameras, cell_sets, closeups, seed=seed)


def board_to_camera(cell: SynthCell, set_index: int, camera_index: int) -> tuple[np.ndarray, np.ndarray]:
    """Board -> camera pose (R (3, 3), t (3,) mm) of one camera in one set."""
    cam, s = cell.cameras[camera_index], cell.sets[set_index]
    return compose(cam.R, cam.t, s.R, s.t)


def view_truth(
    camera: CameraModel,
    board: Board,
    R_board_to_cam: np.ndarray,
    t_board_to_cam: np.ndarray,
    *,
    margin_px: float = 2.0,
    max_angle_deg: float = 60.0,
    min_square_px: float = 4.0,
) -> ViewTruth:
    """True corners of one view and whether the whole board is visible in it.

    Parameters
    ----------
    camera : CameraModel
        Intrinsics and image size (its pose is not used).
    board : Board
    R_board_to_cam : ndarray, shape (3, 3)
    t_board_to_cam : ndarray, shape (3,), mm
    margin_px : float
        How far inside the image the outline of the squares must stay.
    max_angle_deg : float
        Views more oblique than this do not count as visible.
    min_square_px : float
        Views whose corners are closer together than this do not count as visible.

    Returns
    -------
    ViewTruth
    """
    R, t = np.asarray(R_board_to_cam, float), np.asarray(t_board_to_cam, float)
    corners = project_points(board.object_points(), camera.K, camera.dist, R, t, camera.model)
    outline = board_outline(board)
    outline_cam = outline @ R.T + t
    w, h = camera.image_size
    z = np.maximum(outline_cam[:, 2], 1e-9)
    # Only trust the distortion polynomial near the image (it folds back far outside it).
    if camera.model == "radtan":
        near_image = (outline_cam[:, 2] > 1.0).all() and (np.abs(outline_cam[:, 0] / z) < 1.6 * w / camera.K[0, 0]).all() \
            and (np.abs(outline_cam[:, 1] / z) < 1.6 * h / camera.K[1, 1]).all()
    else:  # wide-angle models are checked up to their fold
        near_image = (outline_cam[:, 2] > 1.0).all() and \
            (np.hypot(outline_cam[:, 0] / z, outline_cam[:, 1] / z) < fold_radius(camera.dist, camera.model)).all()
    px = project_points(outline, camera.K, camera.dist, R, t, camera.model)
    in_frame = bool(near_image and ((px >= margin_px) & (px <= np.array([w, h]) - 1 - margin_px)).all())
    facing = bool((-R.T @ t)[2] < 0)
    center = R @ _board_center_local(board) + t
    cos_angle = abs(R[:, 2] @ center) / np.linalg.norm(center)
    angle = float(np.degrees(np.arccos(np.clip(cos_angle, -1.0, 1.0))))
    grid = corners.reshape(board.rows, board.cols, 2)
    spacing = np.concatenate([
        np.linalg.norm(np.diff(grid, axis=1), axis=-1).ravel(),
        np.linalg.norm(np.diff(grid, axis=0), axis=-1).ravel(),
    ])
    square_px = float(np.nanmin(spacing)) if np.isfinite(spacing).any() else float("nan")
    visible = in_frame and facing and angle <= max_angle_deg and square_px >= min_square_px
    return ViewTruth(corners, facing, in_frame, angle, square_px, bool(visible))


def true_observations(cell: SynthCell) -> Observations:
    """Error-free observations of the cell: true corners of every captured, visible view.

    Returns
    -------
    Observations
        corners (n_cameras, n_sets, n_corners, 2), NaN where the camera missed the set or the board was
        not visible; ``closeups`` {camera name: (n_closeups, n_corners, 2)}; set times are the nominal ones.
    """
    n_cam, n_sets, n_pts = len(cell.cameras), len(cell.sets), cell.board.n_corners
    corners = np.full((n_cam, n_sets, n_pts, 2), np.nan)
    for s, cell_set in enumerate(cell.sets):
        for c, cam in enumerate(cell.cameras):
            if cell_set.capture_ms[c] is None:
                continue
            truth = view_truth(cam, cell.board, *board_to_camera(cell, s, c))
            if truth.visible:
                corners[c, s] = truth.corners
    closeups = {
        cam.name: np.array([view_truth(cam, cell.board, v.R, v.t).corners for v in views]).reshape(-1, n_pts, 2)
        for cam, views in zip(cell.cameras, cell.closeups)
    }
    return Observations(
        cameras=tuple(c.name for c in cell.cameras),
        image_sizes=tuple(c.image_size for c in cell.cameras),
        corners=corners,
        set_times_ms=np.array([s.time_ms for s in cell.sets], dtype=np.float64),
        closeups=closeups,
    )


def truth_in_reference_frame(cameras: tuple[CameraModel, ...], reference_index: int = 0) -> tuple[CameraModel, ...]:
    """Re-express true camera poses in the frame of camera ``reference_index`` (a calibration's world).

    Parameters
    ----------
    cameras : tuple of CameraModel
        World -> camera poses in any common frame (e.g. the table frame).
    reference_index : int

    Returns
    -------
    tuple of CameraModel
        Same intrinsics; R_i' = R_i R_ref^T, t_i' = t_i - R_i' t_ref, so the reference has R = I, t = 0.
    """
    ref = cameras[reference_index]
    out = []
    for cam in cameras:
        R = cam.R @ ref.R.T
        out.append(CameraModel(cam.name, cam.image_size, cam.K, cam.dist, R, cam.t - R @ ref.t, cam.rms_px, cam.n_views,
                               model=cam.model))
    return tuple(out)
