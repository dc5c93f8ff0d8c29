"""The renderer draws the board exactly where the projection model says it is."""

import cv2
import numpy as np
import pytest

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.geometry import distort_normalized, project_points, rotvec_to_matrix
from cellkit.core.synth.render import DEFAULT_LEVELS, render_background, render_view, undistorted_rays
from cellkit.core.synth.cell import board_to_camera, synthesize_cell, view_truth

BOARD = Board(7, 4, 25.0)
CAMERA = CameraModel(
    "c", (1280, 720), np.array([[641.0, 0.0, 648.0], [0.0, 639.5, 361.0], [0.0, 0.0, 1.0]]),
    np.array([-0.055, 0.045, 4e-4, -3e-4, 0.0]),
)
TILTED = rotvec_to_matrix(np.array([0.35, -0.45, 0.25]))
BLACK, WHITE, BACK = DEFAULT_LEVELS


def _sample(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bilinear sample of ``image`` at (x, y) pixel points."""
    maps = points.astype(np.float32).reshape(-1, 1, 2)
    return cv2.remap(image.astype(np.float32), maps[..., 0], maps[..., 1], cv2.INTER_LINEAR).ravel()


def test_rays_map_back_onto_their_pixels():
    rx, ry = undistorted_rays(CAMERA)
    assert rx.shape == ry.shape == (720, 1280)
    xd = distort_normalized(np.stack([rx, ry], axis=-1).astype(np.float64), CAMERA.dist)
    u = CAMERA.K[0, 0] * xd[..., 0] + CAMERA.K[0, 2]
    v = CAMERA.K[1, 1] * xd[..., 1] + CAMERA.K[1, 2]
    assert np.abs(u - np.arange(1280)[None, :]).max() < 1e-3
    assert np.abs(v - np.arange(720)[:, None]).max() < 1e-3


def test_square_before_corner_zero_is_black():
    t = np.array([-60.0, -40.0, 650.0])
    image = render_view(CAMERA, BOARD, TILTED, t, noise_sigma=0.0, blur_sigma_px=0.0)
    s = BOARD.square_mm
    centres = np.array([[-s / 2, -s / 2, 0], [s / 2, -s / 2, 0], [s / 2, s / 2, 0], [-s / 2, s / 2, 0]])
    values = _sample(image, project_points(centres, CAMERA.K, CAMERA.dist, TILTED, t))
    assert values[0] == pytest.approx(BLACK, abs=2)  # square (0, 0)
    assert values[1] == pytest.approx(WHITE, abs=2)
    assert values[2] == pytest.approx(BLACK, abs=2)
    assert values[3] == pytest.approx(WHITE, abs=2)


def _edge_offsets_px(image: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Signed distance (px) from each projected inner square edge (inside the image) to where the image
    crosses mid-grey."""
    s = BOARD.square_mm
    points, normals = [], []
    for k in range(BOARD.cols):  # edges u = k s, halfway along each square side
        for j in range(BOARD.rows + 1):
            points.append([k * s, (j - 0.5) * s, 0.0])
            normals.append([1.0, 0.0, 0.0])
    for j in range(BOARD.rows):
        for k in range(BOARD.cols + 1):
            points.append([(k - 0.5) * s, j * s, 0.0])
            normals.append([0.0, 1.0, 0.0])
    points, normals = np.array(points), np.array(normals)
    at = project_points(points, CAMERA.K, CAMERA.dist, R, t)
    inside = (at >= 4).all(axis=1) & (at < np.array(CAMERA.image_size) - 5).all(axis=1)
    points, normals, at = points[inside], normals[inside], at[inside]
    ahead = project_points(points + 0.5 * normals, CAMERA.K, CAMERA.dist, R, t)
    direction = (ahead - at) / np.linalg.norm(ahead - at, axis=1, keepdims=True)
    value = _sample(image, at)
    slope = (_sample(image, at + 0.5 * direction) - _sample(image, at - 0.5 * direction)) / 1.0
    return (0.5 * (BLACK + WHITE) - value) / slope


def test_checker_edges_lie_where_the_projection_says():
    t = np.array([-60.0, -40.0, 650.0])
    image = render_view(CAMERA, BOARD, TILTED, t, noise_sigma=0.0, blur_sigma_px=2.0)
    offsets = _edge_offsets_px(image, TILTED, t)
    assert np.abs(offsets).max() < 0.02
    # The same check sees a board moved by a quarter of a pixel.
    moved = t + np.array([0.25 * t[2] / CAMERA.K[0, 0], 0.0, 0.0])
    assert np.abs(_edge_offsets_px(image, TILTED, moved)).max() > 0.15


def test_edges_stay_put_on_a_close_board_running_out_of_the_image():
    R = rotvec_to_matrix(np.array([0.0, 0.5, 0.0]))
    t = np.array([150.0, -50.0, 260.0])  # its far side lies well beyond the field of view
    image = render_view(CAMERA, BOARD, R, t, noise_sigma=0.0, blur_sigma_px=2.0)
    offsets = _edge_offsets_px(image, R, t)
    assert 10 < offsets.size < 66  # some edges in view, some not
    assert np.abs(offsets).max() < 0.02


def _refined_corner_errors(image: np.ndarray, truth) -> np.ndarray:
    # Search a crop around the board only, to keep the test fast; the refinement runs on the full image.
    pad = 3 * truth.square_px
    x0, y0 = np.maximum(np.floor(truth.corners.min(axis=0) - pad).astype(int), 0)
    x1, y1 = np.ceil(truth.corners.max(axis=0) + pad).astype(int)
    flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    found, corners = cv2.findChessboardCornersSB(np.ascontiguousarray(image[y0:y1, x0:x1]), BOARD.pattern_size, flags=flags)
    assert found
    corners = corners.reshape(-1, 2) + np.array([x0, y0], np.float32)
    if np.abs(corners[::-1] - truth.corners).max() < np.abs(corners - truth.corners).max():
        corners = corners[::-1]  # OpenCV's order may start at either end; the truth's is fixed
    half = int(np.clip(round(0.4 * truth.square_px), 2, 11))
    refined = cv2.cornerSubPix(
        image, corners.reshape(-1, 1, 2).astype(np.float32), (half, half), (-1, -1),
        (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4),
    ).reshape(-1, 2)
    return np.linalg.norm(refined - truth.corners, axis=1)


def test_noiseless_render_corners_match_the_true_corners():
    cell = synthesize_cell(seed=1, n_sets=30, n_closeups=2, n_cameras=3)
    views = [(cam, v.R, v.t) for cam, vs in zip(cell.cameras, cell.closeups) for v in vs]
    for s in range(len(cell.sets)):
        for c, cam in enumerate(cell.cameras):
            R, t = board_to_camera(cell, s, c)
            truth = view_truth(cam, cell.board, R, t)
            # Views OpenCV's refinement handles well: at 60 deg or 4 px squares its own error dominates.
            if truth.visible and truth.square_px >= 7 and truth.view_angle_deg <= 45 and len(views) < 10:
                views.append((cam, R, t))
    assert len(views) >= 8
    errors = []
    for cam, R, t in views:
        truth = view_truth(cam, cell.board, R, t)
        image = render_view(cam, cell.board, R, t, noise_sigma=0.0, blur_sigma_px=cell.blur_sigma_px, background=render_background(cam.image_size, np.random.default_rng(0)))
        errors.append(_refined_corner_errors(image, truth))
    errors = np.concatenate(errors)
    assert np.sqrt(np.mean(errors**2)) < 0.05
    assert errors.max() < 0.1


def test_back_of_the_board_is_blank():
    R = TILTED @ rotvec_to_matrix(np.array([np.pi, 0.0, 0.0]))  # turned over
    t = np.array([-60.0, 40.0, 650.0])
    image = render_view(CAMERA, BOARD, R, t, noise_sigma=0.0, blur_sigma_px=0.0)
    inside = project_points(BOARD.object_points(), CAMERA.K, CAMERA.dist, R, t)
    assert np.abs(_sample(image, inside) - BACK).max() < 1.0


def test_render_is_deterministic_and_leaves_the_background_alone():
    background = render_background(CAMERA.image_size, np.random.default_rng(5))
    before = background.copy()
    t = np.array([-60.0, -40.0, 1500.0])
    a = render_view(CAMERA, BOARD, TILTED, t, rng=np.random.default_rng(2), background=background, motion_blur_px=1.5)
    b = render_view(CAMERA, BOARD, TILTED, t, rng=np.random.default_rng(2), background=background, motion_blur_px=1.5)
    assert a.dtype == np.uint8 and a.shape == (720, 1280)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(background, before)
    assert not np.array_equal(a, render_view(CAMERA, BOARD, TILTED, t, rng=np.random.default_rng(3), background=background))


def test_board_behind_the_camera_leaves_only_the_scene():
    background = render_background(CAMERA.image_size, np.random.default_rng(5))
    image = render_view(CAMERA, BOARD, TILTED, np.array([0.0, 0.0, -500.0]), noise_sigma=0.0, blur_sigma_px=0.0, background=background)
    np.testing.assert_array_equal(image, background)
