"""Checkerboard corner detection: a cheap-first cascade, scaled sub-pixel refinement, one corner order.

Passes (names in `Detection.pass_name`), in cascade order; ``benchmarks/detect.py`` measures them:

``small`` (cheap)
    ``cv2.findChessboardCorners`` (adaptive threshold, normalise, fast check) on the pyramid levels with a
    longer side of at most 400 and 800 px, then refinement at full resolution: 2-12 ms, finds boards with
    big squares (close-ups, OpenCV's and Pose2Sim's real samples).
``roi`` (cheap)
    Clusters of saddle points on an image pyramid give candidate regions (`cellkit.core.calib.detection.board_search`);
    each is cropped and resampled so squares are ~11 px wide, and the classic detector runs on the crop
    (1-2 ms each). Small distant boards survive this, where a plain 0.5x downscale loses them.
``roi_sb`` (thorough)
    ``cv2.findChessboardCornersSB`` on the most board-like crop (a second crop found no more boards), and
    only when its saddles are even enough (`cellkit.core.calib.detection.board_search.looks_like_board`): texture is not.
``sb``, ``classic``, ``sb_exhaustive`` (close-ups, or by name)
    Full-frame SB, full-frame classic (adaptive threshold), SB with ``CALIB_CB_EXHAUSTIVE |
    CALIB_CB_ACCURACY``: 0.2-1 s per image, and on the synthetic cells they found no board the passes
    above missed; close-ups, which should show the board, try them (`CLOSEUP_PASSES`).

SB is kept out of the cheap passes because it spends ~100 ms failing on any image without a board, even a
small one. Every grid is checked (near-projective, alternating square colours, not part of a larger board),
a few misplaced corners are put back on the grid, and ``cv2.cornerSubPix`` refines at full resolution with
a half-window of 0.4 x the smallest corner spacing (clamped to 2..11 px): a fixed window pulls corners
toward their neighbours on small squares. That beats SB's own sub-pixel output (measured on rendered
1280 x 720 views with 4-12 px squares: mean error 0.06 px, against 0.19 px for raw SB and 0.11 px for SB
with ``CALIB_CB_ACCURACY``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.detection.board_search import candidate_boxes, crop_for, looks_like_board, uncrop
from cellkit.core.errors import BoardError
from cellkit.core.calib.detection.quality import ViewQuality, checker_contrast, corner_spacing, measure_quality, pattern_continues

__all__ = ["Detection", "ViewQuality", "detect_corners", "diagnose_board", "CHEAP_PASSES", "THOROUGH_PASSES"]

CHEAP_PASSES = ("small", "roi")
THOROUGH_PASSES = ("roi_sb",)
# close-ups are meant to show the board, so up to ~1.5 s more per miss is worth it there
CLOSEUP_PASSES = ("roi_sb", "sb", "classic")
EXTRA_PASSES = ("sb", "sb_exhaustive", "classic")  # full-frame passes: rarely add a board, cost 0.2-1 s

_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 0.001)
# Corners closer than this are refused: below ~3 px the sub-pixel error grows to ~0.5 px and more.
MIN_SPACING_PX = 3.0
_SMALL_SIDE_PX = 400  # the reduced-resolution pass searches pyramid levels up to 400 and 800 px long
_SMALL_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK


@dataclass(frozen=True)
class Detection:
    """Result of detecting one board in one image.

    Parameters
    ----------
    corners : ndarray, shape (n_points, 2), float64, or None
        Pixel (x, y) of every inner corner in board order (row-major, x fastest; the square diagonally
        before corner 0 is black); None when the board was not found.
    quality : ViewQuality or None
        None when the board was not found.
    pass_name : str
        The cascade pass that found the board, or ``""`` when none did.
    thorough : bool
        Whether the thorough passes were tried (so a cached miss is not retried needlessly).
    """

    corners: np.ndarray | None
    quality: ViewQuality | None
    pass_name: str
    thorough: bool = False

    @property
    def found(self) -> bool:
        return self.corners is not None


def _board_homography(corners: np.ndarray, board: Board) -> np.ndarray | None:
    """Least-squares homography from board coordinates in squares to the corners as detected."""
    ii, jj = np.meshgrid(np.arange(board.cols), np.arange(board.rows))
    plane = np.column_stack([ii.ravel(), jj.ravel()]).astype(np.float64)
    H, _ = cv2.findHomography(plane, np.asarray(corners, np.float64).reshape(-1, 2), 0)
    return H


def _plausible(gray: np.ndarray, corners: np.ndarray, board: Board) -> bool:
    """Reject grids a detector hallucinated in texture: they must be near-projective and alternate in colour."""
    if not np.isfinite(corners).all():
        return False
    grid = corners.reshape(board.rows, board.cols, 2)
    spacing = corner_spacing(grid)
    H = _board_homography(corners, board)
    if spacing < MIN_SPACING_PX or H is None:
        return False
    ii, jj = np.meshgrid(np.arange(board.cols), np.arange(board.rows))
    plane = np.column_stack([ii.ravel(), jj.ravel()]).astype(np.float64)
    fitted = cv2.perspectiveTransform(plane[None], H)[0]
    # lens distortion bends a large board a little; a false grid is far off a homography
    if np.sqrt(np.mean(np.sum((fitted - corners.reshape(-1, 2)) ** 2, axis=1))) > 0.25 * spacing:
        return False
    if checker_contrast(gray, H, board.cols, board.rows) <= 3.0:
        return False
    return not pattern_continues(gray, H, board.cols, board.rows)  # a part of a larger board


def _find_sb(gray: np.ndarray, board: Board, flags: int = 0) -> np.ndarray | None:
    ok, corners = cv2.findChessboardCornersSB(gray, board.pattern_size, flags=flags)
    return corners.reshape(-1, 2).astype(np.float64) if ok else None


def _covers(corners: np.ndarray, box: tuple[float, ...]) -> bool:
    """Whether a candidate box's centre lies on a board already found (n_points, 2)."""
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    (x0, y0), (x1, y1) = corners.min(axis=0), corners.max(axis=0)
    return bool(x0 <= cx <= x1 and y0 <= cy <= y1)


