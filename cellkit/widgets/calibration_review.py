"""CalibrationReview: the five calibration widgets wired together over one review session.

Curate -> Calibrate (BA or PSO) -> review reprojection, pair graph and rig -> fix -> recalibrate -> export.
Every decision goes to the session's decision store the moment it is made; decisions made in another
tab or process arrive through a short poll of the store's revision counter.
"""

from __future__ import annotations

import threading
import traceback

import numpy as np
import panel as pn
import param
from panel.viewable import Viewer

from cellkit.core.errors import CellkitError, DisconnectedGraphError
from cellkit.io.store import Decisions
from cellkit.widgets.corner_inspector import CornerInspector
from cellkit.widgets.frame_curator import FrameCurator
from cellkit.widgets.pair_graph_editor import PairGraphEditor
from cellkit.widgets.reprojection_overlay import ReprojectionOverlay
from cellkit.widgets.rig_view import RigView3D

EXPORT_FORMATS = ("cellkit", "opencv", "pose2sim", "ros", "kalibr")


class CalibrationReview(Viewer):
    """The calibration review flow for one session (``cellkit.io.review.ReviewSession``)."""

    review = param.Parameter(doc="A cellkit.io.review.ReviewSession: observations, images, store, calibrate, export.")
    decisions = param.ClassSelector(class_=Decisions, default=Decisions(), doc="The session's decisions (the store's).")
    method = param.Selector(default="ba", objects=["ba", "pso"], doc="Global refinement of the next calibration.")
    run = param.Parameter(default=None, doc="The last CalibrationRun (None before the first).")
    busy = param.Boolean(default=False, doc="A calibration is running.")
    poll_ms = param.Integer(default=1000, bounds=(0, None), doc="How often to look for other tabs' decisions (0: never).")
    rig_3d = param.Boolean(default=True, doc="Show the 3-D rig view (needs VTK off-screen rendering).")

    def __init__(self, **params):
        super().__init__(**params)
        rv = self.review
        self.decisions = rv.store.decisions()
        self._revision = rv.store.revision
        self._syncing = False
        common = dict(observations=rv.observations, decisions=self.decisions)
        first = rv.observations.cameras[0]
        self.curator = FrameCurator(images=rv.image, quality=rv.quality, flags=dict(rv.flags), camera=first,
                                    **common)
        self.inspector = CornerInspector(images=rv.image, camera=first, **common)
        self.overlay = ReprojectionOverlay(observations=rv.observations, images=rv.image, camera=first)
        self.graph = PairGraphEditor(**common)
        self.rig = RigView3D(camera=first) if self.rig_3d else None
        self._widgets = [self.curator, self.inspector, self.graph]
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
        self._export = pn.widgets.Button(label="Export", width=90, disabled=True)
        self._export.on_click(lambda e: self.export(self._export_fmt.value))
        self._runs = pn.pane.Markdown(self._runs_text(), css_classes=["ck-runs"])
        flagged = (f" · ⚠ {len(rv.flags)} views could not be read (flagged in the grid)" if rv.flags else "")
        head = pn.pane.Markdown(f"### {rv.root.name} · {len(rv.observations.cameras)} cameras · "
                                f"{rv.observations.n_sets} sets{flagged}", css_classes=["ck-title"])
        tabs = [("Curate", pn.Column(self.curator, self.inspector)), ("Reprojection", self.overlay),
                ("Pair graph", self.graph)]
        if self.rig is not None:
            tabs.append(("Rig 3D", self.rig))
        tabs.append(("Runs", self._runs))
        self._tabs = pn.Tabs(*tabs, dynamic=True)
        self._layout = pn.Column(
            head, pn.Row(self._method, self._calibrate, self._progress, self._stage, self._export_fmt, self._export),
            self._alert, self._tabs, sizing_mode="stretch_width",
        )
        if self.poll_ms:
            pn.state.add_periodic_callback(self.poll, period=self.poll_ms)

    def __panel__(self):
        return self._layout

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
        return True

    def _follow(self, *events) -> None:
        s, cam = self.curator.set_index, self.curator.camera
        with pn.io.hold():
            self.inspector.param.update(set_index=s, camera=cam)
            self.overlay.param.update(set_index=s, camera=cam)
            if self.rig is not None:
                self.rig.camera = cam

    # ---- calibration ----
    def calibrate(self) -> object:
        """Calibrate with the current decisions (blocking); shows the result or the error plainly."""
        self.param.update(busy=True)
        self._calibrate.disabled = True
        self._alert.visible = False
        self.graph.message = ""
        self._progress.param.update(value=0, visible=True)

        def progress(stage: str, fraction: float) -> None:
            self._progress.value = int(round(100 * fraction))
            self._stage.object = f"calibrating: {stage}"

        try:
            run = self.review.calibrate(self.decisions, method=self.method, progress=progress)
        except DisconnectedGraphError as exc:
            self._fail(str(exc))
            self.graph.message = f"Calibration stopped: {exc}"
            return None
        except CellkitError as exc:
            self._fail(str(exc))
            return None
        except Exception as exc:  # keep the app alive and say what broke
            self._fail(f"calibration failed unexpectedly: {exc!r}")
            traceback.print_exc()
            return None
        finally:
            self.param.update(busy=False)
            self._calibrate.disabled = False
            self._progress.visible = False
        self._show(run)
        return run

    def calibrate_async(self) -> threading.Thread:
        """Run `calibrate` in a thread so the page stays responsive."""
        thread = threading.Thread(target=self.calibrate, daemon=True)
        thread.start()
        return thread

    def _fail(self, message: str) -> None:
        self._alert.param.update(object=message, alert_type="danger", visible=True)
        self._stage.object = "calibration failed"

    def _show(self, run) -> None:
        calib = run.calibration
        with pn.io.hold():
            self.run = run
            self.inspector.residuals = run.residuals
            self.overlay.residuals = run.residuals
            self.graph.param.update(pairs=list(calib.pairs), tree=[list(e) for e in run.tree], message="")
            if self.rig is not None:
                self.rig.param.update(calibration=calib, board_R=run.board_R, board_t=run.board_t)
            per_cam = ", ".join(f"{n} {v:.2f}" for n, v in calib.metrics.get("per_camera_rms_px", {}).items())
            self._stage.object = (f"**{calib.metrics.get('method', self.method).upper()}: RMS "
                                  f"{calib.metrics.get('rms_px', np.nan):.3f} px** ({per_cam})")
            self._export.disabled = False
            self._runs.object = self._runs_text()

    def _runs_text(self) -> str:
        runs = self.review.store.runs()
        if not runs:
            return "No calibration runs yet."
        lines = ["| run | when (UTC) | method | RMS px | disabled pairs |", "|---|---|---|---|---|"]
        import time as _time

        for r in runs[::-1]:
            when = _time.strftime("%Y-%m-%d %H:%M:%S", _time.gmtime(r["time"]))
            off = ", ".join("-".join(p) for p in r["metrics"].get("disabled_pairs", [])) or "-"
            rms = "-" if r["rms_px"] is None else f"{r['rms_px']:.3f}"
            lines.append(f"| {r['id']} | {when} | {r['method']} | {rms} | {off} |")
        return "\n".join(lines)

    # ---- export ----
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


