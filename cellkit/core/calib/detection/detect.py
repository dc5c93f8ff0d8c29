"""Checkerboard corner detection: a cheap-first cascade, scaled sub-pixel refinement, one corner order.

Passes (names in `Detection.pass_name`), in cascade order; ``benchmarks/detect.py`` measures them:

``grid``, then ``grid_fine`` after ``small`` (cheap)
    cellkit's own detector (`cellkit.core.calib.detection.saddle_grid`): a grid grown from saddle points on
    the pyramid level <= 600 px, then on the level <= 1400 px, the corners refined on every finer level.
    3-8 ms where OpenCV's own call takes 30-70 ms on 1920 x 1088 photos. A board the image border cuts off
    (every missing corner row or column beyond it) is the reason ``partial: ...`` when no pass finds a board;
    where the grid levels saw nothing else, the full-image passes are not tried.
``small`` (cheap), ``small_thresh`` (after ``grid_fine``, where every image should show the board)
    ``cv2.findChessboardCorners`` on a pyramid level <= 600 px, without thresholding (`SMALL_ATTEMPTS`) and then
    with adaptive thresholding (`THRESH_ATTEMPTS`, a glare across the board), the corners refined on every
    finer level: 1-4 and ~10 ms, finds boards with squares of ~10 px and more.
``roi`` (cheap)
    Clusters of saddle points on an image pyramid give candidate regions (`cellkit.core.calib.detection.board_search`);
    each is cropped and resampled so squares are ~11 px wide, and the classic detector runs on the crop
    (1-2 ms each). Small distant boards survive this, where a plain 0.5x downscale loses them.
``full``, then ``roi_sb`` (thorough)
    ``cv2.findChessboardCorners`` on the image, with adaptive thresholding and then without (`FULL_ATTEMPTS`):
    where a camera of a rig missed a board the others saw, and for close-ups. An image of a one-camera session
    (`EXPECTED_PASSES`) skips it: since the grid passes grow boards seen steeply, it added no board plain
    OpenCV found on the real sets or on 960 boards drawn into real photographs (`benchmarks/detect_real.py`,
    `detect_sweep.py`, seeds 0-3); it found about 1 board in 240 views that plain OpenCV misses too (a
    sheared board 67 deg off-axis) and cost 200-300 ms per miss. Then ``cv2.findChessboardCornersSB`` on the
    most board-like crop (a second crop found no more boards), and only when its saddles are even enough
    (`cellkit.core.calib.detection.board_search.looks_like_board`): texture is not.
``sb``, ``classic``, ``sb_exhaustive`` (close-ups, or by name)
    Full-frame SB, plain OpenCV's full-frame call (adaptive threshold, normalise), SB with ``CALIB_CB_EXHAUSTIVE |
    CALIB_CB_ACCURACY``: 0.2-1 s per image, and on the synthetic cells they found no board the passes
    above missed; close-ups, which should show the board, try them (`CLOSEUP_PASSES`).

SB is kept out of the cheap passes because it spends ~100 ms failing on any image without a board, even a
small one. Every grid is checked (near-projective, block by block of 3 x 3 corners where lens distortion
bends it; alternating square colours; not part of a larger board), and a miss names its reason
(`Detection.reason`). A few misplaced corners are put back on the grid (a homography bent smoothly, so a
fisheye board keeps its corners), and ``cv2.cornerSubPix`` refines at full resolution with
a half-window of 0.35 x the smallest corner spacing (clamped to 2..11 px): a fixed window pulls corners
toward their neighbours on small squares. That beats SB's own sub-pixel output (measured on rendered
1280 x 720 views with 4-12 px squares: mean error 0.06 px, against 0.19 px for raw SB and 0.11 px for SB
with ``CALIB_CB_ACCURACY``). A corner it cannot refine (the saddle beyond its window) starts again where its
refined neighbours put it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.detection.board_search import candidate_boxes, crop_for, looks_like_board, uncrop
from cellkit.core.calib.detection.grid import MIN_SPACING_PX, implausible, order_corners, plausible, refine_corners
from cellkit.core.calib.detection.quality import ViewQuality, corner_spacing, measure_quality
from cellkit.core.calib.detection.saddle_grid import bounded_grid_shape, grow_grid

__all__ = ["Detection", "ViewQuality", "detect_corners", "diagnose_board", "CHEAP_PASSES", "THOROUGH_PASSES",
           "EXPECTED_PASSES"]

CHEAP_PASSES = ("grid", "small", "grid_fine", "roi")  # the ROI pass last: only it needs the candidate regions
# Plain OpenCV's own full-frame call ("classic") is no thorough pass: with "full" and the ROI passes it found no
# board more on either corpus below, and on an image with a partial board or none it spent 250-500 ms (1920 x 1088)
THOROUGH_PASSES = ("full", "roi_sb")
EXPECTED_PASSES = ("grid", "small", "grid_fine", "small_thresh", "roi", "roi_sb")  # thorough=True: no "full"
# close-ups are meant to show the board, so up to ~1.5 s more per miss is worth it there
CLOSEUP_PASSES = ("full", "roi_sb", "sb", "classic")
EXTRA_PASSES = ("sb", "sb_exhaustive", "classic")  # full-frame passes: rarely add a board, cost 0.2-1 s

# The classic detector's attempts, in order: (the pyramid level's longer side at most, px; flags); "small" is
# cheap, "full" thorough. Chosen by cost among every order of up to four attempts, over the real sets
# (benchmarks/detect_real.py, 78 images) and 200 boards drawn into real lab frames (benchmarks/detect_sweep.py):
# a level <= 600 px without thresholding finds most boards in 1-4 ms; the full image with adaptive thresholding
# and then without found, with the ROI passes, every board plain OpenCV's call found on either. FAST_CHECK is
# left out: there it made found boards slower (11 against 6 ms) and lost half the fisheye views at 400 px.
SMALL_ATTEMPTS = ((600, 0),)
THRESH_ATTEMPTS = ((600, cv2.CALIB_CB_ADAPTIVE_THRESH),)  # "small_thresh": a glare (Pose2Sim cam03_06_int.jpg)
FULL_ATTEMPTS = ((1 << 30, cv2.CALIB_CB_ADAPTIVE_THRESH), (1 << 30, 0))
_LEVEL_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.01)
PARTIAL = "partial: "  # how `Detection.reason` starts for a board the image cuts off
GRID_LEVELS_PX = (600, 1400)  # "grid" and "grid_fine" work on the finest pyramid level at most this long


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
        Whether the thorough passes were tried, or need not be (a board the image cuts off), so that a
        cached miss is not retried needlessly.
    reason : str
        Why the board was not found (``""`` when it was): no pass found a grid, or the grids found were
        refused (the first refusal is named).
    """

    corners: np.ndarray | None
    quality: ViewQuality | None
    pass_name: str
    thorough: bool = False
    reason: str = ""

    @property
    def found(self) -> bool:
        return self.corners is not None

    @property
    def partial(self) -> bool:
        """Whether the image border cuts the board off (the grid passes saw part of it)."""
        return self.reason.startswith(PARTIAL)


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
            if plausible(gray, full, board):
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
            if plausible(gray, full, board):
                return full
    return None


