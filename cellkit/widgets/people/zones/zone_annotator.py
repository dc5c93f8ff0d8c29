"""ZoneAnnotator: zones, labels and agreement of one people session for one annotator, over the label store.

Label (FrameLabeler) -> Zones (ZoneEditor) -> Agreement (AgreementReport) -> Overview (LabelOverview). Keys
work anywhere on the page while the Label tab is open (a page-wide `LabelKeys`); each press is
acknowledged only after its label was committed, and presses the server has not acknowledged stay in the
page across a lost connection (see `label_keys`). Other pages' labels and zones arrive through a short
poll of the store's revision; the annotator's frames go back when the page closes (the browser says so on
``pagehide``, else the session's end says it) and by themselves when the annotator goes idle (leases expire).

"Labels per frame" (the store's overlap) can be changed by the ``coordinators`` only: whoever starts the
server names them (``cellkit serve zones --coordinator NAME``), since that person answers for the session
and no page can be trusted to appoint itself; without a login a name is only typed, so the rule guards
against slips, not against someone typing the coordinator's name. The poll also warns when this
annotator has the app open in another connected page of this server.
"""

from __future__ import annotations

import html
import logging
import threading

import panel as pn
import param
from panel.viewable import Viewer

from cellkit.core.errors import CellkitError
from cellkit.core.people.labeling.zones import zone_order
from cellkit.widgets.people.zones.agreement_report import AgreementReport
from cellkit.widgets.people.zones.frame_labeler import KEYS, FrameLabeler
from cellkit.widgets.people.zones.label_keys import LabelKeys
from cellkit.widgets.people.zones.label_overview import LabelOverview
from cellkit.widgets.people.zones.zone_editor import ZoneEditor

TABS = ("Label", "Zones", "Agreement", "Overview")
_PAGES: dict[tuple, set] = {}  # the open pages of each (store, annotator) in this process
_PAGES_LOCK = threading.Lock()
_LOG = logging.getLogger(__name__)


def _connected(page) -> bool:
    """Whether a served page's browser is connected now (its websocket open)."""
    context = page._context
    session = None if context is None or context.destroyed else context.session
    return session is not None and session.connection_count > 0