_OPEN_LOCK = threading.Lock()


def review_page(root, *, rig_3d: bool = True, poll_ms: int = 1000) -> pn.Column:
    """A page that opens session ``root`` (detection with a progress bar, cached per process and on disk)
    and then shows the `CalibrationReview`; errors opening the session are shown on the page."""
    from pathlib import Path

    from cellkit.io.review import ReviewSession

    key = ("cellkit-review", str(Path(root).resolve()))
    bar = pn.indicators.Progress(value=0, max=100, width=400, css_classes=["ck-detect-progress"])
    note = pn.pane.Markdown(f"Opening **{Path(root).name}**: detecting corners…", css_classes=["ck-loading"])
    page = pn.Column(note, bar, sizing_mode="stretch_width")

    def progress(done: int, total: int) -> None:
        bar.value = int(100 * done / max(total, 1))
        note.object = f"Opening **{Path(root).name}**: detecting corners… {done} / {total} images"

    def load() -> None:
        try:
            with _OPEN_LOCK:  # two tabs opening at once detect once
                review = pn.state.cache.get(key)
                if review is None:
                    review = ReviewSession.open(root, progress=progress)
                    pn.state.cache[key] = review
            app = CalibrationReview(review=review, rig_3d=rig_3d, poll_ms=poll_ms)
            page.objects = [app]
        except CellkitError as exc:
            page.objects = [pn.pane.Alert(f"Cannot open the session: {exc}", alert_type="danger",
                                          css_classes=["ck-alert"])]

    if pn.state.curdoc is not None and pn.state.curdoc.session_context is not None:
        pn.state.onload(load, threaded=True)
    else:
        load()
    return page
