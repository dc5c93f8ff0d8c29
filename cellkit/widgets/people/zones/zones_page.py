"""The served zones page: the annotator is the server's login (``--basic-auth``, OAuth: Panel's
``pn.state.user``) when it has one; without one the page asks for a name (kept in the address,
``?annotator=NAME``, so a reload comes back to the same place). It opens the session and its label store
once per process and shows the `ZoneAnnotator`; errors opening either are shown on the page.

Bokeh's own reconnection is turned off for this page (it would re-pull a new session into the old page
and show its own notices): the page's `LabelKeys` says the connection is lost, keeps the keys pressed
meanwhile and reloads the page when the server answers again; a script in the page's head catches the keys
pressed while that reload loads."""

from __future__ import annotations

import html
import threading
from pathlib import Path

import panel as pn

from cellkit.core.errors import CellkitError
from cellkit.core.people.labeling.zones import clean_name

_OPEN_LOCK = threading.Lock()


def open_zones(root, db: str | None = None):
    """(ZoneSession, LabelStore) of session ``root``, opened once per process and kept in ``pn.state.cache``;
    the zones of ``zones.json`` / ``zone_polygons.json`` go into a store that never had any."""
    from cellkit.io.people.label_store import LabelStore
    from cellkit.io.people.zone_session import ZoneSession
    from cellkit.io.people.zones_file import read_zones

    key = ("cellkit-zones", str(Path(root).resolve()), db)
    with _OPEN_LOCK:
        opened = pn.state.cache.get(key)
        if opened is None:
            session = ZoneSession.open(root)
            store = LabelStore.for_session(root, db)
            if not store.zones_initialised():
                zones, problems = read_zones(root)
                session.problems.extend(problems)
                store.import_zones(zones)
            opened = (session, store)
            pn.state.cache[key] = opened
    return opened


def zones_app(root, db: str | None = None, *, poll_ms: int = 1000, coordinators=()):
    """The page of session ``root`` (label store ``db``, default the session's SQLite file); ``coordinators``:
    who may change the labels per frame."""
    doc = pn.state.curdoc
    served = doc is not None and doc.session_context is not None
    pn.extension()
    if served:
        from cellkit.widgets.people.zones.frame_labeler import KEYS
        from cellkit.widgets.people.zones.label_keys import early_keys_template

        doc.config.update(reconnect_session=False, notify_connection_status=False)
        doc.template = early_keys_template(KEYS)
    user = pn.state.user if served else None
    raw = pn.state.session_args.get("annotator", [b""])[0] if served else b""
    name, problem = "", ""
    if user:
        try:
            name = clean_name(user, "login name")
        except CellkitError as exc:
            return _alert(f"Your login cannot be an annotator's name: {exc}")
    elif raw:
        try:
            name = clean_name(raw.decode("utf-8", "replace"), "annotator name")
        except CellkitError as exc:
            problem = str(exc)
    if not name:
        return _ask_name(root, db, problem, poll_ms, coordinators)
    page = annotator_page(root, name, db, poll_ms=poll_ms, coordinators=coordinators, signed_in=bool(user))
    if user and raw and raw.decode("utf-8", "replace") != name:
        page.insert(0, pn.pane.Alert(f"Signed in as {html.escape(name)}: the address's annotator name is not used.",
                                     alert_type="info", css_classes=["ck-login-note"]))
    return page


def annotator_page(root, annotator: str, db: str | None = None, *, poll_ms: int = 1000, coordinators=(),
                   signed_in: bool = False) -> pn.Column:
    """The `ZoneAnnotator` of ``annotator`` on session ``root``, or the error that stopped it."""
    from cellkit.widgets.people.zones.zone_annotator import ZoneAnnotator

    try:
        session, store = open_zones(root, db)
        return pn.Column(ZoneAnnotator(session=session, store=store, annotator=annotator, poll_ms=poll_ms,
                                       coordinators=list(coordinators), signed_in=signed_in),
                         sizing_mode="stretch_width")
    except CellkitError as exc:
        return _alert(f"Cannot open the session: {exc}")


def _alert(text: str) -> pn.Column:
    return pn.Column(pn.pane.Alert(html.escape(text), alert_type="danger", css_classes=["ck-alert"]))


def _ask_name(root, db, problem: str, poll_ms: int, coordinators) -> pn.Column:
    field = pn.widgets.TextInput(label="Your name (labels are kept per annotator)", placeholder="e.g. alice",
                                 width=320, css_classes=["ck-name"])
    start = pn.widgets.Button(label="Start labelling", color="primary", width=160, css_classes=["ck-start"])
    alert = pn.pane.Alert(html.escape(problem), alert_type="danger", visible=bool(problem), css_classes=["ck-alert"])
    page = pn.Column(pn.pane.HTML(f"<h3>{html.escape(Path(root).name)} · zones and labels</h3>"), field, start, alert,
                     sizing_mode="stretch_width")

    def go(event=None) -> None:
        try:
            name = clean_name(field.value_input or field.value, "annotator name")
        except CellkitError as exc:
            alert.param.update(object=html.escape(str(exc)), visible=True)
            return
        if pn.state.location is not None:
            pn.state.location.update_query(annotator=name)  # a reload keeps the name, and so the place
        page.objects = annotator_page(root, name, db, poll_ms=poll_ms, coordinators=coordinators).objects

    start.on_click(go)
    field.param.watch(go, "enter_pressed")
    return page
