"""CornerInspector: one view at full resolution with its corners, their order and per-corner residuals."""

from __future__ import annotations

import numpy as np
import panel as pn
import param
from bokeh.models import ColorBar, ColumnDataSource, LabelSet, LinearColorMapper, TapTool
from bokeh.palettes import Viridis256
from panel.viewable import Viewer

from cellkit.core.calib.observations import Observations
from cellkit.io.calib.store import Decisions
from cellkit.widgets._figures import image_figure, on_document, show_image


class CornerInspector(Viewer):
    """Look closely at one view: zoom and pan, corner indices in board order, residual per corner
    (after a calibration), and drop a single corner or the whole view.
    """

    observations = param.ClassSelector(class_=Observations, doc="Detected corners of every view.")
    images = param.Callable(default=None, doc="images(camera, set_index) -> RGB or grey ndarray, full resolution.")
    residuals = param.Array(default=None, allow_None=True, doc="Reprojected minus detected corners "
                            "(C, S, P, 2), px, from the last calibration; None before one.")
    decisions = param.ClassSelector(class_=Decisions, default=Decisions(), doc="Decisions; dropping a corner "
                                    "or rejecting the view replaces it.")
    camera = param.String(default="", doc="Camera of the view shown.")
    set_index = param.Integer(default=0, bounds=(0, None), doc="Synchronised set of the view shown.")
    corner = param.Integer(default=-1, bounds=(-1, None), doc="Selected corner index (-1: none).")
    show_indices = param.Boolean(default=True, doc="Label corners with their board-order index.")
    max_width = param.Integer(default=1920, bounds=(64, 8192), doc="Widest image sent to the browser, px.")
    display_width = param.Integer(default=800, doc="Width of the plot on the page, px.")
    error = param.String(default="", doc="Why the image of this view could not be shown ('' when it was).")

    def __init__(self, **params):
        super().__init__(**params)
        w, h = self._size()
        self._fig, self._image = image_figure(w, h, self.display_width)
        self._points = ColumnDataSource(dict(x=[], y=[], index=[], label=[], residual=[], color_value=[]))
        self._dropped = ColumnDataSource(dict(x=[], y=[]))
        self._mapper = LinearColorMapper(palette=Viridis256, low=0, high=2, nan_color="#e0e0e0")
        points = self._fig.scatter("x", "y", source=self._points, size=9, line_color="white",
                                   fill_color={"field": "color_value", "transform": self._mapper})
        self._fig.scatter("x", "y", source=self._dropped, marker="x", size=10, line_color="red", line_width=2)
        self._labels = LabelSet(x="x", y="y", text="label", source=self._points, x_offset=5, y_offset=-5,
                                text_font_size="9pt", text_color="yellow")
        self._fig.add_layout(self._labels)
        self._fig.add_layout(ColorBar(color_mapper=self._mapper, title="residual px", width=8), "right")
        self._fig.select_one(TapTool).renderers = [points]
        self._points.selected.on_change("indices", self._on_tap)
        self._drop = pn.widgets.Button(label="Drop corner", color="warning", width=120)
        self._restore = pn.widgets.Button(label="Restore corner", width=120)
        self._reject = pn.widgets.Button(label="Reject view", color="danger", width=120)
        self._drop.on_click(lambda e: self.drop_corner())
        self._restore.on_click(lambda e: self.restore_corner())
        self._reject.on_click(lambda e: self.reject_view())
        self._info = pn.pane.Markdown("", css_classes=["ck-inspector-info"])
        self._layout = pn.Column(pn.Row(self._drop, self._restore, self._reject, self._info),
                                 pn.pane.Bokeh(self._fig))
        self._draw_image()
        self._draw_points()

    def __panel__(self):
        return self._layout

    def _size(self) -> tuple[int, int]:
        return (640, 480) if self.observations is None else self.observations.image_size_of(self.camera)

    def _view(self) -> tuple[np.ndarray, np.ndarray | None]:
        obs = self.observations
        c = obs.index(self.camera)
        res = None if self.residuals is None else np.asarray(self.residuals)[c, self.set_index]
        return obs.corners[c, self.set_index], res

    @param.depends("observations", "camera", "set_index", "images", "max_width", watch=True)
    @on_document
    def _draw_image(self) -> None:
        obs = self.observations
        if obs is None or self.camera not in obs.cameras:
            return
        image, error, note = None, "", ""
        if self.images is not None:
            try:
                image = self.images(self.camera, self.set_index)
            except LookupError as exc:  # the set has no capture of this camera
                error, note = f"missing: {exc}", "missing capture"
            except Exception as exc:  # shown in place of the image; the app keeps working
                error = str(exc)
        self.error = error
        show_image(self._fig, self._image, image, self._size(), self.max_width, error, note)
        if self.corner >= 0:
            self.corner = -1

    @param.depends("observations", "camera", "set_index", "residuals", "decisions", "show_indices", "corner",
                   "error", watch=True)
    @on_document
    def _draw_points(self) -> None:
        obs = self.observations
        if obs is None or self.camera not in obs.cameras:
            return
        corners, res = self._view()
        dropped = {p for c, s, p in self.decisions.dropped_corners if (c, s) == (self.camera, self.set_index)}
        keep = [p for p in np.flatnonzero(np.isfinite(corners).all(axis=1)) if p not in dropped]
        norms = np.linalg.norm(res, axis=1) if res is not None else np.full(len(corners), np.nan)
        self._points.data = dict(
            x=corners[keep, 0].tolist(), y=corners[keep, 1].tolist(), index=[int(p) for p in keep],
            label=[str(p) if self.show_indices else "" for p in keep],
            residual=norms[keep].tolist(), color_value=norms[keep].tolist(),
        )
        gone = sorted(p for p in dropped if p < len(corners) and np.isfinite(corners[p]).all())
        self._dropped.data = dict(x=corners[gone, 0].tolist(), y=corners[gone, 1].tolist())
        finite = norms[np.isfinite(norms)]
        self._mapper.high = float(max(1.0, np.percentile(finite, 99))) if finite.size else 2.0
        self._info.object = self._describe(corners, norms, len(keep), len(gone))

    def _describe(self, corners, norms, n_shown: int, n_dropped: int) -> str:
        head = f"**{self.camera} · set {self.set_index}** · {n_shown} corners" + (
            f", {n_dropped} dropped" if n_dropped else "")
        if self.decisions.view_rejected(self.camera, self.set_index):
            head += " · view rejected"
        if self.error:
            head += f" · {self.error}" if self.error.startswith("missing") else f" · ⚠ {self.error}"
        if n_shown == 0 and not n_dropped and not self.error.startswith("missing"):
            head += " · board not detected"
        p = self.corner
        if 0 <= p < len(corners) and np.isfinite(corners[p]).all():
            x, y = corners[p]
            r = norms[p]
            head += f"<br>corner **{p}** at ({x:.2f}, {y:.2f}) px" + (f", residual {r:.2f} px" if np.isfinite(r) else "")
        elif np.isfinite(norms).any():
            worst = int(np.nanargmax(norms))
            head += f"<br>worst corner {worst}: {norms[worst]:.2f} px, view RMS {np.sqrt(np.nanmean(norms**2)):.2f} px"
        return head

    def _on_tap(self, attr, old, new) -> None:
        if new:
            self.corner = int(self._points.data["index"][new[0]])

    # ---- decisions ----
    def drop_corner(self, corner: int | None = None) -> None:
        """Drop ``corner`` (default: the selected one) of the view shown."""
        p = self.corner if corner is None else corner
        if p >= 0:
            self.decisions = self.decisions.with_corner(self.camera, self.set_index, p, dropped=True)

    def restore_corner(self, corner: int | None = None) -> None:
        """Bring back a dropped corner (default: the selected one, or the last dropped of this view)."""
        p = self.corner if corner is None else corner
        mine = sorted(q for c, s, q in self.decisions.dropped_corners if (c, s) == (self.camera, self.set_index))
        if p < 0 and mine:
            p = mine[-1]
        if p >= 0:
            self.decisions = self.decisions.with_corner(self.camera, self.set_index, p, dropped=False)

    def reject_view(self, reason: str = "rejected in the corner inspector") -> None:
        """Reject the whole view shown."""
        self.decisions = self.decisions.with_view(self.camera, self.set_index, kept=False, reason=reason)
