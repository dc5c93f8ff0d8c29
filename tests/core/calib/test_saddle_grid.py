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
