"""CalibrationReview: the five calibration widgets wired together over one review session.

Curate -> Calibrate (BA or PSO) -> review reprojection, pair graph and rig -> fix -> recalibrate -> export.
Every decision goes to the session's decision store the moment it is made; decisions made in another
tab or process arrive through a short poll of the store's revision counter.
"""

from __future__ import annotations

import io
import threading
import time
import traceback

import numpy as np
import panel as pn
import param
from panel.viewable import Viewer

from cellkit.core.errors import CellkitError, DisconnectedGraphError
from cellkit.io.calib.session_detections import missed_views, unused_views
from cellkit.io.calib.store import Decisions
from cellkit.widgets.calib.bulk_curator import BulkCurator
from cellkit.widgets.calib.corner_inspector import CornerInspector
from cellkit.widgets.calib.frame_curator import FrameCurator
from cellkit.widgets.calib.pair_graph_editor import PairGraphEditor
from cellkit.widgets.calib.reprojection_overlay import ReprojectionOverlay
from cellkit.widgets.calib.sensor_inspector import SensorInspector, has_sensor_results
from cellkit.widgets.calib.uncertainty_table import UncertaintyTable

EXPORT_FORMATS = ("cellkit", "opencv", "pose2sim", "ros", "kalibr")
SENSOR_TAB = "Depth · hand-eye"


