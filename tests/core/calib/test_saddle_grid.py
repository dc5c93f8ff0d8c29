"""cellkit's own grid detector (the "grid" pass): rendered boards with known corners, a board the image cuts
off, a board larger than the one given, and real photographs against the rest of the cascade."""

from pathlib import Path

import cv2
import numpy as np
import pytest
from test_detect import BOARD, pose_homography, render

from cellkit.core.calib.board import Board
from cellkit.core.calib.detection.detect import detect_corners, diagnose_board

SAMPLE = Path(__file__).resolve().parents[3] / "sample_data"


@pytest.mark.parametrize("square, tilt, roll, centre", [
    (30, 10, 5, (320, 240)), (14, 35, -20, (200, 150)), (22, 50, 170, (330, 250)), (18, 25, 95, (300, 260))])
def test_grid_pass_finds_rendered_boards(square, tilt, roll, centre):
    img, truth = render(pose_homography((640, 480), square, tilt, roll, centre), 7, 4, (640, 480), seed=square)
    det = detect_corners(img, BOARD, passes=("grid",))
    assert det.found and det.pass_name == "grid", det.reason
    err = np.linalg.norm(det.corners - truth, axis=1)
    assert err.mean() < 0.1 and err.max() < 0.35, (err.mean(), err.max())


@pytest.mark.parametrize("square, tilt, roll", [(24, 70, 0), (24, 72, 30), (28, 74, 10)])
def test_grid_passes_find_boards_seen_steeply(square, tilt, roll):
    """Squares 3 x longer than wide (a board 70-74 deg off-axis): the third neighbour along the short step is
    nearer than the first along the long one, and its edge has more contrast (the sweep's views only OpenCV's
    full-image call found; two of these it misses)."""
    img, truth = render(pose_homography((640, 480), square, tilt, roll, (320, 240)), 7, 4, (640, 480), seed=square)
    det = detect_corners(img, BOARD, passes=("grid", "grid_fine"))
    assert det.found, det.reason
    err = np.linalg.norm(det.corners - truth, axis=1)
    assert err.mean() < 0.2 and err.max() < 0.8, (err.mean(), err.max())


def test_a_board_the_image_cuts_off_is_named_partial_and_stops_the_cascade():
    # the left two corner columns lie beyond the image: no detector can return all 28 corners
    img, truth = render(pose_homography((640, 480), 40, 5, 0, (60, 240)), 7, 4, (640, 480), seed=3)
    assert (truth[:, 0] < 0).sum() >= 8 and (truth[:, 0] > 20).sum() >= 12
    det = detect_corners(img, BOARD, thorough=True)
    assert not det.found
    assert det.reason.startswith("partial: the image border cuts the board off"), det.reason
    assert not cv2.findChessboardCorners(img, BOARD.pattern_size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH)[0]


def test_a_larger_board_than_given_is_no_grid_detection():
    board_9x6 = Board(9, 6, 25.0)
    H = pose_homography((640, 480), 30, 10, 0, (320, 240))
    img, _ = render(H, 9, 6, (640, 480), seed=4)
    assert detect_corners(img, board_9x6, passes=("grid",)).found
    det = detect_corners(img, BOARD, passes=("grid",))  # 7 x 4 inside the 9 x 6
    assert not det.found and not det.reason.startswith("partial"), det.reason


@pytest.mark.parametrize("folder, board", [
    ("opencv_stereo/left", Board(9, 6, 1.0)), ("ros_fisheye_mono/cam", Board(6, 8, 1.0)),
    ("pose2sim_calibration/intrinsics/int_cam01_img", Board(4, 7, 60.0))])
def test_grid_pass_on_real_photographs_agrees_with_opencv(folder, board):
    """On every real image both find, the grid pass's corners are the classic pass's (the same
    full-resolution refinement from different starts: median within 0.03 px, all within 1 px), and it finds
    all but at most two of the boards."""
    files = sorted((SAMPLE / folder).glob("*.*"))
    found = 0
    for f in files:
        gray = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        ours = detect_corners(gray, board, passes=("grid",))
        classic = detect_corners(gray, board, passes=("small", "full"))
        found += ours.found
        if ours.found and classic.found:
            same = ours.corners if np.abs(ours.corners - classic.corners).max() < 5 else ours.corners[::-1]
            gap = np.linalg.norm(same - classic.corners, axis=1)
            assert np.median(gap) < 0.03 and gap.max() < 1.0, (f.name, np.median(gap), gap.max())
    assert found >= len(files) - 2, found


