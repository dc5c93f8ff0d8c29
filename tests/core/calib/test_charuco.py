"""ChArUco boards: the spec, the detection cascade on rendered boards with known corners, and bad specs."""

from dataclasses import replace

import cv2
import numpy as np
import pytest

from cellkit.core.calib.board import Board, usable_corners
from cellkit.core.calib.detection import charuco
from cellkit.core.calib.detection.charuco import charuco_board, detect_charuco, diagnose_charuco, remembered_pass
from cellkit.core.errors import BoardError

BOARD = Board.charuco(5, 7, 30.0, marker_ratio=0.7, dictionary="DICT_4X4_50")
SIZE = (640, 480)


def _render(board: Board, H_extra: np.ndarray | None = None, inverted: bool = False):
    """The board warped into a grey image, and the true pixel of every inner corner (P, 2)."""
    px_per_mm = 2.0
    sx, sy = board.squares
    flat = charuco_board(board).generateImage((int(sx * board.square_mm * px_per_mm),
                                               int(sy * board.square_mm * px_per_mm)), marginSize=0)
    h, w = flat.shape
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = np.float32([[150, 60], [460, 90], [500, 420], [120, 400]])
    H = cv2.getPerspectiveTransform(src, dst)
    if H_extra is not None:
        H = H_extra @ H
    canvas = np.full((h + 80, w + 80), 255, np.uint8)  # white margin: the quiet zone around the board
    canvas[40:40 + h, 40:40 + w] = flat
    shift = np.array([[1, 0, -40], [0, 1, -40], [0, 0, 1]], float)
    image = cv2.warpPerspective(canvas, H @ shift, SIZE, flags=cv2.INTER_AREA, borderValue=200)
    # inner corner (i, j) sits at ((i + 1) square, (j + 1) square) on the flat image; pixel centres
    obj = board.object_points()[:, :2] + board.square_mm
    flat_px = obj * px_per_mm - 0.5
    truth = cv2.perspectiveTransform(flat_px[None].astype(np.float64), H)[0]
    image = cv2.GaussianBlur(image, (3, 3), 0.8)
    return (255 - image if inverted else image), truth


def _close(found, truth):
    """Sub-pixel agreement with the rendered truth (the warp's resampling and blur shift a corner by ~0.1 px)."""
    err = np.linalg.norm(found - truth, axis=1)
    return np.isfinite(err).all() and err.mean() < 0.1 and err.max() < 0.5


def test_charuco_spec_counts_inner_corners_and_is_never_ambiguous():
    assert (BOARD.cols, BOARD.rows, BOARD.n_corners, BOARD.squares) == (4, 6, 24, (5, 7))
    assert BOARD.marker_mm == pytest.approx(21.0) and not BOARD.is_ambiguous
    BOARD.require_orderable()
    assert Board.charuco(4, 4, 10.0).marker_mm == pytest.approx(7.5)  # the default ratio
    assert "DICT_4X4_50" in BOARD.describe() and "5 x 7 squares" in BOARD.describe()
    with pytest.raises(BoardError, match="unknown ArUco dictionary"):
        Board.charuco(5, 7, 30.0, dictionary="DICT_9X9_1")
    with pytest.raises(BoardError, match="marker size"):
        Board.charuco(5, 7, 30.0, marker_mm=31.0)
    with pytest.raises(BoardError, match="board type"):
        Board(4, 6, 30.0, kind="aprilgrid")


def test_collinear_corners_cannot_fix_a_pose():
    views = np.full((3, BOARD.n_corners, 2), np.nan)
    views[0, :4] = np.arange(8).reshape(4, 2)  # the first row: 4 collinear corners
    views[1, [0, 1, 4, 5]] = 1.0  # a 2 x 2 block
    views[2, [0, 4, 8, 12, 16, 20]] = 2.0  # a whole column of 6
    assert usable_corners(views, BOARD).tolist() == [False, True, False]


@pytest.fixture(scope="module")
def rendered():
    return _render(BOARD)


