"""LabelOverview: which frames each annotator labelled, as a compact table with one strip per annotator."""

from __future__ import annotations

import html

import numpy as np
import panel as pn
import param
from panel.viewable import Viewer

from cellkit.core.people.labeling.label_coverage import coverage_strip, frame_runs, label_counts

STRIP_BINS = 240
STRIP_PX = (480, 14)
MAX_RUNS = 8


def _runs_text(runs: list[tuple[int, int]]) -> str:
    parts = [f"{a}" if a == b else f"{a}–{b}" for a, b in runs[:MAX_RUNS]]
    return ", ".join(parts) + (f", … ({len(runs) - MAX_RUNS} more runs)" if len(runs) > MAX_RUNS else "")


def _strip(values: np.ndarray, colour: str) -> str:
    """An inline SVG strip: one cell per bin, as dark as the share of its frames (0 to 1)."""
    w, h = STRIP_PX
    n = max(1, len(values))
    cells = "".join(f"<rect x='{i * w / n:.1f}' y='0' width='{w / n + 0.3:.1f}' height='{h}' fill='{colour}' "
                    f"fill-opacity='{v:.2f}'/>" for i, v in enumerate(values) if v > 0)
    return (f"<svg class='ck-strip' width='{w}' height='{h}' viewBox='0 0 {w} {h}' style='background:#eceff3;"
            f"vertical-align:middle'>{cells}</svg>")


class LabelOverview(Viewer):
    """Who labelled which frames: per annotator how many, the runs of frames (in session order) and a strip
    over the whole session (darker: more of that stretch labelled); a first row says how many frames have
    the labels per frame wanted (``overlap``), how many are short of it and how many have none."""

    store = param.Parameter(doc="The cellkit.io.people.label_store.LabelStore the labels come from.")
    frames = param.List(default=[], item_type=int, doc="The session's frames, in labelling order.")
    annotator = param.String(default="", doc="The page's annotator (their row is marked 'you').")
    overlap = param.Integer(default=1, bounds=(1, None), doc="Labels wanted per frame.")
    labels = param.Dict(default={}, doc="Every label {(frame, annotator): zone}; `refresh` re-reads the store.")

    def __init__(self, **params):
        self._table = pn.pane.HTML("", css_classes=["ck-overview"], sizing_mode="stretch_width")
        super().__init__(**params)
        self._layout = pn.Column(self._table, sizing_mode="stretch_width")
        self._show()

    def __panel__(self):
        return self._layout

    def refresh(self) -> None:
        """Re-read every label from the store."""
        self.labels = self.store.labels()

    @param.depends("labels", "frames", "overlap", "annotator", watch=True)
    def _show(self) -> None:
        esc, order, n = html.escape, list(self.frames), len(self.frames)
        counts = label_counts(order, self.labels)
        done, none = int((counts >= self.overlap).sum()), int((counts == 0).sum())
        head = (f"<div class='ck-overview-summary' style='margin:4px 0 8px'><b>{done}</b> of {n} frames have "
                f"{self.overlap} label{'s' if self.overlap > 1 else ''} (labels per frame) · "
                f"<b>{n - done - none}</b> have fewer · <b>{none}</b> have none</div>")
        rows = [f"<tr><td><i>everyone</i></td><td style='text-align:right'>{int((counts > 0).sum())}</td>"
                f"<td>{_strip(coverage_strip(order, {f for f, c in zip(order, counts) if c >= self.overlap}, STRIP_BINS), '#1a7f37')}"
                "</td><td style='color:#555'>dark: frames with all their labels</td></tr>"]
        by: dict[str, set[int]] = {}
        for f, who in self.labels:
            by.setdefault(who, set()).add(int(f))
        for who in sorted(by):
            frames = by[who]
            you = " <span style='color:#555'>(you)</span>" if who == self.annotator else ""
            rows.append(f"<tr class='ck-overview-row' data-annotator='{esc(who, quote=True)}'><td><b>{esc(who)}</b>{you}"
                        f"</td><td style='text-align:right'>{len(frames)}</td>"
                        f"<td>{_strip(coverage_strip(order, frames, STRIP_BINS), '#1f5fa8')}</td>"
                        f"<td class='ck-runs' style='font-size:12px'>{esc(_runs_text(frame_runs(order, frames)))}</td></tr>")
        if not by:
            rows.append("<tr><td colspan='4' style='color:#555'>Nobody has labelled a frame yet.</td></tr>")
        self._table.object = (head + "<table style='border-collapse:separate;border-spacing:10px 3px'><tr>"
                              "<th style='text-align:left'>annotator</th><th>frames</th><th style='text-align:left'>"
                              f"frame {order[0] if order else ''} → {order[-1] if order else ''}</th>"
                              "<th style='text-align:left'>frames labelled</th></tr>" + "".join(rows) + "</table>")