def _pyramid(gray: np.ndarray, longest: int) -> list[tuple[np.ndarray, int]]:
    """(level, scale) from the image itself (scale 1) down to the first level at most ``longest`` px long."""
    levels = [(gray, 1)]
    while max(levels[-1][0].shape) > longest:
        levels.append((cv2.pyrDown(levels[-1][0]), levels[-1][1] * 2))
    return levels


def _pyramid_level(levels: list[tuple[np.ndarray, int]], longest: int) -> tuple[np.ndarray, int]:
    """The finest level whose longer side is at most ``longest`` (the coarsest when none is)."""
    fitting = [lv for lv in levels if max(lv[0].shape) <= longest]
    return fitting[0] if fitting else levels[-1]


def _pass_attempts(gray: np.ndarray, board: Board, attempts: tuple) -> np.ndarray | None:
    """Classic detector on the pyramid levels of ``attempts`` (`SMALL_ATTEMPTS`, `FULL_ATTEMPTS`): plausible
    corners at full resolution, or None.

    "small" takes 1-4 ms and finds boards with squares of ~10 px and more; SB is no cheaper on a small image: it
    spends ~100 ms failing on any image without a board. (Trying first the attempt that found a camera's
    previous board made no difference on the real sets: 1.41 against 1.36 x plain OpenCV.)
    """
    levels = _pyramid(gray, min(longest for longest, _ in attempts))
    tried = set()
    for longest, flags in attempts:
        small, scale = _pyramid_level(levels, longest)
        if (scale, flags) in tried:
            continue
        tried.add((scale, flags))
        ok, corners = cv2.findChessboardCorners(small, board.pattern_size, flags=flags)
        if ok:
            full = _up_the_pyramid(levels, corners.reshape(-1, 2), scale, board)
            if plausible(gray, full, board):
                return full
    return None


