"""A checkerboard grown from saddle points: cellkit's own detector, cheaper than OpenCV's on large images.

X-junctions are strong saddles of the intensity (negative Hessian determinant). From the likeliest one
(`_Grower.seed_order`, then the strongest), a grid grows line by line: the first neighbours are the nearest
saddles in each direction joined to it by a black/white edge (a diagonal neighbour lies across one square's
inside, so it is not; squares up to 5 x longer than wide: a board seen steeply), and each new row or
column is predicted from the two before it and taken only when every corner of it is a saddle, on an edge from
its neighbour, with four squares of alternating brightness around it. Growth stops at the board's margin
(the T-junctions there are saddles too, but not X-junctions); a grid of the board's size is a detection. A smaller
grid that stops at the image border is a board the image cuts off (`GrownGrid.cut_off`): no detector can
return all its corners, so where nothing else grew (`GrownGrid.alone`) the costly passes need not try.

It works on one pyramid level (`cellkit.core.calib.detection.detect` tries the level <= 600 px, then the one
<= 1400 px): 3-8 ms per image, where OpenCV's own call takes 30-70 ms on Pose2Sim's 1920 x 1088 photos
(`benchmarks/detect_real.py`). Every corner is a measured saddle (one per line may have lost one square's
contrast to a highlight); every grid is still checked by `cellkit.core.calib.detection.grid.implausible` and
refined at full resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from cellkit.core.calib.board import Board
from cellkit.core.calib.detection.board_search import saddle_peaks

_SNAP = 0.3  # a predicted corner takes the nearest saddle within this x its step from the last corner
_MAX_SEEDS = 24  # seeds by `_Grower.seed_order`, then the `_STRONGEST_SEEDS` strongest saddles
_STRONGEST_SEEDS = 8
_ASPECT = 5.0  # a seed's square may be this x longer than wide (a board ~78 deg off-axis, or steep at a lens's rim)
_RING = 2.2  # x the nearest: the ring holding a moderately tilted square's 4 edge and 4 diagonal neighbours
_MIN_CONTRAST = 12.0  # grey levels across an edge between two corners, at least
# a corner's saddle strength at least this x the grid's median (an X-junction's strength grows with the
# square of its contrast; the weak saddles along edges measured < 0.3 x the corners', OpenCV's stereo set)
_WEAKEST = 0.2
_SATURATED = 250  # grey level: a margin is paper, a glare is white


@dataclass(frozen=True)
class GrownGrid:
    """The largest grid grown on one pyramid level.

    Parameters
    ----------
    corners : ndarray, shape (n_rows, n_cols, 2), float64
        Pixel (x, y) at full resolution of the level's saddles (not yet sub-pixel at full resolution), rows
        along the board's rows (a cut-off grid: at most the board's rows and columns).
    cut_off : bool
        Whether the grid is a board the image border cuts off: smaller than the board, with every missing
        row and column beyond the border.
    alone : bool
        For a cut-off grid: whether no other grid of 6 corners or more grew elsewhere on the level (another
        board may be there, which the other passes could find).
    """

    corners: np.ndarray
    cut_off: bool
    alone: bool = True


def _sample(img: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Grey levels (...) int16 at the nearest pixels to ``xy`` (..., 2), clamped to the image."""
    p = (xy + 0.5).astype(np.intp)  # floor(x + 0.5) for x >= 0; negatives are clamped to 0 anyway
    np.maximum(p, 0, out=p)
    np.minimum(p, (img.shape[1] - 1, img.shape[0] - 1), out=p)
    return img[p[..., 1], p[..., 0]].astype(np.int16)


# sample points of `_corner_contrast` as q + a t + b rot90(t) + c n: two across the middle of the edge from
# the last corner, then the four squares around q in turn
_ALONG_T = np.array([-0.5, -0.5, 0.25, 0.25, -0.25, -0.25])[:, None, None]
_ACROSS_T = np.array([0.2, -0.2, 0.0, 0.0, 0.0, 0.0])[:, None, None]
_ALONG_N = np.array([0.0, 0.0, 0.25, -0.25, -0.25, 0.25])[:, None, None]


