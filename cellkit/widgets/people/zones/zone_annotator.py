"""ZoneAnnotator: zones, labels and agreement of one people session for one annotator, over the label store.

Label (FrameLabeler) -> Zones (ZoneEditor) -> Agreement (AgreementReport). Keys work anywhere on the
page while the Label tab is open (a page-wide `KeyListener`); each press is acknowledged only after its
label was committed. Other pages' labels and zones arrive through a short poll of the store's revision;
the annotator's frames go back when the page closes (the browser says so on ``pagehide``, else the
session's end says it) and by themselves when the annotator goes idle (leases expire).
"""

from __future__ import annotations

import html
import threading
from collections import Counter

import panel as pn
import param
from panel.viewable import Viewer

from cellkit.core.errors import CellkitError
from cellkit.core.people.zones import zone_order
from cellkit.widgets.people.zones.agreement_report import AgreementReport
from cellkit.widgets.people.zones.frame_labeler import KEYS, FrameLabeler
from cellkit.widgets.keyboard import KeyListener
from cellkit.widgets.people.zones.zone_editor import ZoneEditor

TABS = ("Label", "Zones", "Agreement")
_LIVE: Counter = Counter()  # open pages per (store, annotator) in this process
_LIVE_LOCK = threading.Lock()


class ZoneAnnotator(Viewer):
    """Annotate the operator's zone in a people session: label frames, draw zones, check agreement."""

    session = param.Parameter(doc="The cellkit.io.people.zone_session.ZoneSession annotated.")
    store = param.Parameter(doc="The cellkit.io.people.label_store.LabelStore (SQLite in the session, or a team database).")
    annotator = param.String(default="", doc="Who is annotating (labels, leases and the place are theirs).")
    poll_ms = param.Integer(default=1000, bounds=(0, None), doc="How often to look for other pages' changes (0: never).")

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
        self.keys = KeyListener(keys=KEYS, status="press 1–9 to label")
        self.keys.param.watch(self._on_key, "presses")
        self.keys.param.watch(lambda e: self._closed(), "leaving")
        self._gone = False
        self.editor.param.watch(self._on_zones, "zones")
        self._overlap = pn.widgets.IntInput(label="Labels per frame", value=store.overlap, start=1, end=9, width=120)
        self._overlap.param.watch(self._on_overlap, "value")
        self._tabs = pn.Tabs(*[(name, w) for name, w in zip(TABS, (self.labeler, self.editor, self.report))],
                             dynamic=False)
        self._tabs.param.watch(self._on_tab, "active")
        n = len(session.frames)
        problems = "".join(f"<li>{html.escape(p)}</li>" for p in session.problems[:8])
        head = pn.pane.HTML(
            f"<div class='ck-title' style='font-size:18px'><b>{html.escape(session.root.name)}</b> · zones and labels · "
            f"{len(session.cameras)} cameras · {n} frames · annotator <b class='ck-annotator'>"
            f"{html.escape(self.annotator)}</b></div>", sizing_mode="stretch_width")
        note = pn.pane.HTML(f"<details><summary>{len(session.problems)} file(s) skipped</summary><ul>{problems}</ul>"
                            "</details>" if problems else "", css_classes=["ck-problems"])
        self._layout = pn.Column(pn.Row(head, self.keys, self._overlap), note, self._tabs, sizing_mode="stretch_width")
        if pn.state.curdoc is not None and pn.state.curdoc.session_context is not None:
            if self.poll_ms:
                pn.state.add_periodic_callback(self.poll, period=self.poll_ms)
            with _LIVE_LOCK:
                _LIVE[(id(store), self.annotator)] += 1
            pn.state.on_session_destroyed(lambda context: self._closed())

    def __panel__(self):
        return self._layout

    @staticmethod
    def _ordered(zones):
        by = {z.name: z for z in zones}
        return [by[n] for n in zone_order(by)]

    # ---- keys ----
    def _on_key(self, event) -> None:
        keys = self.keys
        seq = keys.seq
        if TABS[self._tabs.active] != "Label":
            keys.acknowledge(seq, "keys label frames on the Label tab")
            return
        status = self.labeler.press(keys.key, keys.modifiers)
        keys.acknowledge(seq, status)

    # ---- spreading changes ----
    def _on_zones(self, event) -> None:
        zones = event.new
        self.labeler.zones = zones
        self.report.zones = [z.name for z in zones]

    def _on_overlap(self, event) -> None:
        try:
            if int(event.new) != self.store.overlap:  # not when the poll shows another page's setting
                self.store.set_overlap(int(event.new))
        except CellkitError:
            self._overlap.value = self.store.overlap

    def _on_tab(self, event) -> None:
        if TABS[event.new] == "Agreement":
            self.report.refresh()
        elif TABS[event.new] == "Zones":
            self.editor.frame = self.labeler.frame  # a camera's picture shows the frame being labelled

    def poll(self) -> bool:
        """Pick up what other pages committed (labels, zones, leases); True when there was anything."""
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
        if self.store.overlap != self._overlap.value:
            self._overlap.value = self.store.overlap
        if TABS[self._tabs.active] == "Agreement":
            self.report.refresh()
        return True

    def _closed(self) -> None:
        """The page went away: give the frames back unless another page of this annotator is still open
        here (a reload opens the new page before the old one is gone)."""
        self.labeler.close()
        key = (id(self.store), self.annotator)
        with _LIVE_LOCK:
            if self._gone or key not in _LIVE:
                return
            self._gone = True
            _LIVE[key] -= 1
            last = _LIVE[key] <= 0
            if last:
                del _LIVE[key]
        if last:
            self.leave()

    def leave(self) -> None:
        """Give this annotator's frames back (the page closed)."""
        try:
            self.store.leave(self.annotator)
        except CellkitError:
            pass  # the leases expire by themselves