def test_detects_every_corner_in_board_order(rendered):
    image, truth = rendered
    det = detect_charuco(image, BOARD)
    assert det.found and det.pass_name == "charuco"
    assert _close(det.corners, truth)
    assert det.quality.area_frac > 0.1 and det.quality.min_spacing_px > 30


def test_partial_view_keeps_the_corners_it_sees(rendered):
    image, truth = rendered
    covered = image.copy()
    covered[:, 330:] = 255  # the right part of the board is hidden
    det = detect_charuco(covered, BOARD)
    seen = np.isfinite(det.corners).all(axis=1)
    assert 4 <= seen.sum() < BOARD.n_corners
    assert _close(det.corners[seen], truth[seen])
    assert (truth[~seen, 0] > 250).all()  # only corners near the hidden side are missing


def test_polarity_and_back_side_are_found(rendered):
    image, truth = rendered
    inverted = detect_charuco(255 - image, BOARD)  # spec says black-on-white, the print is white-on-black
    assert inverted.pass_name == "charuco_polarity" and _close(inverted.corners, truth)
    # the back of a double-sided board shows the mirror image; ids name the same physical corners
    back = detect_charuco(cv2.flip(image, 1), BOARD)
    assert back.pass_name == "charuco_back"
    mirrored = truth.copy()
    mirrored[:, 0] = SIZE[0] - 1 - mirrored[:, 0]
    assert _close(back.corners, mirrored)


def test_the_remembered_pass_is_tried_first_and_changes_no_corner(rendered, monkeypatch):
    image, _ = rendered
    back_image = cv2.flip(image, 1)
    looks = []
    look = charuco._corners
    monkeypatch.setattr(charuco, "_corners", lambda *a: looks.append(1) or look(*a))
    back = detect_charuco(back_image, BOARD)
    assert back.pass_name == "charuco_back" and len(looks) == 3  # spec polarity, other polarity, mirrored
    looks.clear()
    remembered = detect_charuco(back_image, BOARD, first=remembered_pass(None, back))
    assert len(looks) == 1 and remembered.pass_name == "charuco_back"
    assert np.array_equal(remembered.corners, back.corners)
    # the front, with the back remembered: the mirrored look finds nothing, the cascade goes on in order
    looks.clear()
    front = detect_charuco(image, BOARD, first="charuco_back")
    assert front.pass_name == "charuco" and len(looks) == 3
    assert np.array_equal(front.corners, detect_charuco(image, BOARD).corners)


def test_what_is_remembered_between_frames(rendered):
    image, _ = rendered
    found, missed = detect_charuco(image, BOARD), detect_charuco(np.full((120, 160), 128, np.uint8), BOARD)
    assert remembered_pass(None, found) == "charuco"
    assert remembered_pass("charuco_back", missed) == "charuco_back"  # a frame without the board says nothing
    upscaled = replace(found, pass_name="charuco_upscaled")
    assert remembered_pass("charuco_polarity", upscaled) == "charuco_polarity"  # never ahead of full size


def test_upscaled_pass_keeps_small_boards_sub_pixel():
    shrink = np.array([[0.25, 0, 200], [0, 0.25, 150], [0, 0, 1]])
    image, truth = _render(BOARD, shrink)
    big = detect_charuco(image, BOARD, passes=("charuco_upscaled",))
    seen = np.isfinite(big.corners).all(axis=1)
    assert seen.sum() >= 4  # squares of ~15 px
    assert np.linalg.norm(big.corners[seen] - truth[seen], axis=1).max() < 0.5


def test_wrong_specs_are_explained(rendered):
    image, _ = rendered
    swapped = Board.charuco(7, 5, 30.0, marker_ratio=0.7, dictionary="DICT_4X4_50")
    assert not detect_charuco(image, swapped).found
    assert "rows and columns swapped" in diagnose_charuco(image, swapped)
    other_dict = Board.charuco(5, 7, 30.0, marker_ratio=0.7, dictionary="DICT_6X6_50")
    assert not detect_charuco(image, other_dict).found
    assert "DICT_4X4_1000" in diagnose_charuco(image, other_dict)
    assert diagnose_charuco(np.full((120, 160), 128, np.uint8), BOARD) is None
