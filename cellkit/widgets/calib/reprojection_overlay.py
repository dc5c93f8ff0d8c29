"""ReprojectionOverlay: detected vs reprojected corners on the image, error plots and corner coverage."""

from __future__ import annotations

import numpy as np
import panel as pn
import param
from bokeh.models import ColumnDataSource, LinearColorMapper, TapTool
from bokeh.palettes import Inferno256
from bokeh.plotting import figure
from panel.viewable import Viewer

from cellkit.core.calib.metrics import per_camera_rms, residual_norms
from cellkit.core.calib.observations import Observations
from cellkit.widgets._figures import fit_frame, image_figure, on_document, show_image


class ReprojectionOverlay(Viewer):
    """Where is the calibration wrong? Error vectors on the image (scalable), per-camera RMS bars
    (tap a bar to pick the camera), a residual histogram and a per-camera heatmap of where corners fell.
    """

    observations = param.ClassSelector(class_=Observations, doc="Detected corners (C, S, P, 2).")
    residuals = param.Array(default=None, allow_None=True, doc="Reprojected minus detected (C, S, P, 2), px.")
    images = param.Callable(default=None, doc="images(camera, set_index) -> RGB or grey ndarray, full resolution.")
    camera = param.String(default="", doc="Camera shown.")
    set_index = param.Integer(default=0, bounds=(0, None), doc="Synchronised set shown.")
    scale = param.Number(default=10.0, bounds=(0.1, 1000.0), doc="Error vectors are drawn this many times longer.")
    max_width = param.Integer(default=1280, doc="Widest image sent to the browser, px.")
    display_width = param.Integer(default=720, doc="Width of the image plot on the page, px.")
    coverage_bins = param.Integer(default=16, bounds=(2, 200), doc="Heatmap cells across the image width.")

    def __init__(self, **params):
        super().__init__(**params)
        w, h = self._size()
        self._fig, self._image = image_figure(w, h, self.display_width, title="detected (o) vs reprojected (+)")
        self._det = ColumnDataSource(dict(x=[], y=[]))
        self._proj = ColumnDataSource(dict(x=[], y=[]))
        self._vec = ColumnDataSource(dict(x0=[], y0=[], x1=[], y1=[]))
        self._fig.segment("x0", "y0", "x1", "y1", source=self._vec, line_color="#ff3030", line_width=2)
        self._fig.scatter("x", "y", source=self._det, size=7, fill_alpha=0, line_color="#30ff60", line_width=2)
        self._fig.scatter("x", "y", source=self._proj, marker="cross", size=8, line_color="#ff3030")
        self._bars = ColumnDataSource(dict(camera=[], rms=[], color=[]))
        self._rms_fig = figure(x_range=[], height=220, width=320, title="RMS per camera (px)", tools="tap")
        self._rms_fig.toolbar.logo = None
        bars = self._rms_fig.vbar(x="camera", top="rms", width=0.8, source=self._bars, fill_color="color")
        self._rms_fig.select_one(TapTool).renderers = [bars]
        self._bars.selected.on_change("indices", self._on_bar)
        self._hist = ColumnDataSource(dict(left=[], right=[], top=[]))
        self._hist_fig = figure(height=220, width=320, title="residuals (px)", tools="")
        self._hist_fig.toolbar.logo = None
        self._hist_fig.quad(left="left", right="right", top="top", bottom=0, source=self._hist, fill_color="#4a7bd0")
        self._cov = ColumnDataSource(dict(image=[np.zeros((1, 1))], x=[-0.5], y=[-0.5], dw=[w], dh=[h]))
        self._cov_mapper = LinearColorMapper(palette=Inferno256, low=0)
        self._cov_fig = figure(frame_width=260, frame_height=max(int(round(260 * h / w)), 1), title="corner coverage",
                               tools="", x_range=(-0.5, w - 0.5), y_range=(h - 0.5, -0.5))
        self._cov_fig.toolbar.logo = None
        self._cov_fig.image(image="image", x="x", y="y", dw="dw", dh="dh", source=self._cov,
                            color_mapper=self._cov_mapper)
        self._summary = pn.pane.Markdown("", css_classes=["ck-overlay-summary"])
        self._scale = pn.widgets.FloatSlider.from_param(self.param.scale, start=1, end=100, width=250)
        cameras = list(self.observations.cameras) if self.observations is not None else []
        self._camera = pn.widgets.Select(options=cameras, value=self.camera or None, width=110)
        self._camera.param.watch(lambda e: self.show_camera(e.new), "value")
        buttons = []
        for label, action in (("◀ Prev view", lambda: self.step_view(-1)), ("Next view ▶", lambda: self.step_view(1)),
                              ("Worst view", lambda: self.show_worst(0)), ("Next worse ▶", self.step_worse)):
            button = pn.widgets.Button(label=label, width=110)
            button.on_click(lambda e, action=action: action())
            buttons.append(button)
        self._rank = 0
        if self.residuals is not None:
            self.show_worst(0)
        self._layout = pn.Column(
            pn.Row(self._camera, *buttons), pn.Row(self._scale, self._summary), pn.pane.Bokeh(self._fig),
            pn.Row(pn.pane.Bokeh(self._rms_fig), pn.pane.Bokeh(self._hist_fig), pn.pane.Bokeh(self._cov_fig)),
        )
        self._draw_image()
        self._draw_vectors()
        self._draw_stats()
        self._draw_coverage()

    def __panel__(self):
        return self._layout

    def _size(self) -> tuple[int, int]:
        return (640, 480) if self.observations is None else self.observations.image_size_of(self.camera)

    def _ready(self) -> bool:
        return self.observations is not None and self.camera in self.observations.cameras

    @param.depends("observations", "camera", "set_index", "images", "max_width", watch=True)
    @on_document
    def _draw_image(self) -> None:
        if not self._ready():
            return
        image, error = None, ""
        if self.images is not None:
            try:
                image = self.images(self.camera, self.set_index)
            except Exception as exc:  # the overlay still shows the corners over a placeholder
                error = str(exc)
        show_image(self._fig, self._image, image, self._size(), self.max_width, error)

    @param.depends("observations", "residuals", "camera", "set_index", "scale", watch=True)
    @on_document
    def _draw_vectors(self) -> None:
        if not self._ready():
            return
        c = self.observations.index(self.camera)
        det = self.observations.corners[c, self.set_index]
        ok = np.isfinite(det).all(axis=1)
        self._det.data = dict(x=det[ok, 0].tolist(), y=det[ok, 1].tolist())
        if self.residuals is None:
            self._proj.data = dict(x=[], y=[])
            self._vec.data = dict(x0=[], y0=[], x1=[], y1=[])
            return
        res = np.asarray(self.residuals)[c, self.set_index]
        ok &= np.isfinite(res).all(axis=1)
        proj = det + res
        tip = det + self.scale * res
        self._proj.data = dict(x=proj[ok, 0].tolist(), y=proj[ok, 1].tolist())
        self._vec.data = dict(x0=det[ok, 0].tolist(), y0=det[ok, 1].tolist(),
                              x1=tip[ok, 0].tolist(), y1=tip[ok, 1].tolist())
        norms = np.linalg.norm(res[ok], axis=1)
        self._summary.object = (f"**{self.camera} · set {self.set_index}**: view RMS "
                                f"{np.sqrt(np.mean(norms ** 2)):.2f} px, max {norms.max():.2f} px · vectors x{self.scale:g}"
                                if norms.size else f"**{self.camera} · set {self.set_index}**: no residuals for this view")

    @param.depends("observations", "residuals", "camera", watch=True)
    @on_document
    def _draw_stats(self) -> None:
        if not self._ready():
            return
        names = list(self.observations.cameras)
        self._rms_fig.x_range.factors = names
        if self.residuals is None:
            self._bars.data = dict(camera=names, rms=[float("nan")] * len(names), color=["#bbbbbb"] * len(names))
            self._hist.data = dict(left=[], right=[], top=[])
            self._rms_fig.title.text = "RMS per camera (px): no residuals yet"
            return
        self._rms_fig.title.text = "RMS per camera (px)"
        res = np.asarray(self.residuals)
        rms = np.nan_to_num(per_camera_rms(res)).tolist()
        colors = ["#e0562a" if n == self.camera else "#4a7bd0" for n in names]
        self._bars.data = dict(camera=names, rms=rms, color=colors)
        norms = residual_norms(res[self.observations.index(self.camera)])
        norms = norms[np.isfinite(norms)]
        if norms.size:
            top, edges = np.histogram(norms, bins=30, range=(0.0, float(max(norms.max(), 1e-6))))
            self._hist.data = dict(left=edges[:-1].tolist(), right=edges[1:].tolist(), top=top.tolist())
        self._hist_fig.title.text = f"residuals of {self.camera} (px)"

    def coverage(self) -> np.ndarray:
        """Corner counts of the selected camera over all sets in a grid, shape (rows, coverage_bins)."""
        w, h = self._size()
        c = self.observations.index(self.camera)
        pts = self.observations.corners[c].reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        ny = max(1, int(round(self.coverage_bins * h / w)))
        counts, _, _ = np.histogram2d(pts[:, 1], pts[:, 0], bins=(ny, self.coverage_bins),
                                      range=((-0.5, h - 0.5), (-0.5, w - 0.5)))
        return counts

    @param.depends("observations", "camera", "coverage_bins", watch=True)
    @on_document
    def _draw_coverage(self) -> None:
        if not self._ready():
            return
        w, h = self._size()
        counts = self.coverage()
        # bokeh's image glyph puts row 0 at y; with the y axis pointing down that is the top row.
        self._cov.data = dict(image=[counts], x=[-0.5], y=[-0.5], dw=[w], dh=[h])
        self._cov_fig.x_range.update(start=-0.5, end=w - 0.5)
        self._cov_fig.y_range.update(start=h - 0.5, end=-0.5)
        fit_frame(self._cov_fig, (w, h))
        self._cov_mapper.high = float(max(counts.max(), 1))
        self._cov_fig.title.text = f"where {self.camera} saw corners ({int(counts.sum())})"

    # ---- which view: the worst ones first, stepping within a camera ----
    def view_rms(self) -> np.ndarray:
        """RMS residual (C, S), px, of every view; NaN where a view has no residuals."""
        if self.residuals is None or self.observations is None:
            return np.full(self.observations.corners.shape[:2] if self.observations is not None else (0, 0), np.nan)
        norms = residual_norms(np.asarray(self.residuals))  # (C, S, P)
        seen = np.isfinite(norms)
        total = np.where(seen, norms ** 2, 0.0).sum(axis=-1)
        count = seen.sum(axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(count > 0, np.sqrt(total / np.maximum(count, 1)), np.nan)

    def worst_views(self) -> list[tuple[str, int]]:
        """(camera, set) of every view with residuals, largest RMS first."""
        rms = self.view_rms()
        c, s = np.nonzero(np.isfinite(rms))
        order = np.argsort(-rms[c, s], kind="stable")
        return [(self.observations.cameras[c[i]], int(s[i])) for i in order]

    def has_residuals(self, camera: str, set_index: int) -> bool:
        """True when the view has at least one residual to show."""
        if self.residuals is None or camera not in self.observations.cameras:
            return False
        return bool(np.isfinite(self.view_rms()[self.observations.index(camera), set_index]))

    def show_worst(self, rank: int = 0) -> None:
        """Show the view with the ``rank``-th largest RMS (0: the worst); nothing happens without residuals."""
        views = self.worst_views()
        if views:
            self._rank = rank % len(views)
            camera, set_index = views[self._rank]
            self.param.update(camera=camera, set_index=set_index)

    def step_worse(self) -> None:
        """Show the next view down the ranking by RMS (wraps round)."""
        self.show_worst(self._rank + 1)

    def step_view(self, step: int) -> None:
        """Show this camera's next (``step`` > 0) or previous view with residuals (wraps round)."""
        if self.residuals is None:
            return
        sets = np.flatnonzero(np.isfinite(self.view_rms()[self.observations.index(self.camera)]))
        if sets.size:
            later = sets[sets > self.set_index] if step > 0 else sets[sets < self.set_index][::-1]
            self.set_index = int(later[0] if later.size else (sets[0] if step > 0 else sets[-1]))

    def show_camera(self, camera: str) -> None:
        """Show ``camera``: the same set when it has residuals there, otherwise its worst view."""
        if not camera or camera == self.camera and self.has_residuals(camera, self.set_index):
            return
        if self.has_residuals(camera, self.set_index) or self.residuals is None:
            self.camera = camera
            return
        rms = self.view_rms()[self.observations.index(camera)]
        if np.isfinite(rms).any():
            self.param.update(camera=camera, set_index=int(np.nanargmax(rms)))
        else:
            self.camera = camera

    @param.depends("residuals", watch=True)
    def _open_worst(self) -> None:  # a new calibration: start where it is worst
        self.show_worst(0)

    @param.depends("camera", watch=True)
    def _sync_camera(self) -> None:
        if self._camera.value != self.camera:
            self._camera.value = self.camera

    def _on_bar(self, attr, old, new) -> None:
        if new:
            self.camera = self._bars.data["camera"][new[0]]