def _pass_roi(gray: np.ndarray, board: Board, boxes: list) -> np.ndarray | None:
    found: list[np.ndarray] = []
    # classic on a small crop takes ~1-2 ms against ~40 ms for SB: try it on every candidate, because a scene
    # may hold a second, smaller board (a monitor showing the camera feed); the nearest (largest) one wins
    for box in boxes:
        if any(_covers(f, box) for f in found):
            continue  # another level's box around a board already found
        crop, window = crop_for(gray, box)
        ok, corners = cv2.findChessboardCorners(crop, board.pattern_size, flags=0)
        if ok:
            full = uncrop(corners.reshape(-1, 2).astype(np.float64), crop, window)
            if _plausible(gray, full, board):
                found.append(full)
    if not found:
        return None
    return max(found, key=lambda c: corner_spacing(c.reshape(board.rows, board.cols, 2)))


def _pass_roi_sb(gray: np.ndarray, board: Board, boxes: list, n_crops: int = 1) -> np.ndarray | None:
    """SB on the most board-like candidate crops (SB costs ~15-40 ms per crop, found or not)."""
    for box in [b for b in boxes if looks_like_board(b)][:n_crops]:
        crop, window = crop_for(gray, box)
        corners = _find_sb(crop, board)
        if corners is not None:
            full = uncrop(corners, crop, window)
            if _plausible(gray, full, board):
                return full
    return None


def _pass_small(gray: np.ndarray, board: Board) -> np.ndarray | None:
    """Classic detector on the pyramid levels with a longer side of at most 400 and 800 px, coarsest first.

    ~2-12 ms, and enough for boards with big squares (close-ups, OpenCV's and Pose2Sim's real samples).
    SB is no cheaper on a small image: it spends ~100 ms failing on any image without a board.
    """
    levels = [(gray, 1)]
    while max(levels[-1][0].shape) > _SMALL_SIDE_PX:
        levels.append((cv2.pyrDown(levels[-1][0]), levels[-1][1] * 2))
    coarse = [lv for lv in levels if max(lv[0].shape) <= _SMALL_SIDE_PX]
    medium = [lv for lv in levels if max(lv[0].shape) <= 2 * _SMALL_SIDE_PX]
    tried = []
    for small, scale in (coarse[0], medium[0]):
        if scale in tried or scale == 1 and len(levels) > 1:
            continue  # full resolution is the ROI pass's job
        tried.append(scale)
        ok, corners = cv2.findChessboardCorners(small, board.pattern_size, flags=_SMALL_FLAGS)
        if ok:
            # pyrDown centres level pixel x on full-resolution pixel x * scale
            full = corners.reshape(-1, 2).astype(np.float64) * scale
            if _plausible(gray, full, board):
                return full
    return None


def _pass_classic(gray: np.ndarray, board: Board) -> np.ndarray | None:
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(gray, board.pattern_size, flags=flags)
    return corners.reshape(-1, 2).astype(np.float64) if ok else None


_ROI_PASSES: dict[str, Callable[[np.ndarray, Board, list], np.ndarray | None]] = {
    "roi": _pass_roi,
    "roi_sb": _pass_roi_sb,
}
_PASSES: dict[str, Callable[[np.ndarray, Board], np.ndarray | None]] = {
    "small": _pass_small,
    "sb": lambda gray, board: _find_sb(gray, board),
    "sb_exhaustive": lambda gray, board: _find_sb(gray, board, cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY),
    "classic": _pass_classic,
}