class CalibrationReview(Viewer):
    """The calibration review flow for one session (``cellkit.io.calib.review.ReviewSession``)."""

    review = param.Parameter(doc="A cellkit.io.calib.review.ReviewSession: observations, images, store, calibrate, export.")
    decisions = param.ClassSelector(class_=Decisions, default=Decisions(), doc="The session's decisions (the store's).")
    method = param.Selector(default="ba", objects=["ba", "pso"], doc="Global refinement of the next calibration.")
    run = param.Parameter(default=None, doc="The last CalibrationRun (None before the first).")
    busy = param.Boolean(default=False, doc="A calibration is running.")
    poll_ms = param.Integer(default=1000, bounds=(0, None), doc="How often to look for other tabs' decisions (0: never).")
    rig_3d = param.Boolean(default=True, doc="Show the 3-D rig view (needs VTK off-screen rendering).")
    rig_link = param.String(default="", doc="Where the 3-D rig page is served (a link in the header; '': none).")

    def __init__(self, **params):
        super().__init__(**params)
        rv = self.review
        self.decisions = rv.store.decisions()
        self._revision = rv.store.revision
        self._syncing = False
        common = dict(observations=rv.observations, decisions=self.decisions)
        first = rv.observations.cameras[0]
        self.curator = FrameCurator(images=rv.image, quality=rv.quality, flags=dict(rv.flags), camera=first,
                                    unused=unused_views(rv.detections), missed=missed_views(rv.detections),
                                    missing=rv.missing(), **common)
        self.bulk = BulkCurator(quality=rv.quality, reference=rv.session.reference or "", **common)
        self.inspector = CornerInspector(images=rv.image, camera=first, **common)
        self.uncertainty = UncertaintyTable()
        self.sensors: SensorInspector | None = None  # its tab appears with the first depth or hand-eye result
        # The other views are built when their tab first opens: bokeh models take a while to make,
        # and pyvista / VTK seconds to import, so the page shows sooner.
        self._overlay: ReprojectionOverlay | None = None
        self._curated_view = (first, 0)  # the curator's view when the overlay last opened
        self._graph: PairGraphEditor | None = None
        self._graph_message = ""
        self.rig = None
        self._overlay_holder = pn.Column(sizing_mode="stretch_width")
        self._graph_holder = pn.Column(sizing_mode="stretch_width")
        self._rig_holder = pn.Column(pn.pane.Markdown("Calibrate, then open this tab to see the rig in 3-D."),
                                     sizing_mode="stretch_width")
        self._widgets = [self.curator, self.bulk, self.inspector]
        for w in self._widgets:
            w.param.watch(self._on_decisions, "decisions")
        self.curator.param.watch(self._follow, ["set_index", "camera"])
        self._method = pn.widgets.RadioButtonGroup.from_param(self.param.method, options={"BA": "ba", "PSO": "pso"})
        self._calibrate = pn.widgets.Button(label="Calibrate", color="primary", width=120)
        self._calibrate.on_click(lambda e: self.calibrate_async())
        self._progress = pn.indicators.Progress(value=0, max=100, width=200, visible=False)
        self._stage = pn.pane.Markdown("", css_classes=["ck-stage"])
        self._alert = pn.pane.Alert("", alert_type="danger", visible=False, css_classes=["ck-alert"])
        self._export_fmt = pn.widgets.Select(options=list(EXPORT_FORMATS), value="cellkit", width=110)
        # a download to the browser: the page may be served from another machine than the browser's
        self._export = pn.widgets.FileDownload(label="Export", filename="calibration.json", width=90, disabled=True,
                                               css_classes=["ck-export"])
        self._export_fmt.param.watch(lambda e: self._prepare_export(), "value")
        self._runs = pn.pane.Markdown(self._runs_text(), css_classes=["ck-runs"])
        flagged = (f" · ⚠ {len(rv.flags)} views could not be read (flagged in the grid)" if rv.flags else "")
        rig = f" · [rig in 3-D ↗]({self.rig_link})" if self.rig_link else ""
        head = pn.pane.Markdown(f"### {rv.root.name} · {len(rv.observations.cameras)} cameras · "
                                f"{rv.observations.n_sets} sets{flagged}{rig}", css_classes=["ck-title"])
        tabs = [("Curate", pn.Column(self.bulk, self.curator, self.inspector)), ("Reprojection", self._overlay_holder),
                ("Pair graph", self._graph_holder), ("Uncertainty", self.uncertainty)]
        if self.rig_3d:
            tabs.append(("Rig 3D", self._rig_holder))
        tabs.append(("Runs", self._runs))
        self._tab_names = [name for name, _ in tabs]
        self._tabs = pn.Tabs(*tabs)  # not dynamic: a pane updated in a hidden dynamic tab loses its local CSS
        self._tabs.param.watch(self._on_tab, "active")
        self._layout = pn.Column(
            head, pn.Row(self._method, self._calibrate, self._progress, self._stage, self._export_fmt, self._export),
            self._alert, self._tabs, sizing_mode="stretch_width",
        )
        self._restore()
        if self.poll_ms:
            pn.state.add_periodic_callback(self.poll, period=self.poll_ms)

    def _restore(self) -> None:
        """Show the newest stored run (or the session's calibration.json); say plainly what could not be read."""
        self._run_id = self._newest_run_id()
        stored, note = self.review.latest_run()
        if stored is not None:
            self._show(stored)
        if note:  # nothing to show, a part that cannot be read, or where the residuals come from
            kind = "danger" if stored is None else "warning" if stored.residuals is None else "info"
            self._alert.param.update(object=note, alert_type=kind, visible=True)

    def __panel__(self):
        return self._layout

    @property
    def overlay(self) -> ReprojectionOverlay:
        """The ReprojectionOverlay (built on first use)."""
        if self._overlay is None:
            rv, run = self.review, self.run
            self._overlay = ReprojectionOverlay(observations=rv.observations, images=rv.image,
                                                camera=self.curator.camera, set_index=self.curator.set_index,
                                                residuals=None if run is None else run.residuals)
            self._overlay_holder.objects = [self._overlay]
        return self._overlay

    @property
    def graph(self) -> PairGraphEditor:
        """The PairGraphEditor (built on first use)."""
        if self._graph is None:
            run = self.run
            extra = {} if run is None else dict(pairs=list(run.calibration.pairs), tree=[list(e) for e in run.tree])
            self._graph = PairGraphEditor(observations=self.review.observations, decisions=self.decisions,
                                          message=self._graph_message, **extra)
            self._graph.param.watch(self._on_decisions, "decisions")
            self._widgets.append(self._graph)
            self._graph_holder.objects = [self._graph]
        return self._graph

    def _set_graph_message(self, message: str) -> None:
        self._graph_message = message
        if self._graph is not None:
            self._graph.message = message

    # ---- decisions: one place that saves and spreads them ----
    def _on_decisions(self, event) -> None:
        if self._syncing:
            return
        self.review.store.save(event.new, event.old)
        self._revision = self.review.store.revision
        self._spread(event.new, source=event.obj)

    def _spread(self, decisions: Decisions, source=None) -> None:
        self._syncing = True
        try:
            self.decisions = decisions
            for w in self._widgets:
                if w is not source:
                    w.decisions = decisions
        finally:
            self._syncing = False

    def poll(self) -> bool:
        """Pick up decisions another tab or process stored; True when there were any."""
        revision = self.review.store.revision
        if revision == self._revision:
            return False
        self._revision = revision
        self._spread(self.review.store.decisions())
        newest = self._newest_run_id()
        if not self.busy and newest != self._run_id and self.review.run_complete(newest):
            self._restore()  # another tab calibrated: show its run here too
        return True

    def _newest_run_id(self) -> int | None:
        runs = self.review.store.runs()
        return int(runs[-1]["id"]) if runs else None

    def _tab_name(self) -> str:
        return self._tab_names[self._tabs.active]

    def _follow(self, *events) -> None:
        s, cam = self.curator.set_index, self.curator.camera
        tab = self._tab_name()
        with pn.io.hold():
            self.inspector.param.update(set_index=s, camera=cam)
            if tab == "Reprojection" and self._overlay is not None:  # hidden views catch up on opening
                self._overlay.param.update(set_index=s, camera=cam)
            if self.rig is not None and tab == "Rig 3D":
                self.rig.camera = cam

    def _open_overlay(self) -> None:
        """The overlay opens on the worst view of the last calibration; later it follows the curator to a
        view the user moved to there, when that view has residuals, and otherwise stays where it was."""
        view = (self.curator.camera, self.curator.set_index)
        first = self._overlay is None
        overlay = self.overlay
        if not first and view != self._curated_view and overlay.has_residuals(*view):
            overlay.param.update(camera=view[0], set_index=view[1])
        self._curated_view = view

    def _on_tab(self, event) -> None:
        tab = self._tab_name()
        if tab == "Reprojection":
            self._open_overlay()
        elif tab == "Pair graph":
            self.graph  # noqa: B018 (built on first opening)
        elif tab == "Rig 3D":
            self._show_rig()

    def _show_rig(self) -> None:
        from cellkit.widgets.calib.rig_view import RigView3D

        run = self.run
        if self.rig is None:
            if run is None:
                return
            self._rig_holder.objects = [pn.pane.Markdown("Building the 3-D view…")]
            self.rig = RigView3D(camera=self.curator.camera, calibration=run.calibration, board_R=run.board_R,
                                 board_t=run.board_t)
            self._rig_holder.objects = [self.rig]
        else:
            updates = dict(camera=self.curator.camera)
            if run is not None and run.calibration is not self.rig.calibration:
                updates.update(calibration=run.calibration, board_R=run.board_R, board_t=run.board_t)
            self.rig.param.update(**updates)

    # ---- calibration ----
    def _start(self) -> None:
        self.busy = True
        self._calibrate.disabled = True
        self._alert.visible = False
        self._set_graph_message("")
        self._progress.param.update(value=0, visible=True)

    def _compute(self, progress) -> tuple[object, Exception | None]:
        try:
            return self.review.calibrate(self.decisions, method=self.method, progress=progress), None
        except Exception as exc:  # shown on the page by _finish; the app keeps working
            if not isinstance(exc, CellkitError):
                traceback.print_exc()
            return None, exc

    def _finish(self, run, error: Exception | None) -> object:
        self.busy = False
        self._calibrate.disabled = False
        self._progress.visible = False
        if isinstance(error, DisconnectedGraphError):
            self._fail(str(error))
            self._set_graph_message(f"Calibration stopped: {error}")
        elif isinstance(error, CellkitError):
            self._fail(str(error))
        elif error is not None:
            self._fail(f"calibration failed unexpectedly: {error!r}")
        else:
            self._run_id = self._newest_run_id()
            self._show(run)
        return run

    def _progress_callback(self, doc=None):
        def progress(stage: str, fraction: float) -> None:
            def apply():
                self._progress.value = int(round(100 * fraction))
                self._stage.object = f"calibrating: {stage}"
            if doc is None:
                apply()
            else:
                doc.add_next_tick_callback(apply)
        return progress

    def calibrate(self) -> object:
        """Calibrate with the current decisions (blocking); returns the CalibrationRun or None on error,
        which is then shown plainly on the page."""
        self._start()
        return self._finish(*self._compute(self._progress_callback()))

    def calibrate_async(self) -> None:
        """Calibrate off the server's event loop (the page stays responsive); the result is shown on the
        loop. Outside a server (a notebook) this is `calibrate`."""
        doc = pn.state.curdoc
        if doc is None or doc.session_context is None:
            self.calibrate()
            return
        from panel.io.state import set_curdoc

        self._start()

        def work() -> None:
            result = self._compute(self._progress_callback(doc))

            def finish() -> None:
                with set_curdoc(doc):
                    self._finish(*result)

            doc.add_next_tick_callback(finish)

        threading.Thread(target=work, daemon=True).start()

    def _fail(self, message: str) -> None:
        self._alert.param.update(object=message, alert_type="danger", visible=True)
        self._stage.object = "calibration failed"

    def _show(self, run) -> None:
        calib = run.calibration
        with pn.io.hold():
            self.run = run
            self.inspector.residuals = run.residuals
            self.uncertainty.calibration = calib
            if self._overlay is not None:
                self._overlay.residuals = run.residuals
            if self._graph is not None:
                self._graph.param.update(pairs=list(calib.pairs), tree=[list(e) for e in run.tree], message="")
            if self.rig is not None or self._tab_name() == "Rig 3D":
                self._show_rig()
            if self.sensors is not None:
                self.sensors.calibration = calib
            elif has_sensor_results(calib):
                self.sensors = SensorInspector(calibration=calib)
                self._tab_names.append(SENSOR_TAB)
                self._tabs.append((SENSOR_TAB, self.sensors))
            per_cam = ", ".join(f"{n} {v:.2f}" for n, v in calib.metrics.get("per_camera_rms_px", {}).items())
            run_id = getattr(run, "run_id", 0)
            restored = ("" if run_id == 0 else "calibration.json · " if run_id is None
                        else f"run {run_id} (restored) · ")
            n_warn = len(calib.metrics.get("warnings", ()))
            warned = f" · ⚠ {n_warn} warning{'s' * (n_warn != 1)} (Uncertainty tab)" if n_warn else ""
            self._stage.object = (f"{restored}**{str(calib.metrics.get('method', self.method)).upper()}: RMS "
                                  f"{float(calib.metrics.get('rms_px') or np.nan):.3f} px** ({per_cam})"
                                  + _rigidity_text(calib.metrics.get("board_rigidity")) + warned)
            self._prepare_export()
            self._runs.object = self._runs_text()

    def _runs_text(self) -> str:
        runs = self.review.store.runs()
        if not runs:
            return "No calibration runs yet."
        lines = ["| run | when (UTC) | method | RMS px | disabled pairs |", "|---|---|---|---|---|"]
        for r in runs[::-1]:
            when = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(r["time"]))
            off = ", ".join("-".join(p) for p in r["metrics"].get("disabled_pairs", [])) or "-"
            rms = "-" if r["rms_px"] is None else f"{r['rms_px']:.3f}"
            lines.append(f"| {r['id']} | {when} | {r['method']} | {rms} | {off} |")
        return "\n".join(lines)

    # ---- export ----
    def download(self, fmt: str) -> tuple[str, bytes]:
        """The last calibration as ``fmt`` for the browser: (file name, contents); a CellkitError when the format
        cannot hold it."""
        return self.review.export_file(self.run.calibration, fmt)

    def _prepare_export(self) -> None:
        """Load the Export download with the last calibration in the chosen format (sent on click)."""
        if self.run is None:
            self._export.disabled = True
            return
        try:
            name, data = self.download(self._export_fmt.value)
        except CellkitError as exc:
            self._export.disabled = True
            self._alert.param.update(object=f"Cannot export as {self._export_fmt.value}: {exc}",
                                     alert_type="danger", visible=True)
            return
        self._export.param.update(file=io.BytesIO(data), filename=name, disabled=False)

    def export(self, fmt: str):
        """Write the last calibration in ``fmt`` inside the session folder; returns the paths written."""
        if self.run is None:
            self._alert.param.update(object="Calibrate first: there is nothing to export.", visible=True)
            return []
        try:
            paths = self.review.export(self.run.calibration, fmt)
        except CellkitError as exc:
            self._alert.param.update(object=str(exc), alert_type="danger", visible=True)
            return []
        where = ", ".join(str(p.relative_to(self.review.root)) for p in paths)
        self._alert.param.update(object=f"Exported {fmt}: {where}", alert_type="success", visible=True)
        return paths


def _rigidity_text(rigidity: dict | None) -> str:
    """Board rigidity (`cellkit.core.calib.evaluation.rigidity`) for the stage line; nothing for older calibrations."""
    if not rigidity or rigidity.get("rmse_mm") is None or not np.isfinite(rigidity["rmse_mm"]):
        return ""
    return f" · board rigidity RMSE {rigidity['rmse_mm']:.2f} mm, bias {rigidity['bias_mm']:+.2f} mm"