def test_diagnose_names_an_uncommon_board_size_from_the_grown_grid():
    # 12 x 5 is in no list of common boards: only a grid grown to the board's margins can name it
    img, _ = render(pose_homography((640, 480), 26, 10, 3, (320, 240)), 12, 5, (640, 480), seed=5)
    assert not detect_corners(img, BOARD, thorough=True).found
    hint = diagnose_board(img, BOARD)
    assert hint is not None and "12 x 5" in hint, hint


def _paper(H, cols, rows, size):
    """Where a board rendered by `render` with homography H covers the image (its paper), (h, w) bool."""
    outline = cv2.perspectiveTransform(np.array([[[-1.6, -1.6], [cols + 0.6, -1.6], [cols + 0.6, rows + 0.6],
                                                  [-1.6, rows + 0.6]]]), H)[0]
    mask = np.zeros(size[::-1], np.uint8)
    cv2.fillConvexPoly(mask, np.round(outline).astype(np.int32), 1)
    return mask.astype(bool)


def test_a_board_cut_off_by_the_border_does_not_hide_a_whole_one_elsewhere():
    # a cut-off board at the left edge and a small whole one at the bottom right: the cut-off verdict of one
    # grid level may not end the cascade while another board can still be found
    size = (640, 480)
    H_cut = pose_homography(size, 40, 5, 0, (60, 170))
    H_whole = pose_homography(size, 7, 20, 15, (470, 370))
    cut, _ = render(H_cut, 7, 4, size, noise=0)
    whole, truth = render(H_whole, 7, 4, size, noise=0, blur=1.2)
    img = np.where(_paper(H_whole, 7, 4, size), whole, cut).astype(float)
    img = np.clip(np.rint(img + np.random.default_rng(7).normal(0, 2.0, img.shape)), 0, 255).astype(np.uint8)
    det = detect_corners(img, BOARD, thorough=True)
    assert det.found, det.reason
    err = np.linalg.norm(det.corners - truth, axis=1)
    assert err.mean() < 0.25 and err.max() < 1.0, (err.mean(), err.max())  # 6.5 px squares, blurred


@pytest.mark.parametrize("side", ["left", "right", "top", "bottom"])
def test_a_whole_board_two_pixels_from_the_border_is_not_called_partial(side):
    size = (640, 480)
    H = pose_homography(size, 32, 15, 15, (320, 240))
    corners = cv2.perspectiveTransform(np.array([[[i, j] for j in range(4) for i in range(7)]], float), H)[0]
    shift = {"left": (2 - corners[:, 0].min(), 0), "right": (637 - corners[:, 0].max(), 0),
             "top": (0, 2 - corners[:, 1].min()), "bottom": (0, 477 - corners[:, 1].max())}[side]
    img, truth = render(np.array([[1, 0, shift[0]], [0, 1, shift[1]], [0, 0, 1.0]]) @ H, 7, 4, size, seed=2)
    det = detect_corners(img, BOARD, thorough=True)
    assert not det.partial, det.reason  # every corner is in the image
    assert not det.found or np.linalg.norm(det.corners - truth, axis=1).max() < 1.0


@pytest.mark.parametrize("shape", [(1, 1), (2, 2), (5, 7), (1, 640)])
def test_an_image_too_small_for_a_board_is_a_clear_miss(shape):
    det = detect_corners(np.full(shape, 128, np.uint8), BOARD, thorough=True)
    assert not det.found and "too small" in det.reason


def test_a_board_two_corners_wide_is_grown_and_a_miss_is_no_crash():
    """OpenCV's detectors raise on a board with 2 corners a side; the grid passes find it, the others are skipped."""
    board = Board(5, 2, 30.0)
    img, truth = render(pose_homography((640, 480), 24, 30, 40, (320, 240)), 5, 2, (640, 480), seed=1)
    det = detect_corners(img, board, thorough=True)
    assert det.found and det.pass_name == "grid", det.reason
    assert np.linalg.norm(det.corners - truth, axis=1).max() < 0.2
    assert not detect_corners(np.full((480, 640), 128, np.uint8), board, thorough=True).found
