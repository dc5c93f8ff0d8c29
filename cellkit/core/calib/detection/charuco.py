"""ChArUco detection: a cascade over polarity, board side and scale, corners in the board's inner-corner order.

Passes (names in `Detection.pass_name`), in cascade order, each OpenCV's ``cv2.aruco.CharucoDetector``
(OpenCV >= 4.7) with ``tryRefineMarkers`` (markers the first look missed are searched for where the board
says they must be):

``charuco``
    The image as the board spec says (inverted first for a white-on-black board).
``charuco_polarity``
    The other polarity: a board spec with the wrong ``inverted`` still works, and so do glossy boards that
    read white-on-black under a lamp.
``charuco_back``
    The image mirrored left-right, both polarities, corner x mirrored back: the back side of a
    double-sided board (caliscope prints the mirror image on the back so that cameras facing each other
    both see it; corner ids then name the same physical corners from either side).  An ordinary marker
    does not decode mirrored, so this pass cannot find a front side twice.
``charuco_upscaled``
    A 2x upscale (bicubic), then the same after contrast-limited histogram equalisation, spec polarity,
    both sides: boards whose marker cells are 3-4 px wide or blurred (the corner refinement window and
    the marker contour filters have more pixels to work with).  Tried only when an earlier pass found a
    marker (of any polarity or side) but too few corners: a frame without the board does not pay for it.

A pass is accepted with at least `MIN_CORNERS` corners that are not all on one line. Rotation needs no
pass of its own: markers decode in any orientation (the rotated cameras of the caliscope session).

A camera keeps seeing the board the same way from frame to frame (caliscope's cam_1 only ever sees the back),
so a caller going through one camera's frames passes the pass that found the board last as ``first``: it is
tried before the others, which keep their order.  The upscaled pass is never moved ahead of the full-size
ones (`remembered_pass`): a full-size find is cheaper and keeps the corners a plain look gives.
"""

from __future__ import annotations

import cv2
import numpy as np

from cellkit.core.calib.board import Board, usable_corners
from cellkit.core.calib.detection.detect import Detection
from cellkit.core.calib.detection.quality import ViewQuality, tilt_from_homography
from cellkit.core.errors import BoardError

__all__ = ["CHARUCO_PASSES", "MIN_CORNERS", "detect_charuco", "remembered_pass", "diagnose_charuco", "charuco_board",
           "find_markers"]

CHARUCO_PASSES = ("charuco", "charuco_polarity", "charuco_back", "charuco_upscaled")
MIN_CORNERS = 4  # a board pose (PnP) needs 4 non-collinear corners; intrinsics need 6 per view (pipeline)
_CLAHE = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8))


def charuco_board(board: Board) -> cv2.aruco.CharucoBoard:
    """The OpenCV board of a ChArUco `Board` (lengths in mm)."""
    if not board.is_charuco:
        raise BoardError(f"not a ChArUco board: {board.describe()}")
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board.dictionary))
    cv_board = cv2.aruco.CharucoBoard(board.squares, float(board.square_mm), float(board.marker_mm), dictionary)
    cv_board.setLegacyPattern(bool(board.legacy_pattern))
    return cv_board


def _detector(board: Board) -> cv2.aruco.CharucoDetector:
    params = cv2.aruco.CharucoParameters()
    params.tryRefineMarkers = True
    return cv2.aruco.CharucoDetector(charuco_board(board), params, cv2.aruco.DetectorParameters())


def _views(gray: np.ndarray, board: Board, name: str):
    """(image, mirrored, scale) variants a pass tries, in order."""
    spec = 255 - gray if board.inverted else gray
    other = gray if board.inverted else 255 - gray
    if name == "charuco":
        return [(spec, False, 1.0)]
    if name == "charuco_polarity":
        return [(other, False, 1.0)]
    if name == "charuco_back":
        return [(cv2.flip(spec, 1), True, 1.0), (cv2.flip(other, 1), True, 1.0)]
    if name == "charuco_upscaled":
        big = cv2.resize(spec, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC)
        flat = cv2.resize(_CLAHE.apply(spec), None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC)
        return [(big, False, 2.0), (flat, False, 2.0), (cv2.flip(big, 1), True, 2.0), (cv2.flip(flat, 1), True, 2.0)]
    raise ValueError(f"unknown ChArUco pass {name!r} (passes: {', '.join(CHARUCO_PASSES)})")


