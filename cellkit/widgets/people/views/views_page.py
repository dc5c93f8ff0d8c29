"""The served view-selection page: opens a people session (keypoints, the operator, a saved model or
forests trained on the labels) once per process behind a progress bar, then shows the
`ViewSelectionInspector` while the drift check of the cameras goes on in the background; errors opening
the session are shown on the page."""

from __future__ import annotations

import argparse
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import panel as pn

from cellkit.core.errors import CellkitError

_JOBS_LOCK = threading.Lock()


@dataclass(frozen=True)
class ViewsOptions:
    """How to open a session for the view-selection page (the ``cellkit serve views`` options)."""

    root: str
    model: str | None = None
    calibration: str | None = None
    n_folds: int = 3
    n_estimators: int = 100

    @property
    def key(self) -> tuple:
        resolve = (lambda p: None if p is None else str(Path(p).resolve()))
        return ("cellkit-views", resolve(self.root), resolve(self.model), resolve(self.calibration), self.n_folds,
                self.n_estimators)


@dataclass
class ViewsJob:
    """Opening one session in a background thread: what it is doing, how far, and the result; then, in
    the same thread while the page is already shown, the drift check of its cameras."""

    options: ViewsOptions
    stage: str = "reading the keypoints"
    done: int = 0
    total: int = 0
    result: tuple | None = None  # (session, operator keypoints, scores)
    error: Exception | None = None
    finished: threading.Event = field(default_factory=threading.Event)
    health: tuple | None = None  # (drift report or None, why not), once the check is done
    health_started: float = 0.0  # time.monotonic() when the drift check began
    health_finished: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        try:
            self.result = self._open()
        except CellkitError as exc:
            self.error = exc
        except Exception as exc:  # shown on the page rather than lost in a thread
            import traceback

            traceback.print_exc()
            self.error = exc
        finally:
            self.finished.set()
        try:
            if self.result is not None:
                self.health = self._check()
        finally:
            self.health_finished.set()

    def _open(self) -> tuple:
        from cellkit.core.people.operator import operator_keypoints
        from cellkit.core.people.view_scores import score_views
        from cellkit.io.people.people_session import read_people_session

        o = self.options
        session = read_people_session(o.root, calibration=o.calibration)
        self.stage = "picking the operator"
        kp = operator_keypoints(session.keypoints.people, list(session.cameras), list(session.frames),
                                session.keypoints.schema)
        model = None
        if o.model is not None:
            from cellkit.io.people.models import load_view_model

            self.stage = "loading the model"
            model = load_view_model(o.model)
        self.stage = "training the view-selection forests" if model is None else "scoring the views"
        labelled, has_label, users = session.labelled()
        scores = score_views(kp, session.cameras, labelled, has_label, [u or "?" for u in users], model=model,
                             n_folds=o.n_folds, n_estimators=o.n_estimators, progress=self._progress)
        return session, kp, scores

    def _check(self) -> tuple:
        from cellkit.widgets.people.views.camera_health import health_report

        session, kp, _ = self.result
        self.health_started = time.monotonic()
        try:
            return health_report(session, kp)
        except Exception as exc:  # the page shows why instead of checking forever
            import traceback

            traceback.print_exc()
            return None, f"No camera health: the drift check failed ({type(exc).__name__}: {exc})"

    def health_params(self) -> dict:
        """The `CameraHealthMonitor` parameters for where the drift check stands."""
        if self.health_finished.is_set():
            report, why = self.health if self.health is not None else (None, "No camera health.")
            return dict(report=report, message=why, checking=False)
        took = time.monotonic() - self.health_started if self.health_started else 0.0
        return dict(report=None, checking=True,
                    message=f"Checking the cameras for drift in the background… {took:.0f} s")

    def _progress(self, done: int, total: int) -> None:
        self.done, self.total = done, total

    @property
    def text(self) -> str:
        counts = f" {self.done} / {self.total}" if self.total else ""
        return f"Opening **{Path(self.options.root).name}**: {self.stage}…{counts}"


