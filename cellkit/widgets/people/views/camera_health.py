"""CameraHealthMonitor: is every camera still where its calibration says, over the clip (the drift check)."""

from __future__ import annotations

import html

import numpy as np
import panel as pn
import param
from bokeh.models import ColorBar, ColumnDataSource, FixedTicker, LinearColorMapper, Range1d
from bokeh.palettes import Viridis256
from bokeh.plotting import figure
from panel.viewable import Viewer

from cellkit.core.errors import CellkitError
from cellkit.core.people.drift import MOVED, NO_EVIDENCE, STEADY, SUSPECT, DriftReport, detect_drift

STATUS_COLOR = {MOVED: "#d01c1c", SUSPECT: "#b35900", NO_EVIDENCE: "#888888"}
FLAG_COLOR, MISMATCH_COLOR = "#d01c1c", "#555555"
STEADY_COLOR = "#1a7f37"
# What the table's columns and statuses mean (shown under the table).
COLUMNS = (("status", "the verdict, one of the statuses below"),
           ("first flagged frame", "the frame by which the move was first seen"),
           ("rotation deg, translation mm", "how far the camera turned and its centre moved (– : not estimated; "
                                            "a translation too uncertain is left out)"),
           ("shift px", "how far that move displaces the camera's detections (RMS)"),
           ("usable frames", "frames with this camera's operator and the others' triangulation both there"),
           ("other person picked", "frames set aside: this camera's operator skeleton did not match the others'"))
STATUSES = ((MOVED, "the camera moved after its calibration: recalibrate it"),
            (SUSPECT, "a burst of frames looked like a move, then the camera was back: look at the frames"),
            (STEADY, "where its calibration says"),
            (NO_EVIDENCE, "too few usable frames to tell"))


def health_report(session, keypoints: np.ndarray, window: int = 30) -> tuple[DriftReport | None, str]:
    """The drift check of a people session's operator ``keypoints`` (C, F, J, 3), or None and why not."""
    models = session.camera_models
    if models is None:
        return None, "No calibration paired with the keypoint cameras: no camera health."
    try:
        return detect_drift(models, keypoints, window=window), ""
    except CellkitError as exc:
        return None, f"No camera health: {exc}"


def _number(value: float, digits: int = 2) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