def _edge_contrast(img: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|brightness difference| across the middle of each segment a -> b (n, 2): large on a checker edge, ~0
    across a square's inside (a diagonal neighbour)."""
    normal = (b - a)[:, ::-1] * (-0.2, 0.2)
    mid = (a + b) / 2
    v = _sample(img, np.stack([mid + normal, mid - normal]))
    return np.abs(v[0] - v[1])


def _corner_contrast(img: np.ndarray, last: np.ndarray, q: np.ndarray, n: np.ndarray) -> np.ndarray:
    """The smaller of two contrasts at each new corner q (m, 2), one step from ``last`` (m, 2), its neighbour
    in its own line ``n`` (m, 2) away: across the edge last -> q (`_edge_contrast`), and the smallest
    brightness difference between neighbouring squares around q, sampled at q +- (t +- n) / 4 for the step t.
    The second is large at a checker X-junction and ~0 at the T-junctions where the outer squares meet the
    board's margin (also saddles, and on an edge); a quarter step stays inside outer squares printed half as
    wide (OpenCV's stereo board)."""
    t = q - last
    v = _sample(img, q + _ALONG_T * t + _ACROSS_T * (t[:, ::-1] * (-1.0, 1.0)) + _ALONG_N * n)
    quad = v[2:]
    x = np.abs(quad - quad[[3, 0, 1, 2]]).min(axis=0)
    return np.minimum(np.abs(v[0] - v[1]), x)


def _along_lines(q: np.ndarray, step: np.ndarray, lengths: list[int]) -> np.ndarray:
    """Each corner's step to its neighbour in its own line, for lines of ``lengths`` corners stacked in q
    (m, 2); a lone corner turns ``step`` by 90 deg."""
    d = np.empty_like(q)
    d[:-1] = q[1:] - q[:-1]
    start = 0
    for m in lengths:
        end = start + m
        if m < 2:
            d[start] = step[start, ::-1] * (-1.0, 1.0)
        else:
            d[end - 1] = d[end - 2]  # the last corner of a line has no next one: its previous step
        start = end
    return d


class _Grower:
    """Grows grids over one level's saddles (``pts`` (n, 2) px, ``img`` the level's grey image)."""

    def __init__(self, img: np.ndarray, pts: np.ndarray, strength: np.ndarray):
        self.img, self.pts, self.strength = img, pts, strength
        self.strength_pad = np.append(strength, -np.inf)  # index n: no neighbour found
        self.tree = cKDTree(pts)
        self.max_xy = np.array([img.shape[1] - 1, img.shape[0] - 1], np.float64)

    def snap(self, lines: list[tuple[np.ndarray, np.ndarray]], threshold: float,
             weakest: float) -> list[np.ndarray | None]:
        """For each line of predicted corners (pred (m, 2), each ``step`` (m, 2) from the last corner), the
        indices of the saddles there, or None when any is missing, weaker than ``weakest`` or not an
        X-junction on an edge. Lines go together (one tree query, one image lookup): Python's overhead per
        call, not the arithmetic, is what growing costs."""
        pred = np.concatenate([p for p, _ in lines])
        step = np.concatenate([t for _, t in lines])
        reach = _SNAP * np.hypot(step[:, 0], step[:, 1])
        dist, idx = self.tree.query(pred, k=4, distance_upper_bound=float(reach.max()))
        # weak saddles line the edges between corners (blur, JPEG): the nearest strong one within reach
        ok = (dist <= reach[:, None]) & (self.strength_pad[idx] >= weakest)
        found = ok.any(axis=1)
        idx = idx[np.arange(len(pred)), np.argmax(ok, axis=1)]
        q = self.pts[np.minimum(idx, len(self.pts) - 1)]
        bad = _corner_contrast(self.img, pred - step, q, _along_lines(q, step, [len(p) for p, _ in lines])) < threshold
        out: list[np.ndarray | None] = []
        start = 0
        for p, _ in lines:
            m, end = len(p), start + len(p)
            miss = np.flatnonzero(bad[start:end])
            # a highlight or a smudge may take one square's contrast away from one inner corner of a line:
            # a saddle where it was predicted still counts
            fine = found[start:end].all() and (len(miss) == 0 or (m >= 4 and len(miss) == 1 and 0 < miss[0] < m - 1))
            out.append(idx[start:end] if fine else None)
            start = end
        return out

    def seed_order(self) -> np.ndarray:
        """Saddle indices, the likeliest board corners first: most neighbours joined by a strong edge (an
        inner corner has 4, a diagonal neighbour none), then strongest. Scenes with blinds or shelves have
        many stronger saddles than the board's (Pose2Sim: the board's strongest ranked 106th)."""
        n = len(self.pts)
        dist, idx = self.tree.query(self.pts, k=min(9, n))
        nb = np.minimum(idx[:, 1:], n - 1)
        ok = np.isfinite(dist[:, 1:]) & (self.strength[nb] >= _WEAKEST * self.strength[:, None])
        a = np.repeat(self.pts, nb.shape[1], axis=0)
        contrast = _edge_contrast(self.img, a, self.pts[nb.ravel()]).reshape(nb.shape)
        contrast[~ok] = 0
        edges = contrast >= np.maximum(0.5 * contrast.max(axis=1, keepdims=True), _MIN_CONTRAST)
        return np.lexsort((-self.strength, -np.minimum(edges.sum(axis=1), 4)))

    def seed(self, k: int) -> tuple[np.ndarray, float] | None:
        """A 2 x 2 grid of saddle indices around saddle ``k`` and its edge contrast threshold, or None."""
        s = self.pts[k]
        dist, idx = self.tree.query(s, k=min(64, len(self.pts)))
        ok = np.isfinite(dist) & (dist > 0)
        ok[ok] &= self.strength[idx[ok]] >= _WEAKEST * self.strength[k]
        dist, idx = dist[ok], idx[ok]
        if len(idx) < 3:
            return None
        near = dist < _ASPECT * dist[0]
        idx = idx[near]
        cand = self.pts[idx]
        contrast = _edge_contrast(self.img, np.repeat(s[None], len(cand), 0), cand)
        # the contrast to expect of an edge, from the nearest ring only: farther segments sample farther from
        # the edges they cross (3 steps along a line, 2 + 1 across), so on small blurred squares they score
        # more than the true neighbours
        best = float(contrast[dist[near] < _RING * dist[0]].max())
        if best < _MIN_CONTRAST:
            return None
        edges = _nearest_per_direction(cand - s, contrast >= 0.5 * best)[:4]
        threshold = max(_MIN_CONTRAST, 0.4 * best)
        # a corner on the board's side has edge neighbours on one side only: try each square it touches
        for a in edges:
            for b in edges:
                u, v = cand[a] - s, cand[b] - s
                if a > b or abs(u @ v) >= 0.75 * np.sqrt((u @ u) * (v @ v)):
                    continue
                if _corner_contrast(self.img, (s + u)[None], s[None], v[None])[0] < threshold:
                    continue  # not the square between u and v (another pair may be: a steep board has long diagonals)
                far = self.snap([((s + u + v)[None], v[None])], threshold, _WEAKEST * self.strength[k])[0]
                if far is not None and len({k, idx[a], idx[b], int(far[0])}) == 4:
                    return np.array([[k, idx[a]], [idx[b], far[0]]]), threshold
        return None

    def grow(self, grid: np.ndarray, threshold: float, limit: int) -> tuple[np.ndarray, list[str]]:
        """Extend a grid of saddle indices (r, c) by whole rows and columns while every corner is found.

        Returns the grid and how each side (last column, first column, last row, first row) ended:
        ``"outside"`` (the next corners would lie beyond the image), ``"margin"`` (uniform beyond the last corners, as a board's
        margin is) or ``"open"``.
        """
        ends = [""] * 4
        used = np.zeros(len(self.pts), bool)
        used[grid.ravel()] = True
        weakest = _WEAKEST * float(np.median(self.strength[grid]))
        while not all(ends):
            for sides in ((0, 1), (2, 3)):  # both ends of one axis at once: their lines have one length
                lines = []
                for side in sides:
                    if ends[side]:
                        continue
                    xy = self.pts[_side_view(grid, side)]  # the side's last line last
                    step = xy[:, -1] - xy[:, -2]
                    pred = xy[:, -1] + step
                    if xy.shape[1] >= 3:  # half the change of step: perspective and lens bending
                        pred += 0.5 * (step - (xy[:, -2] - xy[:, -3]))
                    beyond = self._beyond(pred)
                    if beyond > 0:
                        # a corner line within a level pixel of the border is no saddle peak: only a prediction
                        # clearly past the border says the board runs out of the image
                        clear = beyond >= max(2.0, 0.25 * float(np.median(np.hypot(step[:, 0], step[:, 1]))))
                        ends[side] = "outside" if clear else "open"
                    elif max(grid.shape) >= limit:
                        ends[side] = self._end(xy[:, -1], step, threshold)
                    else:
                        lines.append((side, xy[:, -1], step, pred))
                if not lines:
                    continue
                for (side, last, step, _), idx in zip(lines, self.snap([(p, t) for _, _, t, p in lines],
                                                                       threshold, weakest)):
                    if idx is None or used[idx].any() or len(set(idx.tolist())) < len(idx):
                        ends[side] = self._end(last, step, threshold)
                        continue
                    used[idx] = True
                    grid = _attach(grid, idx, side)
                weakest = _WEAKEST * float(np.median(self.strength[grid]))
        return grid, ends

    def _end(self, last: np.ndarray, step: np.ndarray, threshold: float) -> str:
        return "margin" if self._margin(last, step, threshold) else "open"

    def _margin(self, last: np.ndarray, step: np.ndarray, threshold: float) -> bool:
        """Whether the image is uniform across each line 1.25 steps beyond the last corners (m, 2), as on a
        board's margin (outer squares full or half wide), for at least 3 in 4 of them, and not saturated: a
        glare across the squares is uniform too (it made a 7 x 4 board pass for a bounded 5 x 4 one)."""
        beyond = last + 1.25 * step
        if not self._inside(beyond):
            return False
        uniform = _edge_contrast(self.img, beyond - 0.2 * step, beyond + 0.2 * step) < 0.5 * threshold
        return float(np.mean(uniform & (_sample(self.img, beyond) < _SATURATED))) >= 0.75

    def _inside(self, xy: np.ndarray) -> bool:
        return self._beyond(xy) <= 0

    def _beyond(self, xy: np.ndarray) -> float:
        """How far the farthest of ``xy`` (m, 2) lies outside the image, level px (<= 0: all inside)."""
        return float(max(-xy.min(), (xy - self.max_xy).max()))


def _nearest_per_direction(offsets: np.ndarray, edge: np.ndarray) -> np.ndarray:
    """The edge neighbours (``edge`` (m,) bool) among ``offsets`` (m, 2), nearest first, each the nearest in its
    direction: every odd step along a grid line crosses an edge too, and on a steep board the third one along
    the short step is as far as the first along the long one, with more contrast."""
    length = np.hypot(offsets[:, 0], offsets[:, 1])
    order = np.flatnonzero(edge)[np.argsort(length[edge])]
    unit = offsets[order] / length[order, None]
    behind = np.triu(unit @ unit.T >= 0.95, 1).any(axis=0)  # a nearer edge neighbour lies the same way
    return order[~behind]


def _side_view(grid: np.ndarray, side: int) -> np.ndarray:
    """The grid as lines ending at ``side``: (lines, steps) with the side's corners in the last column."""
    return grid if side == 0 else grid[:, ::-1] if side == 1 else grid.T if side == 2 else grid.T[:, ::-1]


def _attach(grid: np.ndarray, idx: np.ndarray, side: int) -> np.ndarray:
    """The grid with the line of saddle indices ``idx`` added at ``side`` (`_side_view`'s numbering)."""
    if side == 0:
        return np.column_stack([grid, idx])
    if side == 1:
        return np.column_stack([idx, grid])
    if side == 2:
        return np.vstack([grid, idx[None]])
    return np.vstack([idx[None], grid])


def _grown_grids(level: np.ndarray, limit: int):
    """Yield (saddle points (n, 2) level px, grid of their indices (r, c), how its sides ended) for each grid
    grown on ``level`` from the likeliest seeds, each seed on no earlier grid; at most ``limit`` per line."""
    pts, strength = saddle_peaks(level)
    if len(pts) < 4:
        return
    grower = _Grower(level, pts, strength)
    used = np.zeros(len(pts), bool)
    # and the strongest saddles: on a board seen steeply, the nearest saddles all lie along the short step,
    # so its corners have 2 edge neighbours where clutter has 3-5 (the sweep's oblique views)
    seeds = np.concatenate([grower.seed_order()[:_MAX_SEEDS], np.arange(min(_STRONGEST_SEEDS, len(pts)))])
    for k in seeds[np.sort(np.unique(seeds, return_index=True)[1])]:
        start = None if used[k] else grower.seed(int(k))
        if start is None:
            continue
        grid, ends = grower.grow(*start, limit=limit)
        # a grid stuck on a faint corner (small blurred squares) leaves its other corners to seed again
        used[(start[0] if "open" in ends else grid).ravel()] = True
        yield pts, grid, ends


def grow_grid(level: np.ndarray, scale: int, board: Board) -> GrownGrid | None:
    """The board's grid grown on one pyramid level, or the largest cut-off part of it, or None.

    Parameters
    ----------
    level : ndarray, shape (h, w), uint8
        The pyramid level (``cv2.pyrDown`` applied log2(scale) times to the image).
    scale : int
        The level's downscale factor; level pixel x is full-resolution pixel x * scale.
    board : Board
        The board sought (any checkerboard; a square one has no orientation, its grid comes as grown).

    Returns
    -------
    GrownGrid or None
        ``corners`` (board.rows, board.cols, 2) when a grid of the board's size grew (either order of its
        corners), else the largest cut-off grid, else None.
    """
    best: np.ndarray | None = None  # the largest cut-off grid, in the board's orientation
    grown: list[np.ndarray] = []  # every grid of 6 corners or more, (n, 2) level px
    pts = np.zeros((0, 2))
    for pts, grid, ends in _grown_grids(level, max(board.rows, board.cols) + 1):
        shape = grid.shape
        if shape in ((board.rows, board.cols), (board.cols, board.rows)):
            # OpenCV too takes a board whose outer squares the image border cuts (its threshold image gets a
            # white frame); a larger board than --board, cut so, is its and this detector's blind spot
            xy = pts[grid] * scale
            return GrownGrid(xy if shape == (board.rows, board.cols) else xy.transpose(1, 0, 2), False)
        if grid.size >= 6:
            grown.append(pts[grid.ravel()])
        turned = _cut_off(shape, ends, board)
        if turned is not None and (best is None or grid.size > best.size):
            best = grid.T if turned else grid
    if best is None:
        return None
    box = pts[best.ravel()]
    reach = 1.5 * float(np.median(np.linalg.norm(np.diff(pts[best], axis=1), axis=-1))) if best.shape[1] > 1 else 0.0
    lo, hi = box.min(axis=0) - reach, box.max(axis=0) + reach
    return GrownGrid(pts[best] * scale, True, all(_within(g, lo, hi) for g in grown))


def _within(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether most of ``points`` (n, 2) lie in the box lo..hi (2,): a grid grown on the same board."""
    return bool(np.mean(((points >= lo) & (points <= hi)).all(axis=1)) >= 0.5)


def bounded_grid_shape(level: np.ndarray, max_side: int = 30) -> tuple[int, int] | None:
    """The size of the largest whole board grown on one pyramid level, to tell a user which board an image shows.

    Parameters
    ----------
    level : ndarray, shape (h, w), uint8
    max_side : int
        Corners per line at most.

    Returns
    -------
    (rows, cols) or None
        Inner corners of the largest grid of at least 3 x 3 with a margin on all four sides (a glare can pass
        for a margin: `cellkit.core.calib.detection.detect.diagnose_board` confirms the size before naming it).
    """
    best: tuple[int, int] | None = None
    for _, grid, ends in _grown_grids(level, max_side):
        if ends == ["margin"] * 4 and min(grid.shape) >= 3 and (best is None or grid.size > best[0] * best[1]):
            best = grid.shape
    return best


def _cut_off(shape: tuple[int, int], ends: list[str], board: Board) -> bool | None:
    """Whether a grid of ``shape`` whose sides ended so (`_Grower.grow`) is a part of the board the image cuts
    off: every side at the border or at a margin, in either orientation no larger than the board, and each
    short dimension running out of the image. None when it is not; else whether it lies turned against the
    board (its rows along the board's columns)."""
    rows, cols = shape
    if rows * cols < max(6, board.n_corners // 3) or any(end == "open" for end in ends):
        return None
    for turned, (want_r, want_c) in enumerate(((board.rows, board.cols), (board.cols, board.rows))):
        if rows > want_r or cols > want_c or (rows, cols) == (want_r, want_c):
            continue
        short_cols_ok = cols == want_c or "outside" in ends[:2]
        short_rows_ok = rows == want_r or "outside" in ends[2:]
        if short_cols_ok and short_rows_ok:
            return bool(turned)
    return None
