"""The served review page: opens a session (detection with a progress bar, cached per process and on
disk) and then shows the `CalibrationReview`; errors opening the session are shown on the page."""

from __future__ import annotations

import threading
from pathlib import Path

import panel as pn

from cellkit.core.errors import CellkitError
from cellkit.widgets.calib.calibration_review import CalibrationReview

_OPEN_LOCK = threading.Lock()


def _warm_3d_imports() -> None:
    import importlib

    for name in ("vtk", "pyvista", "pyvista.plotting"):
        importlib.import_module(name)


def open_review(root, progress=None):
    """The `ReviewSession` of folder ``root``, opened once per process (two tabs, or a tab and
    `warm_review`, opening at once detect once) and kept in ``pn.state.cache``."""
    from cellkit.io.calib.review import ReviewSession

    key = ("cellkit-review", str(Path(root).resolve()))
    with _OPEN_LOCK:
        review = pn.state.cache.get(key)
        if review is None:
            review = ReviewSession.open(root, progress=progress)
            pn.state.cache[key] = review
    return review


def warm_review(root) -> threading.Thread:
    """Open ``root`` in a background thread (imports, detection or its cache, the first build of the
    views) before anyone asks; an error is left for the page to show."""
    def work() -> None:
        try:
            review = open_review(root)
        except CellkitError:
            return
        # Building the views once, off any page, pays the first-use costs of bokeh and panel models
        # before the first browser asks for them.
        CalibrationReview(review=review, poll_ms=0, rig_3d=False).__panel__().get_root()
    thread = threading.Thread(target=work, daemon=True, name="cellkit-warm")
    thread.start()
    return thread


RIG_LINK = "?view=rig"


def calibrate_app(root, *, rig_3d: bool = True, poll_ms: int = 1000):
    """The served app of session ``root``: the review page, or with ``?view=rig`` the 3-D rig page.

    The review page leaves vtk.js out (the largest script of the page, a second or more to fetch and
    run); with ``rig_3d`` it links to the rig page, which alone loads it.
    """
    doc = pn.state.curdoc
    served = doc is not None and doc.session_context is not None
    view = pn.state.session_args.get("view", [b""])[0] if served else b""
    if rig_3d and view == b"rig":
        return rig_page(root, poll_ms=poll_ms)
    if served:
        pn.extension()  # this page's own (empty) extension list: no vtk.js even when loaded elsewhere
    return review_page(root, rig_3d=False, rig_link=RIG_LINK if rig_3d else "", poll_ms=poll_ms)


def rig_page(root, *, poll_ms: int = 1000) -> pn.Column:
    """The 3-D rig of the newest calibration of session ``root`` (it follows new runs), with a camera to
    highlight; the only page that loads vtk.js."""
    from cellkit.widgets.calib.rig_view import RigView3D

    pn.extension("vtk")
    try:
        review = open_review(root)
    except CellkitError as exc:
        return pn.Column(pn.pane.Alert(f"Cannot open the session: {exc}", alert_type="danger",
                                       css_classes=["ck-alert"]))
    stored, note = review.latest_run()
    title = pn.pane.Markdown(f"### {review.root.name} · rig in 3-D · [back to the review](./)",
                             css_classes=["ck-title"])
    alert = pn.pane.Alert(note, alert_type="warning", visible=bool(note), css_classes=["ck-alert"])
    if stored is None:
        return pn.Column(title, alert, pn.pane.Markdown("No calibration yet: calibrate on the review page, "
                                                        "then reload this page.", css_classes=["ck-rig-note"]))
    cameras = list(stored.calibration.names)
    rig = RigView3D(camera=cameras[0], calibration=stored.calibration, board_R=stored.board_R,
                    board_t=stored.board_t, height=600)  # the page's only view: give it room
    pick = pn.widgets.Select(label="highlight", options=cameras, value=cameras[0], width=140)
    pick.param.watch(lambda e: setattr(rig, "camera", e.new), "value")
    shown = {"run": stored.run_id, "revision": review.store.revision}

    def follow() -> None:  # a new calibration on the review page (any tab) appears here
        revision = review.store.revision
        if revision == shown["revision"]:
            return
        shown["revision"] = revision
        latest, text = review.latest_run()
        alert.param.update(object=text, visible=bool(text))
        if latest is not None and latest.run_id != shown["run"]:
            shown["run"] = latest.run_id
            rig.param.update(calibration=latest.calibration, board_R=latest.board_R, board_t=latest.board_t)

    if poll_ms and pn.state.curdoc is not None and pn.state.curdoc.session_context is not None:
        pn.state.add_periodic_callback(follow, period=poll_ms)
    return pn.Column(title, alert, pick, rig, sizing_mode="stretch_width")


def review_page(root, *, rig_3d: bool = True, rig_link: str = "", poll_ms: int = 1000) -> pn.Column:
    """A page that opens session ``root`` (detection with a progress bar, cached per process and on disk)
    and then shows the `CalibrationReview` (with a Rig 3D tab when ``rig_3d``, else a link to
    ``rig_link`` if given); errors opening the session are shown on the page."""
    from panel.io.state import set_curdoc

    bar = pn.indicators.Progress(value=0, max=100, width=400, css_classes=["ck-detect-progress"])
    note = pn.pane.Markdown(f"Opening **{Path(root).name}**: detecting corners…", css_classes=["ck-loading"])
    page = pn.Column(note, bar, sizing_mode="stretch_width")

    doc = pn.state.curdoc
    shown = {"value": -1}

    def progress(done: int, total: int) -> None:  # called by the detection thread
        value = int(100 * done / max(total, 1))
        if value == shown["value"] and done < total:
            return
        shown["value"] = value

        def apply() -> None:
            bar.value = value
            note.object = f"Opening **{Path(root).name}**: detecting corners… {done} / {total} images"

        if doc is None or doc.session_context is None:
            apply()
        else:
            doc.add_next_tick_callback(apply)  # never the page's models from a worker thread

    def show(review, error) -> None:
        if error is None and rig_3d:
            # pyvista and VTK take seconds to import: do it now, while the user curates. (Not for the
            # separate rig page: the import holds the GIL and would slow this page's first seconds.)
            threading.Thread(target=_warm_3d_imports, daemon=True).start()
        if error is None:
            page.objects = [CalibrationReview(review=review, rig_3d=rig_3d, rig_link=rig_link, poll_ms=poll_ms)]
        else:
            page.objects = [pn.pane.Alert(f"Cannot open the session: {error}", alert_type="danger",
                                          css_classes=["ck-alert"])]

    def attempt():
        try:
            return open_review(root, progress), None
        except CellkitError as exc:
            return None, exc

    cached = pn.state.cache.get(("cellkit-review", str(Path(root).resolve())))
    if doc is None or doc.session_context is None or cached is not None:  # nothing slow left to wait for
        show(*attempt())
        return page

    def work() -> None:  # detection off the event loop, so the progress bar moves
        result = attempt()

        def finish() -> None:
            with set_curdoc(doc):
                show(*result)

        doc.add_next_tick_callback(finish)

    pn.state.onload(lambda: threading.Thread(target=work, daemon=True).start())
    return page