def _up_the_pyramid(levels: list[tuple[np.ndarray, int]], corners: np.ndarray, scale: int, board: Board) -> np.ndarray:
    """Corners found on the level of ``scale``, refined on every finer level but the image itself.

    A corner found 4 or 8 x smaller is a few full-resolution pixels off: refined at full resolution at once,
    some converged to a neighbouring saddle or were put back (Pose2Sim's portrait photos, pooled RMS 0.21 ->
    0.90 px). pyrDown centres level pixel x on full-resolution pixel x * scale.
    """
    pts = corners.reshape(-1, 1, 2).astype(np.float32)
    by_scale = dict((s, img) for img, s in levels)
    while scale > 1:
        level = by_scale[scale]
        spacing = corner_spacing(pts.reshape(board.rows, board.cols, 2).astype(np.float64))
        half = int(np.clip(round(0.35 * spacing), 2, 5))
        pts = cv2.cornerSubPix(level, pts, (half, half), (-1, -1), _LEVEL_CRITERIA)
        pts, scale = pts * 2, scale // 2
    return pts.reshape(-1, 2).astype(np.float64)


class _CutOff(Exception):
    """A grid pass saw a board the image border cuts off (no pass can return all its corners); ``alone``: and
    no other grid grew on its level, where another board might be."""

    def __init__(self, reason: str, alone: bool):
        super().__init__(reason)
        self.alone = alone


def _pass_grid(gray: np.ndarray, board: Board, longest: int) -> np.ndarray | None:
    """cellkit's own detector (`cellkit.core.calib.detection.saddle_grid`) on the finest pyramid level at most
    ``longest`` px, the corners refined up the pyramid; raises `_CutOff` for a board the image cuts off."""
    levels = _pyramid(gray, longest)
    level, scale = levels[-1]
    grown = grow_grid(level, scale, board)
    if grown is None:
        return None
    rows, cols = grown.corners.shape[:2]
    if grown.cut_off:
        raise _CutOff(f"{PARTIAL}the image border cuts the board off (a {rows} x {cols} part of its {board.rows} x "
                      f"{board.cols} corners grown)", grown.alone)
    full = _up_the_pyramid(levels, grown.corners.reshape(-1, 2) / scale, scale, board)
    return full if plausible(gray, full, board) else None


def _pass_classic(gray: np.ndarray, board: Board) -> np.ndarray | None:
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(gray, board.pattern_size, flags=flags)
    return corners.reshape(-1, 2).astype(np.float64) if ok else None


_ROI_PASSES: dict[str, Callable[[np.ndarray, Board, list], np.ndarray | None]] = {
    "roi": _pass_roi,
    "roi_sb": _pass_roi_sb,
}
_PASSES: dict[str, Callable[[np.ndarray, Board], np.ndarray | None]] = {
    "grid": lambda gray, board: _pass_grid(gray, board, GRID_LEVELS_PX[0]),
    "grid_fine": lambda gray, board: _pass_grid(gray, board, GRID_LEVELS_PX[1]),
    "small": lambda gray, board: _pass_attempts(gray, board, SMALL_ATTEMPTS),
    "small_thresh": lambda gray, board: _pass_attempts(gray, board, THRESH_ATTEMPTS),
    "full": lambda gray, board: _pass_attempts(gray, board, FULL_ATTEMPTS),
    "sb": lambda gray, board: _find_sb(gray, board),
    "sb_exhaustive": lambda gray, board: _find_sb(gray, board, cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY),
    "classic": _pass_classic,
}
_GRID_PASSES = ("grid", "grid_fine")  # cellkit's own detector; the others are OpenCV's
_CHECKED = (*_GRID_PASSES, "small", "small_thresh", "full", "roi", "roi_sb")  # they return only plausible grids


def _raw(gray: np.ndarray, board: Board, name: str, regions: Callable[[], list]) -> np.ndarray | None:
    if min(board.cols, board.rows) < 3 and name not in _GRID_PASSES:
        return None  # OpenCV's detectors raise on a board with 2 corners a side
    return _ROI_PASSES[name](gray, board, regions()) if name in _ROI_PASSES else _PASSES[name](gray, board)


def _accepted(gray: np.ndarray, board: Board, name: str, regions: Callable[[], list]) -> np.ndarray | None:
    """Raw corners from pass ``name`` when they pass the plausibility checks, else None."""
    try:
        raw = _raw(gray, board, name, regions)
    except _CutOff:
        return None
    return raw if raw is not None and (name in _CHECKED or plausible(gray, raw, board)) else None