def views_job(options: ViewsOptions) -> ViewsJob:
    """The job opening ``options.root``, started once per process (two tabs, or a tab and the server's
    warm start, share it) and kept in ``pn.state.cache``."""
    with _JOBS_LOCK:
        job = pn.state.cache.get(options.key)
        if job is None or job.error is not None:  # a failed open is tried again (the files may be fixed)
            job = ViewsJob(options)
            pn.state.cache[options.key] = job
            threading.Thread(target=job.run, daemon=True, name="cellkit-views-open").start()
    return job


def views_app(root, *, model=None, calibration=None, n_folds: int = 3, n_estimators: int = 100,
              poll_ms: int = 250, tile_route: bool = False) -> pn.Column:
    """The served page of people session ``root``: a progress bar while the session opens (the first
    time in this process), then the `ViewSelectionInspector`, or the error that stopped it. The camera
    health panel shows a progress bar while the drift check (tens of seconds on a long clip) runs on in
    the background, and its strips once it is done; outside a server the page waits for both.
    ``tile_route``: the server has `cellkit.widgets.people.views.tile_route.tile_patterns` (pictures over HTTP)."""
    from panel.io.state import set_curdoc

    from cellkit.widgets.people.views.camera_health import CameraHealthMonitor
    from cellkit.widgets.people.views.view_selection_inspector import ViewSelectionInspector

    job = views_job(ViewsOptions(str(root), model and str(model), calibration and str(calibration), n_folds,
                                 n_estimators))
    bar = pn.indicators.Progress(value=-1, max=100, width=400, css_classes=["ck-views-progress"])
    note = pn.pane.Markdown(job.text, css_classes=["ck-views-loading"])
    page = pn.Column(note, bar, sizing_mode="stretch_width")

    shown: dict = {"monitor": None, "callback": None}

    def show() -> None:
        if job.error is not None:
            page.objects = [pn.pane.Alert(f"Cannot open the people session: {job.error}", alert_type="danger",
                                          css_classes=["ck-alert"])]
            return
        session, kp, scores = job.result
        shown["monitor"] = CameraHealthMonitor(frames=list(session.frames), **job.health_params())
        page.objects = [ViewSelectionInspector(session=session, keypoints=kp, scores=scores, tile_route=tile_route),
                        shown["monitor"]]

    doc = pn.state.curdoc
    if job.finished.is_set() and job.health_finished.is_set() or doc is None or doc.session_context is None:
        job.health_finished.wait()  # outside a server (a notebook, a test): the whole page at once
        show()
        return page

    def poll() -> None:
        if not job.finished.is_set():
            note.object = job.text
            bar.value = int(100 * job.done / job.total) if job.total else -1
            return
        with set_curdoc(doc):
            if not page.objects or page.objects[0] is note:
                show()  # the inspector is usable from now on; the drift check goes on in the background
            monitor = shown["monitor"]
            if monitor is None or job.health_finished.is_set():
                shown["callback"].stop()
            if monitor is not None:  # only what changed (the elapsed seconds, then the report) goes out
                changed = {k: v for k, v in job.health_params().items() if getattr(monitor, k) is not v}
                changed = {k: v for k, v in changed.items() if k == "report" or getattr(monitor, k) != v}
                if changed:
                    monitor.param.update(**changed)

    if job.finished.is_set():
        show()
    pn.state.onload(lambda: shown.update(callback=pn.state.add_periodic_callback(poll, period=poll_ms)))
    return page


def views_app_from_args(argv: list[str]) -> pn.Column:
    """`views_app` from ``panel serve apps/views.py --args SESSION [--model FILE] [--calibration FILE]
    [--folds N] [--trees N] [--tile-route]`` (``--tile-route`` with ``--plugins cellkit.widgets.people.views.tile_route``
    before ``--args``: the pictures over HTTP)."""
    p = argparse.ArgumentParser(prog="apps/views.py")
    p.add_argument("session", nargs="?", default=".")
    p.add_argument("--model", default=None)
    p.add_argument("--calibration", default=None)
    p.add_argument("--folds", type=int, default=3)
    p.add_argument("--trees", type=int, default=100)
    p.add_argument("--tile-route", action="store_true")
    a = p.parse_args(argv)
    return views_app(a.session, model=a.model, calibration=a.calibration, n_folds=a.folds, n_estimators=a.trees,
                     tile_route=a.tile_route)