def _corners(detector, image: np.ndarray, mirrored: bool, scale: float, board: Board,
             width: int) -> tuple[np.ndarray, int]:
    """(P, 2) corners in board order of one image variant, NaN where unseen, in original pixels; and the
    number of markers found."""
    out = np.full((board.n_corners, 2), np.nan)
    corners, ids, _, marker_ids = detector.detectBoard(image)
    n_markers = 0 if marker_ids is None else len(marker_ids)
    if ids is None or len(ids) == 0:
        return out, n_markers
    ids = ids.ravel()
    keep = (ids >= 0) & (ids < board.n_corners)
    # pixel centres: x_orig = (x_scaled + 0.5) / scale - 0.5, then mirrored about the image centre
    pts = (corners.reshape(-1, 2).astype(np.float64) + 0.5) / scale - 0.5
    if mirrored:
        pts[:, 0] = (width - 1) - pts[:, 0]
    out[ids[keep]] = pts[keep]
    return out, n_markers


def remembered_pass(previous: str | None, detection: Detection) -> str | None:
    """The pass to try first on a camera's next frame: the one that found the board in ``detection``, else
    ``previous`` (a frame without the board says nothing); never the upscaled pass (module notes)."""
    if detection.found and detection.pass_name in CHARUCO_PASSES[:-1]:
        return detection.pass_name
    return previous


def detect_charuco(gray: np.ndarray, board: Board, *, passes: tuple[str, ...] = CHARUCO_PASSES,
                   first: str | None = None) -> Detection:
    """Find a ChArUco board's corners in one image, whole or in part.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8
        Grey image; not modified.
    board : Board
        A ChArUco board (``kind == "charuco"``).
    passes : tuple of str
        Cascade passes to try in order (module notes); the first that finds the board wins.
    first : str, optional
        One of ``passes`` to try before the others (the pass that found the board in this camera's previous
        frame, `remembered_pass`); None or a name not in ``passes`` keeps their order.

    Returns
    -------
    Detection
        ``corners`` (P, 2) px in the board's inner-corner order with NaN for corners not seen, or None
        when no pass found `MIN_CORNERS` non-collinear corners; ``thorough`` is True (there is no
        separate thorough pass).
    """
    gray = np.ascontiguousarray(gray)
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError(f"detect_charuco needs a 2-D uint8 image, got {gray.dtype} {gray.shape}")
    if first in passes:
        passes = (first, *(name for name in passes if name != first))
    detector = _detector(board)
    width = gray.shape[1]
    markers = 0
    for name in passes:
        if name == "charuco_upscaled" and markers == 0 and name != passes[0]:
            continue  # no marker at full size: frames without the board would pay 4 upscaled looks for nothing
        for image, mirrored, scale in _views(gray, board, name):
            pts, n_markers = _corners(detector, image, mirrored, scale, board, width)
            markers += n_markers
            if usable_corners(pts, board, MIN_CORNERS):
                return Detection(pts, partial_quality(gray, pts, board), name, True)
    return Detection(None, None, "", True, f"no ChArUco board found ({board.describe()})")


def find_markers(gray: np.ndarray, board: Board) -> np.ndarray:
    """Ids of the ArUco markers of ``board``'s dictionary visible in an image (either polarity, either side).

    Returns
    -------
    ndarray, shape (n,), int
        Sorted unique ids; may include ids the board does not carry.
    """
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board.dictionary))
    detector = cv2.aruco.ArucoDetector(dictionary, cv2.aruco.DetectorParameters())
    found: set[int] = set()
    for image in (gray, 255 - gray, cv2.flip(gray, 1), cv2.flip(255 - gray, 1)):
        _, ids, _ = detector.detectMarkers(image)
        if ids is not None:
            found.update(int(i) for i in ids.ravel())
    return np.array(sorted(found), dtype=int)