def detect_corners(gray: np.ndarray, board: Board, *, thorough: bool = False,
                   passes: tuple[str, ...] | None = None, boxes: list | None = None) -> Detection:
    """Find the board's inner corners in one image.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8
        Grey image; not modified.
    board : Board
        A checkerboard with both dimensions of one parity (8 x 6, 7 x 5) looks the same after a half
        turn: its corners come in ROS camera_calibration's order (corner 0 above the last one), and
        `cellkit.core.calib.half_turn` makes that order agree across cameras.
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
        Corners (n_points, 2) in board order, refined to sub-pixel, with their quality; or not found,
        with the reason.

    Raises
    ------
    BoardError
        For a square checkerboard (cols == rows), whose corner order a quarter turn changes.
    """
    board.require_orderable()
    gray = np.ascontiguousarray(gray)
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError(f"detect_corners needs a 2-D uint8 image, got {gray.dtype} {gray.shape}")
    order = passes if passes is not None else EXPECTED_PASSES if thorough else CHEAP_PASSES
    tried_thorough = any(name in THOROUGH_PASSES for name in order)
    found_boxes = boxes

    def regions() -> list:
        nonlocal found_boxes
        if found_boxes is None:
            found_boxes = candidate_boxes(gray, board.n_corners)
        return found_boxes

    if min(gray.shape) < 3 * MIN_SPACING_PX:  # too small for any board (OpenCV's thresholding fails there)
        return Detection(None, None, "", True, f"the image ({gray.shape[1]} x {gray.shape[0]} px) is too small for a board")
    refusal = partial = ""
    cuts: list[bool] = []  # per grid level that saw a board the border cuts off: whether no other grid grew there
    for name in order:
        if name in THOROUGH_PASSES and cuts and all(cuts):
            continue  # the grid levels saw only that board: the full-image passes cannot return it either
        try:
            raw = _raw(gray, board, name, regions)
        except _CutOff as cut:  # another pass may still find another, whole board (a second board, a floor)
            partial = partial or str(cut)
            cuts.append(cut.alone)
            continue
        why = implausible(gray, raw, board) if raw is not None and name not in _CHECKED else None
        if raw is None or why is not None:
            refusal = refusal or (f"a grid was found ({name} pass) but refused: {why}" if why else "")
            continue
        grid = refine_corners(gray, order_corners(gray, raw, board))
        quality = measure_quality(gray, grid, board.object_points()[:, :2])
        return Detection(grid.reshape(-1, 2), quality, name, tried_thorough)
    passes_tried = ", ".join(order)
    return Detection(None, None, "", tried_thorough or bool(cuts and all(cuts)),
                     partial or refusal or f"no {board.cols} x {board.rows} board found (passes tried: {passes_tried})")


# Inner-corner sizes people commonly print, tried by `diagnose_board` (cols >= rows; OpenCV finds either way).
COMMON_BOARDS = ((9, 6), (7, 4), (8, 6), (7, 5), (6, 4), (8, 5), (10, 7), (9, 7), (7, 6), (5, 4), (6, 5),
                 (10, 6), (11, 8), (11, 7), (8, 4), (5, 3), (4, 3), (12, 9), (13, 9), (9, 5))


def diagnose_board(gray: np.ndarray, board: Board) -> str | None:
    """Explain why ``board`` is never found in an image by looking for other board sizes: a whole board grown
    from saddle points (any size), then the common sizes and the given one +- 1 each way.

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
    for longest in GRID_LEVELS_PX:  # a whole board grown from saddles tells its size at once, any size
        shape = bounded_grid_shape(_pyramid(gray, longest)[-1][0])
        if shape is None or shape[0] == shape[1] or tuple(sorted(shape, reverse=True)) == given:
            continue
        # a glare passes for a margin: the size counts when a pass finds a whole, plausible board of it
        probe = Board(shape[1], shape[0], board.square_mm)
        if any(_accepted(gray, probe, name, lambda: []) is not None for name in (*_GRID_PASSES, "small")):
            return _size_hint(*sorted(shape, reverse=True), board)
    # squares counted instead of inner corners is the usual mistake: one less/more each way is tried too
    near = [(board.cols - 1, board.rows - 1), (board.cols + 1, board.rows + 1)]
    candidates = sorted(set(near + list(COMMON_BOARDS)), key=lambda b: (-b[0] * b[1], b))
    for cols, rows in candidates:
        if min(cols, rows) < 2 or tuple(sorted((cols, rows), reverse=True)) == given:
            continue
        probe = Board(cols, rows, board.square_mm)
        boxes = candidate_boxes(gray, probe.n_corners)
        if any(_accepted(gray, probe, name, lambda: boxes) is not None for name in ("small", "roi")):
            return _size_hint(cols, rows, board)
    return None


def _size_hint(cols: int, rows: int, board: Board) -> str:
    return f"found a {cols} x {rows} board (inner corners) where {board.cols} x {board.rows} was given: is --board wrong?"