def _repair_outliers(grid: np.ndarray) -> np.ndarray:
    """Replace the few corners a detector misplaced on a tiny or blurred board by their place on the grid.

    A least-squares homography is fitted and the worst corner dropped while it is off by more than 0.3 x
    the median spacing (up to 10 % of the corners); the dropped corners restart from the fitted grid.
    Boards bent by strong lens distortion have many such corners and are left alone.
    """
    rows, cols = grid.shape[:2]
    pts = grid.reshape(-1, 2).copy()
    spacing = float(np.median(np.concatenate([np.linalg.norm(np.diff(grid, axis=1), axis=-1).ravel(),
                                              np.linalg.norm(np.diff(grid, axis=0), axis=-1).ravel()])))
    ii, jj = np.meshgrid(np.arange(cols), np.arange(rows))
    plane = np.column_stack([ii.ravel(), jj.ravel()]).astype(np.float64)
    keep = np.ones(len(pts), bool)
    max_dropped = max(1, len(pts) // 10)
    while True:
        H, _ = cv2.findHomography(plane[keep], pts[keep], 0)
        if H is None:
            return grid
        dev = np.linalg.norm(cv2.perspectiveTransform(plane[None], H)[0] - pts, axis=1)
        dev[~keep] = 0
        worst = int(np.argmax(dev))
        if dev[worst] <= 0.3 * spacing:
            break
        if (~keep).sum() >= max_dropped:
            return grid  # many corners off a homography: lens distortion, not a few misplaced corners
        keep[worst] = False
    if keep.all():
        return grid
    pts[~keep] = cv2.perspectiveTransform(plane[None], H)[0][~keep]
    return pts.reshape(grid.shape)


def refine_corners(gray: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Sub-pixel corners with a window scaled to the corner spacing.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8
    grid : ndarray, shape (rows, cols, 2), float64
        Initial corners, pixels.

    Returns
    -------
    refined : ndarray, shape (rows, cols, 2), float64
        A new array; corners that moved by more than 0.4 x the spacing keep their initial position.
    """
    grid = _repair_outliers(grid)
    spacing = corner_spacing(grid)
    half = int(np.clip(round(0.4 * spacing), 2, 11))
    start = grid.reshape(-1, 1, 2).astype(np.float32)
    out = cv2.cornerSubPix(gray, start.copy(), (half, half), (-1, -1), _SUBPIX_CRITERIA).reshape(grid.shape)
    out = out.astype(np.float64)
    moved = np.linalg.norm(out - grid, axis=-1) > 0.4 * spacing
    out[moved] = grid[moved]
    return out


def _square_contrast(gray: np.ndarray, H: np.ndarray, corner: tuple[float, float], step: tuple[int, int]) -> float:
    """Mean brightness of the two squares beside an outer corner square minus that square's brightness.

    ``corner`` is the centre of the outer square in board units (squares); ``step`` points into the board.
    """
    u = np.array([-0.25, 0.0, 0.25])
    du, dv = np.meshgrid(u, u)
    offsets = np.column_stack([du.ravel(), dv.ravel()])
    centres = np.array([corner, (corner[0] + step[0], corner[1]), (corner[0], corner[1] + step[1])])
    pts = (centres[:, None, :] + offsets[None]).reshape(-1, 2)
    img = cv2.perspectiveTransform(pts[None].astype(np.float64), H)[0].astype(np.float32)
    vals = cv2.remap(gray, img[:, 0].reshape(1, -1), img[:, 1].reshape(1, -1), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).astype(np.float64).reshape(3, -1).mean(axis=1)
    return float((vals[1] + vals[2]) / 2 - vals[0])


def order_corners(gray: np.ndarray, corners: np.ndarray, board: Board) -> np.ndarray:
    """Put detected corners in cellkit's board order.

    Rows run along the board's x (``cols`` corners each), the grid has the board's own handedness as seen
    from its printed side, and the square diagonally before corner 0 is black (the one beyond the last
    corner is white on a board with one odd and one even dimension).

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8
    corners : ndarray, shape (n_points, 2)
        Corners as a detector returned them (rows of ``cols`` corners, either end first).
    board : Board

    Returns
    -------
    ordered : ndarray, shape (rows, cols, 2), float64
    """
    grid = np.asarray(corners, dtype=np.float64).reshape(board.rows, board.cols, 2)
    quad = np.array([grid[0, 0], grid[0, -1], grid[-1, -1], grid[-1, 0]])
    signed_area = np.sum(quad[:, 0] * np.roll(quad[:, 1], -1) - np.roll(quad[:, 0], -1) * quad[:, 1])
    if signed_area < 0:  # mirrored: the printed side is always seen with x right of y
        grid = grid[:, ::-1]
    H = _board_homography(grid, board)
    if H is None:
        return grid.copy()
    first = _square_contrast(gray, H, (-0.5, -0.5), (1, 1))
    last = _square_contrast(gray, H, (board.cols - 0.5, board.rows - 0.5), (-1, -1))
    if first < last:  # the square before corner 0 is the brighter one: the detector started at the far end
        grid = grid[::-1, ::-1]
    return np.ascontiguousarray(grid)


def _accepted(gray: np.ndarray, board: Board, name: str, regions: Callable[[], list]) -> np.ndarray | None:
    """Raw corners from pass ``name`` when they pass the plausibility checks, else None."""
    raw = _ROI_PASSES[name](gray, board, regions()) if name in _ROI_PASSES else _PASSES[name](gray, board)
    return raw if raw is not None and _plausible(gray, raw, board) else None


def detect_corners(gray: np.ndarray, board: Board, *, thorough: bool = False,
                   passes: tuple[str, ...] | None = None, boxes: list | None = None) -> Detection:
    """Find the board's inner corners in one image.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8
        Grey image; not modified.
    board : Board
        Must be unambiguous (one odd and one even dimension).
    thorough : bool
        Also try the expensive passes (``THOROUGH_PASSES``) when the cheap ones fail.
    passes : tuple of str, optional
        Run exactly these passes in this order instead (names from the module docstring).
    boxes : list, optional
        Candidate regions from `cellkit.core.calib.detection.board_search.candidate_boxes` when the caller already has
        them (the ROI passes otherwise compute them once per call).

    Returns
    -------
    Detection
        Corners (n_points, 2) in board order, refined to sub-pixel, with their quality; or not found.

    Raises
    ------
    BoardError
        For an ambiguous board, whose corner order cannot be made consistent across cameras.
    """
    board.require_unambiguous()
    gray = np.ascontiguousarray(gray)
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError(f"detect_corners needs a 2-D uint8 image, got {gray.dtype} {gray.shape}")
    order = passes if passes is not None else CHEAP_PASSES + (THOROUGH_PASSES if thorough else ())
    tried_thorough = any(name in THOROUGH_PASSES for name in order)
    found_boxes = boxes

    def regions() -> list:
        nonlocal found_boxes
        if found_boxes is None:
            found_boxes = candidate_boxes(gray, board.n_corners)
        return found_boxes

    for name in order:
        raw = _accepted(gray, board, name, regions)
        if raw is None:
            continue
        grid = refine_corners(gray, order_corners(gray, raw, board))
        quality = measure_quality(gray, grid, board.object_points()[:, :2])
        return Detection(grid.reshape(-1, 2), quality, name, tried_thorough)
    return Detection(None, None, "", tried_thorough)


# Inner-corner sizes people commonly print, tried by `diagnose_board` (cols >= rows; OpenCV finds either way).
COMMON_BOARDS = ((9, 6), (7, 4), (8, 6), (7, 5), (6, 4), (8, 5), (10, 7), (9, 7), (7, 6), (5, 4), (6, 5),
                 (10, 6), (11, 8), (11, 7), (8, 4), (5, 3), (4, 3), (12, 9), (13, 9), (9, 5))


def diagnose_board(gray: np.ndarray, board: Board) -> str | None:
    """Explain why ``board`` is never found in an image by looking for other board sizes.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8
        An image in which ``board`` was not found.
    board : Board
        The board the user specified.

    Returns
    -------
    hint : str or None
        E.g. ``"found a 9 x 6 board (inner corners) where 7 x 4 was given: is --board wrong?"``, or None when
        no other common size is found either.
    """
    gray = np.ascontiguousarray(gray)
    given = tuple(sorted((board.cols, board.rows), reverse=True))
    # squares counted instead of inner corners is the usual mistake: one less/more each way is tried too
    near = [(board.cols - 1, board.rows - 1), (board.cols + 1, board.rows + 1)]
    candidates = sorted(set(near + list(COMMON_BOARDS)), key=lambda b: (-b[0] * b[1], b))
    for cols, rows in candidates:
        if min(cols, rows) < 2 or tuple(sorted((cols, rows), reverse=True)) == given:
            continue
        probe = Board(cols, rows, board.square_mm)
        boxes = candidate_boxes(gray, probe.n_corners)
        if any(_accepted(gray, probe, name, lambda: boxes) is not None for name in CHEAP_PASSES):
            return (f"found a {cols} x {rows} board (inner corners) where {board.cols} x {board.rows} was given: "
                    "is --board wrong?")
    return None