class ZoneAnnotator(Viewer):
    """Annotate the operator's zone in a people session: label frames, draw zones, check agreement."""

    session = param.Parameter(doc="The cellkit.io.people.zone_session.ZoneSession annotated.")
    store = param.Parameter(doc="The cellkit.io.people.label_store.LabelStore (SQLite in the session, or a team database).")
    annotator = param.String(default="", doc="Who is annotating (labels, leases and the place are theirs).")
    poll_ms = param.Integer(default=1000, bounds=(0, None), doc="How often to look for other pages' changes (0: never).")
    coordinators = param.List(default=[], item_type=str, doc="Who may change 'Labels per frame' (named by whoever "
                              "starts the server; empty: nobody in the app).")
    signed_in = param.Boolean(default=False, doc="Whether the annotator is the server's login (else a typed name).")
    twice = param.Integer(default=0, constant=True, doc="Other connected pages of this annotator on this server, "
                          "as of the last poll (read-only; the page warns when it is not 0).")

    def __init__(self, **params):
        super().__init__(**params)
        store, session = self.store, self.session
        self._revision = store.revision
        zones = self._ordered(store.zones())
        place = store.join(self.annotator)
        frames = [int(f) for f in session.frames]
        if place is None or place not in frames:
            place = store.claim(self.annotator, frames)
        start = place if place is not None else (frames[0] if frames else 0)
        self.labeler = FrameLabeler(session=session, store=store, annotator=self.annotator, zones=zones, frame=start)
        self.editor = ZoneEditor(session=session, store=store, zones=zones, frame=start)
        self.report = AgreementReport(store=store, session=session, zones=[z.name for z in zones])
        self.overview = LabelOverview(store=store, frames=frames, annotator=self.annotator, overlap=store.overlap)
        self.keys = LabelKeys(keys=KEYS, status="press 1–9 to label", owner=self.annotator, frame=start)
        self.keys.param.watch(self._on_key, "presses")
        self.keys.param.watch(lambda e: self._closed(), "leaving")
        self.labeler.param.watch(lambda e: setattr(self.keys, "frame", e.new), "frame")
        self._gone = False
        self.editor.param.watch(self._on_zones, "zones")
        self._overlap = pn.widgets.IntInput(label="Labels per frame", value=store.overlap, start=1, end=9, width=120,
                                            disabled=not self.coordinates, css_classes=["ck-overlap"])
        self._overlap.param.watch(self._on_overlap, "value")
        self._overlap_note = pn.pane.HTML(self._overlap_text(), css_classes=["ck-overlap-note"], width=230)
        self._twice = pn.pane.Alert("", alert_type="warning", visible=False, css_classes=["ck-twice"],
                                    sizing_mode="stretch_width")
        self._tabs = pn.Tabs(*[(name, w) for name, w in zip(TABS, (self.labeler, self.editor, self.report,
                                                                     self.overview))], dynamic=False)
        self._tabs.param.watch(self._on_tab, "active")
        n = len(session.frames)
        problems = "".join(f"<li>{html.escape(p)}</li>" for p in session.problems[:8])
        how = "signed in" if self.signed_in else "name typed"
        head = pn.pane.HTML(
            f"<div class='ck-title' style='font-size:18px'><b>{html.escape(session.root.name)}</b> · zones and labels · "
            f"{len(session.cameras)} cameras · {n} frames · annotator <b class='ck-annotator'>"
            f"{html.escape(self.annotator)}</b> <span class='ck-identity' style='color:#555;font-size:13px'>({how})"
            "</span></div>", sizing_mode="stretch_width")
        note = pn.pane.HTML(f"<details><summary>{len(session.problems)} file(s) skipped</summary><ul>{problems}</ul>"
                            "</details>" if problems else "", css_classes=["ck-problems"])
        self._layout = pn.Column(pn.Row(head, self.keys, self._overlap, self._overlap_note), self._twice, note,
                                 self._tabs, sizing_mode="stretch_width")
        doc = pn.state.curdoc
        self._context = doc.session_context if doc is not None else None
        self._key = (id(store), self.annotator)
        if self._context is not None:
            if self.poll_ms:
                pn.state.add_periodic_callback(self.poll, period=self.poll_ms)
            with _PAGES_LOCK:
                _PAGES.setdefault(self._key, set()).add(self)
            pn.state.on_session_destroyed(lambda context: self._closed())

    def __panel__(self):
        return self._layout

    @staticmethod
    def _ordered(zones):
        by = {z.name: z for z in zones}
        return [by[n] for n in zone_order(by)]

    @property
    def coordinates(self) -> bool:
        """Whether this annotator may change 'Labels per frame'."""
        return self.annotator in self.coordinators

    def _overlap_text(self) -> str:
        esc = html.escape
        if self.coordinates:
            text = "you coordinate: raising it hands the frames labelled fewer times to the others"
        elif self.coordinators:
            text = f"set by the coordinator ({esc(', '.join(self.coordinators))})"
        else:
            text = "fixed: the server names who may change it (--coordinator NAME)"
        return f"<span class='ck-overlap-text' style='color:#555;font-size:12px'>{text}</span>"

    # ---- keys ----
    def _on_key(self, event) -> None:
        keys = self.keys
        seq = keys.seq
        if TABS[self._tabs.active] != "Label":
            keys.acknowledge(seq, "keys label frames on the Label tab")
            return
        try:
            status = self.labeler.press(keys.key, keys.modifiers, press_id=keys.press, replayed=keys.replayed)
        except Exception as exc:  # a press is answered, whatever happened: never left looking pending or saved
            _LOG.exception("key %r failed", keys.key)
            status = f"key {keys.key!r} NOT saved: {type(exc).__name__}: {exc}"
        keys.acknowledge(seq, status)

    # ---- spreading changes ----
    def _on_zones(self, event) -> None:
        zones = event.new
        self.labeler.zones = zones
        self.report.zones = [z.name for z in zones]

    def _on_overlap(self, event) -> None:
        try:
            if int(event.new) == self.store.overlap:  # the poll shows another page's setting
                return
            if self.coordinates:  # the widget is disabled for the others; a crafted message is refused too
                self.store.set_overlap(int(event.new))
                self.overview.overlap = int(event.new)
                return
        except CellkitError:
            pass
        self._overlap.value = self.store.overlap

    def _on_tab(self, event) -> None:
        if TABS[event.new] == "Agreement":
            self.report.refresh()
        elif TABS[event.new] == "Overview":
            self.overview.refresh()
        elif TABS[event.new] == "Zones":
            self.editor.frame = self.labeler.frame  # a camera's picture shows the frame being labelled

    def poll(self) -> bool:
        """Pick up what other pages committed (labels, zones, leases); True when there was anything. Also
        warns when this annotator has another page open here."""
        self._check_twice()
        try:
            revision = self.store.revision
        except CellkitError:
            return False
        if revision == self._revision:
            return False
        seen, self._revision = self._revision, revision
        if self.labeler.wrote(range(seen + 1, revision + 1)):
            return False  # only this page's own labels: it shows them already
        zones = self._ordered(self.store.zones())
        if zones != self.editor.zones:
            self.editor.zones = zones  # spreads to the labeler and the report
        self.labeler.refresh()
        overlap = self.store.overlap
        if overlap != self._overlap.value:
            self._overlap.value = overlap
        self.overview.overlap = overlap
        if TABS[self._tabs.active] == "Agreement":
            self.report.refresh()
        elif TABS[self._tabs.active] == "Overview":
            self.overview.refresh()
        return True

    def _check_twice(self) -> None:
        with _PAGES_LOCK:
            pages = list(_PAGES.get(self._key, ()))
        n = sum(1 for p in pages if p is not self and _connected(p)) if _connected(self) else 0
        if n == self.twice:
            return
        with param.edit_constant(self):
            self.twice = n
        who = html.escape(self.annotator)
        hint = "" if self.signed_in else " If that other page is not yours, choose another name."
        self._twice.param.update(visible=bool(n), object=(
            f"⚠ <b>{who}</b> has this app open in {n + 1} pages: they label, undo and take frames as one annotator "
            f"(the same labels, the same place). Close the other page{'s' if n > 1 else ''}.{hint}") if n else "")

    def _closed(self) -> None:
        """The page went away: give the frames back unless another page of this annotator is still open
        here (a reload opens the new page before the old one is gone)."""
        self.labeler.close()
        with _PAGES_LOCK:
            pages = _PAGES.get(self._key)
            if self._gone or pages is None or self not in pages:
                return
            self._gone = True
            pages.discard(self)
            last = not pages
            if last:
                del _PAGES[self._key]
        if last:
            self.leave()

    def leave(self) -> None:
        """Give this annotator's frames back (the page closed)."""
        try:
            self.store.leave(self.annotator)
        except CellkitError:
            pass  # the leases expire by themselves