class CameraHealthMonitor(Viewer):
    """Per camera a strip of its leave-one-out residual size over the clip (colour: median px per frame),
    the frames where its window correction counted as a move (red ticks above the strip) and the frames
    whose operator pick disagreed with the other cameras (grey ticks below); a table of the verdicts
    (moved / steady / not enough evidence, first flagged frame, estimated rotation and translation)."""

    report = param.Parameter(default=None, doc="The cellkit.core.people.drift.DriftReport shown (None: only `message`).")
    frames = param.List(default=[], doc="Frame number of every frame index of the report.")
    message = param.String(default="", doc="Shown instead of the strips when there is no report (why not).")
    width = param.Integer(default=1200, doc="Width of the strips, px.")
    checking = param.Boolean(default=False, doc="The drift check is still running: a progress bar beside `message`.")

    def __init__(self, **params):
        self._table = pn.pane.HTML("", css_classes=["ck-camera-health"], sizing_mode="stretch_width")
        self._plot = pn.pane.Bokeh(None)
        self._note = pn.pane.Markdown("", css_classes=["ck-camera-health-note"])
        self._busy = pn.indicators.Progress(value=-1, active=True, width=300, visible=False,
                                            css_classes=["ck-camera-health-progress"])
        super().__init__(**params)
        self._legend = pn.pane.HTML("", css_classes=["ck-health-legend"], sizing_mode="stretch_width")
        self._layout = pn.Column(pn.pane.Markdown("#### Camera health (drift check)"), pn.Row(self._note, self._busy),
                                 self._plot, self._table, self._legend, sizing_mode="stretch_width")
        self._show()

    @param.depends("checking", watch=True)
    def _show_checking(self) -> None:
        self._busy.visible = self.checking

    @param.depends("report", "frames", watch=True)
    def _show(self) -> None:
        self._note.object = self.message
        self._show_checking()
        if self.report is None:
            self._plot.object, self._table.object, self._legend.object = None, "", ""
            return
        self._plot.object = self._strips(self.report)
        self._table.object = self._verdicts(self.report)
        self._legend.object = legend_html()

    @param.depends("message", watch=True)
    def _show_message(self) -> None:
        self._note.object = self.message

    def _frame(self, index: int | None) -> str:
        if index is None:
            return "–"
        return str(self.frames[index]) if index < len(self.frames) else str(index)

    def _strips(self, report: DriftReport):
        C, F = report.residual_px.shape
        names = report.names
        fig = figure(width=self.width, height=60 + 34 * C, x_range=Range1d(-0.5, F - 0.5), y_range=Range1d(-0.7, C - 0.3),
                     tools="xpan,xwheel_zoom,reset", active_scroll="xwheel_zoom",
                     title="median residual per frame (px, darker = smaller) · red: window counted as a move · "
                           "grey: another person picked")
        fig.name = "ck-camera-health"
        fig.toolbar.logo = None
        fig.grid.visible = False
        fig.title.text_font_size = "11px"
        rows = report.residual_px[::-1]                       # the first camera on top
        top = np.nanpercentile(rows, 95) if np.isfinite(rows).any() else 1.0
        mapper = LinearColorMapper(palette=Viridis256, low=0.0, high=float(max(top, 1e-6)), nan_color="#f4f4f4")
        fig.image(image=[rows], x=-0.5, y=-0.5, dw=F, dh=C, color_mapper=mapper, name="ck-health-residual")
        fig.add_layout(ColorBar(color_mapper=mapper, width=10, title="px", title_text_font_size="10px",
                                major_label_text_font_size="10px", name="ck-health-colorbar"), "right")
        for kind, mask, offset, color in (("flagged", report.flagged, 0.32, FLAG_COLOR),
                                          ("mismatch", report.mismatch, -0.32, MISMATCH_COLOR)):
            c, f = np.nonzero(mask)
            source = ColumnDataSource({"x": f, "y": (C - 1 - c) + offset})
            fig.scatter("x", "y", source=source, marker="square", size=4, color=color, name=f"ck-health-{kind}")
        ticks = {C - 1 - c: name for c, name in enumerate(names)}
        fig.yaxis.ticker = FixedTicker(ticks=sorted(ticks))
        fig.yaxis.major_label_overrides = ticks
        fig.xaxis.axis_label = "frame index"
        return fig

    def _verdicts(self, report: DriftReport) -> str:
        head = ("<tr><th>camera</th><th>status</th><th>first flagged frame</th><th>rotation deg</th>"
                "<th>translation mm</th><th>shift px</th><th>usable frames</th><th>other person picked</th></tr>")
        rows = []
        for cam in report.cameras:
            color = STATUS_COLOR.get(cam.status, STEADY_COLOR)
            rows.append(f"<tr title='{html.escape(cam.reason)}'><td>{html.escape(cam.name)}</td>"
                        f"<td style='color:{color};font-weight:bold'>{cam.status}</td>"
                        f"<td>{self._frame(cam.first_flagged)}</td><td>{_number(cam.rotation_deg)}</td>"
                        f"<td>{_number(cam.translation_mm, 1)}</td><td>{_number(cam.shift_px, 1)}</td>"
                        f"<td>{cam.n_frames}</td><td>{cam.n_mismatched}</td></tr>")
        return f"<table class='ck-health-table'>{head}{''.join(rows)}</table>"

    def __panel__(self):
        return self._layout


def legend_html() -> str:
    """What the strips' colours, the table's columns and its statuses mean (static text)."""
    tick = "<span style='display:inline-block;width:8px;height:8px;background:{c};margin:0 3px'></span>"
    strips = ("<b>Strips</b>: one per camera, colour = its median residual per frame (px, the bar beside them; "
              f"darker = smaller) · {tick.format(c=FLAG_COLOR)} above: a window counted as a move · "
              f"{tick.format(c=MISMATCH_COLOR)} below: another person picked")
    columns = " · ".join(f"<b>{html.escape(name)}</b>: {html.escape(text)}" for name, text in COLUMNS)
    statuses = " · ".join(f"<span class='ck-health-status' style='color:{STATUS_COLOR.get(name, STEADY_COLOR)};"
                          f"font-weight:bold'>{name}</span>: {html.escape(text)}" for name, text in STATUSES)
    return (f"<div class='ck-health-key' style='font:12px sans-serif;color:#333;line-height:1.6'>"
            f"<div>{strips}</div><div><b>Columns</b> · {columns}</div><div><b>Status</b> · {statuses}</div></div>")
