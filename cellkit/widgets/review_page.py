"""The served review page: opens a session (detection with a progress bar, cached per process and on
disk) and then shows the `CalibrationReview`; errors opening the session are shown on the page."""

from __future__ import annotations

import threading
from pathlib import Path

import panel as pn

from cellkit.core.errors import CellkitError
from cellkit.widgets.calibration_review import CalibrationReview

_OPEN_LOCK = threading.Lock()


def _warm_3d_imports() -> None:
    import importlib

    for name in ("vtk", "pyvista", "pyvista.plotting"):
        importlib.import_module(name)


def open_review(root, progress=None):
    """The `ReviewSession` of folder ``root``, opened once per process (two tabs, or a tab and
    `warm_review`, opening at once detect once) and kept in ``pn.state.cache``."""
    from cellkit.io.review import ReviewSession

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


def review_page(root, *, rig_3d: bool = True, poll_ms: int = 1000) -> pn.Column:
    """A page that opens session ``root`` (detection with a progress bar, cached per process and on disk)
    and then shows the `CalibrationReview`; errors opening the session are shown on the page."""
    from panel.io.state import set_curdoc

    bar = pn.indicators.Progress(value=0, max=100, width=400, css_classes=["ck-detect-progress"])
    note = pn.pane.Markdown(f"Opening **{Path(root).name}**: detecting corners…", css_classes=["ck-loading"])
    page = pn.Column(note, bar, sizing_mode="stretch_width")

    def progress(done: int, total: int) -> None:
        bar.value = int(100 * done / max(total, 1))
        note.object = f"Opening **{Path(root).name}**: detecting corners… {done} / {total} images"

    def show(review, error) -> None:
        if error is None and rig_3d:
            # pyvista and VTK take seconds to import: do it now, while the user curates
            threading.Thread(target=_warm_3d_imports, daemon=True).start()
        if error is None:
            page.objects = [CalibrationReview(review=review, rig_3d=rig_3d, poll_ms=poll_ms)]
        else:
            page.objects = [pn.pane.Alert(f"Cannot open the session: {error}", alert_type="danger",
                                          css_classes=["ck-alert"])]

    def attempt():
        try:
            return open_review(root, progress), None
        except CellkitError as exc:
            return None, exc

    doc = pn.state.curdoc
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
