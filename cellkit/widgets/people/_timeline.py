"""The clip at a glance for the view-selection inspector, in one Bokeh figure (one canvas to repaint per
step): per frame and camera whether it was selected (and whether the labels agree), a row of the frames
where selection and labels disagree, a band with the per-frame nDCG, and the current frame; a click
anywhere jumps to that frame (a tap or a double tap: Bokeh reports a second click within 300 ms as a
double tap, which a TapTool's selection misses)."""

from __future__ import annotations

import numpy as np
from bokeh.events import DoubleTap, Tap
from bokeh.models import ColumnDataSource, FixedTicker, Range1d, Span
from bokeh.plotting import figure

# RGB of a cell: selected and labelled, selected only, labelled only, neither (labelled frame),
# selected in an unlabelled frame, nothing (unlabelled frame)
BOTH, EXTRA, MISSED, NEITHER = (40, 170, 60), (250, 150, 0), (225, 40, 40), (232, 232, 232)
CHOSEN, BLANK = (40, 120, 250), (246, 246, 246)
DISAGREE = "#d01c1c"
NDCG_LOW, NDCG_HIGH = -2.8, -0.7  # the band of the nDCG line (nDCG 0 -> 1)


def _rgba(rgb) -> np.uint32:
    return np.array([*rgb, 255], dtype=np.uint8).view(np.uint32)[0]


def cell_colors(selected: np.ndarray, labelled: np.ndarray, has_label: np.ndarray) -> np.ndarray:
    """Packed RGBA (C, F) uint32 of every camera and frame (see the module's colour table)."""
    sel, lab = np.asarray(selected, bool).T, np.asarray(labelled, bool).T
    has = np.broadcast_to(np.asarray(has_label, bool), sel.shape)
    out = np.where(has, np.where(sel & lab, _rgba(BOTH), np.where(sel, _rgba(EXTRA),
                                                                  np.where(lab, _rgba(MISSED), _rgba(NEITHER)))),
                   np.where(sel, _rgba(CHOSEN), _rgba(BLANK)))
    return out.astype(np.uint32)


class Timeline:
    """The selection grid of a clip (and, with ``labels``, its disagreement row and nDCG band).

    ``on_jump(index)`` is called with the frame index clicked.
    """

    def __init__(self, cameras, n_frames: int, on_jump, labels: bool = True, width: int = 1200):
        self.cameras, self.n_frames, self._on_jump = list(cameras), int(n_frames), on_jump
        C, F = len(self.cameras), max(int(n_frames), 1)
        bottom = NDCG_LOW - 0.1 if labels else -0.5
        top = C + 0.5 if labels else C - 0.5
        legend = ("green selected and labelled, orange selected only, red labelled only · top row: frames that "
                  "disagree · bottom: nDCG" if labels else "blue: selected")
        self.figure = fig = figure(width=width, height=int(40 + 21 * (top - bottom)),
                                   tools="xpan,xwheel_zoom,reset", active_scroll="xwheel_zoom",
                                   x_range=Range1d(-0.5, F - 0.5, bounds=(-0.5, F - 0.5)), y_range=Range1d(bottom, top),
                                   title=f"timeline · click to jump · {legend}")
        fig.name = "ck-timeline"  # browser tests find its view by this name
        fig.toolbar.logo = None
        fig.grid.visible = False
        fig.title.text_font_size = "11px"
        ticks = {C - 1 - c: name for c, name in enumerate(self.cameras)}
        if labels:
            ticks |= {C: "≠", (NDCG_LOW + NDCG_HIGH) / 2: "nDCG"}
        fig.yaxis.ticker = FixedTicker(ticks=sorted(ticks))
        fig.yaxis.major_label_overrides = ticks
        fig.xaxis.axis_label = "frame index"
        self._image = ColumnDataSource(dict(image=[np.zeros((C, F), np.uint32)], x=[-0.5], y=[-0.5], dw=[F], dh=[C]))
        fig.image_rgba(image="image", x="x", y="y", dw="dw", dh="dh", source=self._image)
        self._marks = ColumnDataSource(dict(x=[]))
        self._ndcg = ColumnDataSource(dict(x=[], y=[]))
        if labels:
            fig.rect(x="x", y=C, width=1, height=0.8, source=self._marks, fill_color=DISAGREE, line_color=DISAGREE)
            for level in (NDCG_LOW, NDCG_HIGH):
                fig.add_layout(Span(location=level, dimension="width", line_color="#cccccc", line_width=1))
            fig.line("x", "y", source=self._ndcg, line_color="#4a7bd0", line_width=1.5)
        fig.on_event(Tap, self._on_tap)  # the event's data x is the frame index, no hit glyph needed
        fig.on_event(DoubleTap, self._on_tap)
        # on the overlay layer: moving it repaints that layer only, not the grid under it (every step)
        self._cursor = Span(location=0, dimension="height", line_color="#111111", line_width=2, level="overlay")
        fig.add_layout(self._cursor)

    def update(self, selected: np.ndarray, labelled: np.ndarray, has_label: np.ndarray, disagree: np.ndarray,
               ndcg: np.ndarray) -> None:
        """Redraw the grid (selection (F, C) against labels), the disagreement row and the nDCG line."""
        C, F = len(self.cameras), max(self.n_frames, 1)
        grid = cell_colors(selected, labelled, has_label)[::-1]  # camera 0 on top
        self._image.data = dict(image=[np.ascontiguousarray(grid)], x=[-0.5], y=[-0.5], dw=[F], dh=[C])
        self._marks.data = dict(x=np.flatnonzero(disagree).tolist())
        y = NDCG_LOW + (NDCG_HIGH - NDCG_LOW) * np.asarray(ndcg, dtype=float)
        self._ndcg.data = dict(x=list(range(len(y))), y=[None if not np.isfinite(v) else float(v) for v in y])

    def move(self, index: int) -> None:
        """Put the cursor on frame ``index``."""
        self._cursor.location = int(index)

    def marked(self) -> list[int]:
        """Frame indices the disagreement row shows, as drawn."""
        return [int(x) for x in self._marks.data["x"]]

    def index_at(self, x: float) -> int | None:
        """The frame index under data x (None outside the clip)."""
        if x is None or not np.isfinite(x):
            return None
        index = int(np.floor(float(x) + 0.5))
        return index if 0 <= index < self.n_frames else None

    def _on_tap(self, event) -> None:
        index = self.index_at(event.x)
        if index is not None:
            self._on_jump(index)
