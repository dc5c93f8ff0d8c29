"""FrameLabeler: the operator's zone, frame by frame, seen from every camera at once; every label is
committed to the label store before the page calls it saved."""

from __future__ import annotations

import html

import panel as pn
import param
from panel.viewable import Viewer

from cellkit.core.errors import CellkitError
from cellkit.core.people.labeling.zones import Zone, key_for_zone, zone_for_key
from cellkit.widgets._tile_grid import TileGrid
from cellkit.widgets.people.zones._labeler_tiles import LabelerTiles
from cellkit.widgets.people.zones._zone_tiles import zone_hex

KEYS = [*"123456789", "ArrowLeft", "ArrowRight", " ", "z", "Z", "Backspace", "Enter"]
HELP = ("<b>1–9</b> label the zone · <b>←/→</b> step (Shift: 10) · <b>Space</b> same zone as your frame before · "
        "<b>Z</b> or <b>Backspace</b> undo · <b>Enter</b> next frame for you")


class FrameLabeler(Viewer):
    """Label the operator's zone in each frame, looking at every camera of the frame at once (the images,
    or the skeletons on an empty canvas when the session has no images).

    Keys (anywhere on the page; the page's `KeyListener` hands them to `press`): 1-9 label with the zone of
    that key, left / right step one frame (with Shift ten), Space gives this frame the label of your
    nearest labelled frame before it (the frame you came from after an auto-advance that skipped frames
    others hold), Z or Backspace undoes your newest label (also after a reload), Enter goes to the next
    frame handed out to you. After a label the labeler moves on to your next frame (see ``advance``).

    A press may carry the page's id for it (``press_id``): the store records the outcome with it, and a
    press sent again after a lost connection (``replayed``) that had been committed is answered from that
    record instead of being done twice.
    """

    session = param.Parameter(doc="The cellkit.io.people.zone_session.ZoneSession shown (frames, cameras, keypoints, images).")
    store = param.Parameter(doc="The cellkit.io.people.label_store.LabelStore every label is committed to.")
    annotator = param.String(default="", doc="Who labels: every label, lease and place is theirs.")
    zones = param.List(default=[], item_type=Zone, doc="The zones, in key order (key n labels the n-th).")
    frame = param.Integer(default=0, doc="The frame shown.")
    advance = param.Boolean(default=True, doc="After a label, go on to the next frame handed out to this annotator.")
    tile_width = param.Integer(default=380, bounds=(80, 1280), doc="Width of one camera's tile, px.")
    n_cols = param.Integer(default=3, bounds=(1, 12), doc="Tiles per row.")
    labels = param.Dict(default={}, constant=True, doc="This annotator's committed labels {frame: zone} (read-only).")
    message = param.String(default="", constant=True, doc="What the last action did, as shown on the page.")
    error = param.String(default="", constant=True, doc="Why the last action failed ('' when it did not).")

    def __init__(self, **params):
        self._holders: dict = {}
        self._labelled: set[int] = set()  # frames anyone labelled, as of the last refresh and this page's labels
        self._grid = TileGrid(sizing_mode="stretch_width", css_classes=["ck-views"])
        self._status = pn.pane.HTML("", css_classes=["ck-label-status"], sizing_mode="stretch_width")
        self._legend = pn.pane.HTML("", css_classes=["ck-zone-keys"], sizing_mode="stretch_width")
        self._help = pn.pane.HTML(f"<span style='color:#555;font-size:12px'>{HELP}</span>", css_classes=["ck-help"])
        self._prev = pn.widgets.Button(label="◀ Prev", width=80)
        self._next = pn.widgets.Button(label="Next ▶", width=80)
        self._mine = pn.widgets.Button(label="My next frame", width=130)
        self._undo = pn.widgets.Button(label="Undo", width=80)
        super().__init__(**params)
        self._frames = [int(f) for f in self.session.frames]
        self._index = {f: i for i, f in enumerate(self._frames)}
        self._prev.on_click(lambda e: self.step(-1))
        self._next.on_click(lambda e: self.step(1))
        self._mine.on_click(lambda e: self.next_frame())
        self._undo.on_click(lambda e: self.undo())
        self._layout = pn.Column(
            pn.Row(self._prev, self._next, self._mine, self._undo, self._help),
            self._legend, self._status, self._grid, sizing_mode="stretch_width")
        self._pending = self._waiting = False
        self._own_revisions: set[int] = set()
        self._tiles = LabelerTiles(self.session)
        self._tiles.forget(self.zones)
        self.refresh()
        if self.frame not in self._index:
            self.frame = self._frames[0] if self._frames else 0
        self._draw()

    def __panel__(self):
        return self._layout

    # ---- state from the store ----
    def refresh(self) -> None:
        """Re-read this annotator's labels, who holds which frame and the totals (after another page wrote)."""
        labels = self.store.labels(self.annotator)
        everyone = self.store.labels()
        self._holders = self.store.holders()
        self._labelled = {f for f, _ in everyone}
        with param.edit_constant(self):
            self.labels = labels
        self._schedule()

    def wrote(self, revisions) -> bool:
        """Whether every store revision in ``revisions`` is one of this labeler's own label writes (so a
        poll that sees only those has nothing to re-read)."""
        return all(r in self._own_revisions for r in revisions)

    # ---- actions (each commits before it reports) ----
    def label(self, zone: str, press: str | None = None, note: str = ""):
        """Label the shown frame with ``zone``; returns the store's Ack (None when it failed). ``press``: the
        page's id of the key press (recorded with the label)."""
        frame = self.frame
        try:
            ack = self.store.record_label(self.annotator, frame, zone, frames=self._frames if self.advance else None,
                                          press=press)
        except CellkitError as exc:
            return self._fail(f"frame {frame} NOT saved: {exc}")
        self._own_revisions.add(ack.revision)
        self._labelled.add(frame)
        labels = dict(self.labels)
        labels[frame] = zone
        text = f"frame {frame} → zone {zone} ✓ saved" + note
        if self.advance and ack.next_frame is None:
            text += " · every frame handed out is done"
        self._done(text, labels=labels)
        if self.advance and ack.next_frame is not None:
            self.frame = int(ack.next_frame)  # the next key labels the next frame, drawn or not yet
        return ack

    def carry_forward(self, press: str | None = None):
        """Give the shown frame the label of your nearest labelled frame before it in the session (after
        an auto-advance that skipped frames held by others: the frame you labelled last); None when there
        is none."""
        i = self._index.get(self.frame, 0)
        before = max((self._index[f] for f in self.labels if self._index.get(f, i) < i), default=None)
        source = None if before is None else self._frames[before]
        previous = None if source is None else self.labels[source]
        if previous is None or previous not in self._zone_names():
            self._done(f"frame {self.frame}: no label of yours before it to carry forward")
            return None
        return self.label(previous, press, note="" if before == i - 1 else f" (as frame {source})")

    def undo(self, press: str | None = None):
        """Take back your newest label (it may be from before a reload) and show its frame."""
        try:
            ack = self.store.undo(self.annotator, press=press)
        except CellkitError as exc:
            return self._fail(f"undo NOT saved: {exc}")
        if ack is None:
            self._done("nothing to undo")
            return None
        labels = {f: z for f, z in self.labels.items() if f != ack.frame}
        if ack.zone is not None:
            labels[ack.frame] = ack.zone
        self._own_revisions.add(ack.revision)
        if ack.zone is None:  # did anyone else label it? (rare: ask the store)
            self._labelled = {f for f, _ in self.store.labels()}
        now = f"zone {ack.zone}" if ack.zone is not None else "no label"
        self._done(f"undone: frame {ack.frame} has {now} again ✓ saved", labels=labels)
        self.frame = int(ack.frame)
        return ack

    def step(self, n: int, press: str | None = None) -> None:
        """Show the frame ``n`` places later (earlier when negative) in the session's order."""
        if not self._frames:
            return
        i = min(max(self._index.get(self.frame, 0) + int(n), 0), len(self._frames) - 1)
        self.go(self._frames[i], press)

    def go(self, frame: int, press: str | None = None) -> None:
        """Show ``frame`` and remember it as this annotator's place."""
        self.frame = int(frame)
        try:
            self.store.move(self.annotator, self.frame, press=press)
        except CellkitError as exc:
            self._fail(f"your place was not saved: {exc}")

    def next_frame(self, press: str | None = None) -> None:
        """Go to the next frame handed out to this annotator (leasing a new block when theirs is done)."""
        try:
            frame = self.store.claim(self.annotator, self._frames, after=self.frame, press=press)
        except CellkitError as exc:
            self._fail(f"no frame handed out: {exc}")
            return
        if frame is None:
            self._done("every frame has its labels: nothing left to hand out")
        else:
            self.frame = frame
            self._holders = self.store.holders()
            self._schedule()

    def press(self, key: str, modifiers=(), press_id: str | None = None, replayed: bool = False) -> str:
        """Act on a key press (see the class docstring); returns the text the page acknowledges it with.
        ``press_id``: the page's id of the press; ``replayed``: it was sent again after a lost connection
        (then, when the store has it committed, it is not done again)."""
        press = press_id or None
        if replayed and press is not None:
            try:
                done = self.store.committed(press)
            except CellkitError as exc:
                self._fail(f"key {key} NOT saved: {exc}")
                return self.error
            if done is not None:
                return self._again(done)
        text = self._act(key, modifiers, press)
        if replayed and press is not None and self.error:  # did the first sending commit it meanwhile?
            done = self.store.committed(press)
            if done is not None:
                return self._again(done)
        return text

    def _act(self, key: str, modifiers, press: str | None) -> str:
        zone = zone_for_key(key, self._zone_names())
        if zone is not None:
            self.label(zone, press)
        elif key in "123456789" and len(key) == 1:
            self._done(f"key {key}: there are only {len(self.zones)} zones")
        elif key in ("ArrowLeft", "ArrowRight"):
            self.step((10 if "shift" in modifiers else 1) * (-1 if key == "ArrowLeft" else 1), press)
            return f"frame {self.frame}"
        elif key == " ":
            self.carry_forward(press)
        elif key in ("z", "Z", "Backspace"):
            self.undo(press)
        elif key == "Enter":
            self.next_frame(press)
            return f"frame {self.frame}"
        return self.error or self.message

    def _again(self, done) -> str:
        """A press sent again that the store had committed (a `cellkit.io.people.label_store.Press`):
        show its outcome, do nothing twice."""
        self.refresh()
        if done.place is not None:
            self.frame = int(done.place)
        if done.action == "label":
            text = f"frame {done.frame} → zone {done.zone} ✓ saved (before the connection was lost)"
        elif done.action == "undo" and done.frame is not None:
            now = f"zone {done.zone}" if done.zone is not None else "no label"
            text = f"undone: frame {done.frame} has {now} again ✓ saved (before the connection was lost)"
        elif done.action == "undo":
            text = "nothing to undo"
        else:
            return f"frame {self.frame}"
        self._done(text)
        return text

    # ---- messages ----
    def _done(self, text: str, labels: dict | None = None) -> None:
        with param.edit_constant(self):
            if labels is not None:
                self.labels = labels
            self.param.update(message=text, error="")
        self._schedule()

    def _fail(self, text: str):
        with param.edit_constant(self):
            self.param.update(error=text)
        self._schedule()
        return None

    def _schedule(self) -> None:
        """Draw after the key's acknowledgement went out (and once for a burst of keys): in a served page
        on the next tick, so the tiles travel in a message of their own; elsewhere now."""
        if not hasattr(self, "_layout"):
            return
        doc = pn.state.curdoc
        if doc is None or doc.session_context is None:
            self._draw()
        elif not self._pending:
            self._pending = True
            doc.add_next_tick_callback(self._draw)

    def _zone_names(self) -> list[str]:
        return [z.name for z in self.zones]

    # ---- drawing ----
    @param.depends("zones", watch=True)
    def _on_zones(self) -> None:
        self._tiles.forget(self.zones)
        self._schedule()

    @param.depends("frame", "tile_width", "n_cols", watch=True)
    def _on_frame(self) -> None:
        self._schedule()

    def _draw(self) -> None:
        self._pending = False
        frame, width = self.frame, self.tile_width
        tiles = self._tiles.future(frame, width)
        doc = pn.state.curdoc
        served = doc is not None and doc.session_context is not None
        if served and not tiles.done():  # drawn by the worker: keys keep being answered meanwhile
            self._show_status()
            if not self._waiting:
                self._waiting = True
                tiles.add_done_callback(lambda _: self._redraw_later(doc))
            return
        label = self.labels.get(frame)
        chosen = next((z for z in self.zones if z.name == label), None)
        out = []
        for cam, src in zip(self.session.cameras, tiles.result()):
            in_views = chosen is not None and cam in chosen.cameras
            out.append(dict(src=src, label=f"{cam}" + (f" · zone {label} view" if in_views else ""),
                            status="kept" if in_views else "", selected=False, key=[frame, cam],
                            title=f"{cam} at frame {frame}"))
        self._grid.param.update(tiles=out, n_cols=min(self.n_cols, max(1, len(out))), tile_width=width)
        self._show_status()
        i = self._index.get(frame)
        if served and i is not None and i + 1 < len(self._frames):
            # the frame a label or an arrow moves on to, drawn while the annotator looks at this one (one
            # frame only: a worker still drawing when the next key comes slows its answer down)
            self._tiles.future(self._frames[i + 1], width)

    def close(self) -> None:
        """Stop drawing tiles ahead (the page closed)."""
        self._tiles.close()

    def _redraw_later(self, doc) -> None:
        def redraw() -> None:
            self._waiting = False
            self._draw()
        try:
            doc.add_next_tick_callback(redraw)
        except Exception:  # the page closed meanwhile: nothing to draw on
            self._tiles.close()

    def _show_status(self) -> None:
        frame, esc = self.frame, html.escape
        position = self._index.get(frame, -1) + 1
        label = self.labels.get(frame)
        names = self._zone_names()
        if label is None:
            mine = "<span style='color:#777'>not labelled by you</span>"
        else:
            idx = names.index(label) if label in names else 0
            key = key_for_zone(label, names)
            mine = (f"your label: <b style='color:{zone_hex(idx)}'>zone {esc(label)}</b>"
                    + (f" (key {key})" if key else "") + " <span class='ck-saved' style='color:#1a7f37'>✓ saved</span>")
        others = sorted(self._holders.get(frame, set()) - {self.annotator})
        held = (f" · <span class='ck-held' style='color:#b35900'>⚠ {esc(', '.join(others))} "
                f"{'is' if len(others) == 1 else 'are'} also on this frame</span>") if others else ""
        user = self.session.user(frame)
        parts = [f"<b>frame {frame}</b> ({position} of {len(self._frames)}) · recorded: {esc(user)} · {mine}{held}",
                 f"<span style='color:#555'>you: {len(self.labels)} labelled · anyone: {len(self._labelled)} of "
                 f"{len(self._frames)} frames</span>"]
        if self.error:
            parts.append(f"<span class='ck-error' style='color:#c62828'><b>{esc(self.error)}</b></span>")
        elif self.message:
            parts.append(f"<span class='ck-message'>{esc(self.message)}</span>")
        self._status.object = ("<div class='ck-status-text' style='font-size:14px;line-height:1.6'>"
                               + "<br>".join(parts) + "</div>")
        chips = []
        for i, z in enumerate(self.zones[:9]):
            on = "outline:3px solid #222;" if z.name == label else ""
            chips.append(f"<span class='ck-zone-chip' style='display:inline-block;margin:2px 4px;padding:3px 10px;"
                         f"border-radius:12px;color:white;background:{zone_hex(i)};{on}'>"
                         f"<b>{i + 1}</b>" + ("" if z.name == str(i + 1) else f" · {esc(z.name)}") + "</span>")
        if not chips:
            chips.append("<span style='color:#c62828'>No zones yet: add them on the Zones tab.</span>")
        self._legend.object = "<div>" + "".join(chips) + "</div>"