def diagnose_charuco(gray: np.ndarray, board: Board) -> str | None:
    """Explain why a ChArUco board spec finds no corners in an image that shows markers.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8
    board : Board

    Returns
    -------
    str or None
        What was found (markers of the dictionary, their ids against the board's, other dictionaries
        that decode, a layout that does fit) and what to check; None when no marker is visible at all.
    """
    ids = find_markers(gray, board)
    on_board = np.asarray(charuco_board(board).getIds()).ravel()
    mine = ids[np.isin(ids, on_board)]
    if mine.size >= 2:
        layouts = []
        sx, sy = board.squares
        for label, probe in ((f"{sy} x {sx} squares (rows and columns swapped)",
                              Board.charuco(sy, sx, board.square_mm, marker_mm=board.marker_mm,
                                            dictionary=board.dictionary, legacy_pattern=board.legacy_pattern,
                                            inverted=board.inverted)),
                             (f"legacy_pattern = {str(not board.legacy_pattern).lower()}",
                              Board.charuco(sx, sy, board.square_mm, marker_mm=board.marker_mm,
                                            dictionary=board.dictionary, legacy_pattern=not board.legacy_pattern,
                                            inverted=board.inverted))):
            if detect_charuco(gray, probe).found:
                layouts.append(label)
        fix = f"; the board is found with {' or '.join(layouts)}" if layouts else \
            "; check columns, rows and legacy_pattern against the printed board"
        return (f"found {mine.size} markers of the board ({board.dictionary}, ids {_ids(mine)}) but no ChArUco "
                f"corners{fix}")
    for name in ("DICT_4X4_1000", "DICT_5X5_1000", "DICT_6X6_1000", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL",
                 "DICT_APRILTAG_36h11"):
        if name == board.dictionary:
            continue
        probe = Board(board.cols, board.rows, board.square_mm, "charuco", board.marker_mm, name)
        other = find_markers(gray, probe)
        if other.size >= 3:
            return (f"no markers of {board.dictionary} on the board (ids {_ids(on_board)}), but {other.size} markers "
                    f"of {name} (ids {_ids(other)}): is the dictionary wrong?")
    if ids.size:
        return (f"found markers of {board.dictionary} with ids {_ids(ids)}, none of the board's ids "
                f"{_ids(on_board)}: a bigger board, or the wrong dictionary?")
    return None


def _ids(ids: np.ndarray) -> str:
    ids = np.asarray(ids).ravel()
    text = ", ".join(str(int(i)) for i in ids[:8])
    return text + (" ..." if ids.size > 8 else "")


def partial_quality(gray: np.ndarray, corners: np.ndarray, board: Board) -> ViewQuality:
    """`ViewQuality` of a view that may show only part of the board.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8
    corners : ndarray, shape (P, 2), px; NaN = unseen (at least 4 finite, not collinear)
    board : Board

    Returns
    -------
    ViewQuality
        Sharpness, area, tilt, coverage cell from the seen corners; spacing between seen neighbours.
    """
    h, w = gray.shape
    ok = np.isfinite(corners).all(axis=1)
    pts = corners[ok]
    hull = cv2.convexHull(pts.astype(np.float32))
    area = float(cv2.contourArea(hull))
    x0, y0 = np.maximum(np.floor(pts.min(axis=0)).astype(int) - 1, 0)
    x1, y1 = np.minimum(np.ceil(pts.max(axis=0)).astype(int) + 2, (w, h))
    roi = gray[y0:y1, x0:x1]
    mask = np.zeros(roi.shape, np.uint8)
    cv2.fillConvexPoly(mask, np.rint(hull.reshape(-1, 2) - (x0, y0)).astype(np.int32), 1)
    inside = cv2.Laplacian(roi, cv2.CV_32F, ksize=3)[mask.astype(bool)]
    H, _ = cv2.findHomography(board.object_points()[ok, :2], pts, 0)
    tilt = tilt_from_homography(H, (w, h)) if H is not None else float("nan")
    cx, cy = pts.mean(axis=0)
    cell = (int(np.clip(3 * (cx + 0.5) // w, 0, 2)), int(np.clip(3 * (cy + 0.5) // h, 0, 2)))
    grid = corners.reshape(board.rows, board.cols, 2)
    steps = np.concatenate([np.linalg.norm(np.diff(grid, axis=1), axis=-1).ravel(),
                            np.linalg.norm(np.diff(grid, axis=0), axis=-1).ravel()])
    steps = steps[np.isfinite(steps)]
    spacing = float(steps.min()) if steps.size else float("nan")
    return ViewQuality(float(inside.var()) if inside.size > 1 else 0.0, area / float(w * h), tilt, cell, spacing)
