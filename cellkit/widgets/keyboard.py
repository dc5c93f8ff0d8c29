"""KeyListener: keys pressed anywhere on the page, sent to Python one press at a time and acknowledged.

Panel has no page-wide hotkeys (holoviz/panel#3193). This component listens on ``document`` for
``keydown`` (Panel renders into shadow roots, so the focus may sit anywhere), skips presses made while
typing in an input, a text area, a select or an editable element, and sends each captured press as one
message. The page answers with `KeyListener.acknowledge` once the work the key asked for is done (a label
committed); the badge shows "…" until then, and the browser keeps each press' round trip in
``window.cellkitKeyLatencies`` (ms) and each acknowledgement in ``window.cellkitKeyAcks``
(``{seq, status, ms}``) for tests and benchmarks. A press number the browser reuses after a reload
(it counts from 1 again) is acknowledged just the same.

The badge has a fixed size (``width`` x ``height``, text cut with an ellipsis, the whole text as its
tooltip): a badge that grew with its text would make the browser lay out the whole page again on every
press (Bokeh's layout follows a ResizeObserver), ~100 ms on a page with plots.

Usage::

    keys = KeyListener(keys=["1", "2", "ArrowLeft"])
    keys.param.watch(lambda e: ..., "presses")   # keys.key, keys.modifiers, keys.seq describe the press
    keys.acknowledge(keys.seq, "saved")
"""

from __future__ import annotations

import panel as pn
import param
from panel.custom import JSComponent


# The page-wide key scripts' shared part (`KeyListener`, `cellkit.widgets.people.zones.label_keys.LabelKeys`):
# a press made while typing in a field is not the page's, and the modifiers held travel by name.
KEY_HELPERS_JS = """
      function typing(e) {
        const t = (e.composedPath && e.composedPath()[0]) || e.target;
        if (!t || !t.tagName) return false;
        return t.isContentEditable || ['INPUT', 'TEXTAREA', 'SELECT'].includes(t.tagName);
      }
      function modifiers(e) {
        return [['shiftKey', 'shift'], ['ctrlKey', 'ctrl'], ['altKey', 'alt'], ['metaKey', 'meta']]
          .filter(([flag]) => e[flag]).map(([, name]) => name);
      }
      window.cellkitKeyLatencies = window.cellkitKeyLatencies || [];
      window.cellkitKeyAcks = window.cellkitKeyAcks || [];
      // An acknowledged press, for tests and benchmarks: its round trip (ms) and the status it brought.
      function logAck(n, t0, extra) {
        const ms = performance.now() - t0;
        window.cellkitKeyLatencies.push(ms);
        window.cellkitKeyAcks.push({seq: n, status: model.status || '', ms: ms, ...extra});
      }
      // A key this component takes (not typed into a field, one of model.keys when any): its default is prevented.
      function captured(e) {
        if (typing(e)) return false;
        const keys = model.keys;
        if (keys.length && !keys.includes(e.key)) return false;
        e.preventDefault();
        return true;
      }
"""


class KeyListener(JSComponent):
    """Page-wide key presses as parameters; `presses` counts them, so the same key twice fires twice."""

    keys = param.List(default=[], item_type=str, doc="KeyboardEvent.key values to capture ('1', 'ArrowLeft', "
                      "' ', 'z' ...); the browser's default action of a captured key is prevented. Empty: every key.")
    key = param.String(default="", doc="The last key pressed (KeyboardEvent.key).")
    modifiers = param.List(default=[], item_type=str, doc="Modifiers held with the last key: "
                           "'shift', 'ctrl', 'alt', 'meta'.")
    seq = param.Integer(default=0, doc="Number of the last press (the browser counts from 1 per page).")
    presses = param.Integer(default=0, doc="Presses received; watch it to act on every press.")
    status = param.String(default="", doc="Text of the badge (what the last acknowledged press did).")
    acked = param.Integer(default=0, doc="Number of the last press the page acknowledged (set by `acknowledge`).")
    rendered = param.Integer(default=0, doc="Times the browser drew the component (it counts up on each render).")
    leaving = param.Event(doc="Fires when the browser closes or reloads the page (pagehide); the websocket may "
                          "not carry it every time, so keep a slower fallback (the session's end).")

    # What the last press was stays on the server (never sent back to the browser, which knows), so a
    # press costs one message back: the acknowledgement, with the changes of the work it asked for.
    _rename = {"key": None, "modifiers": None, "seq": None, "presses": None}

    _esm = """
    export function render({ model, el }) {
      const badge = document.createElement('span');
      badge.className = 'ck-keys';
      badge.style.cssText = 'font:13px sans-serif;padding:2px 8px;border-radius:10px;background:#eef2f7;color:#234;' +
        'display:inline-block;box-sizing:border-box;max-width:100%;white-space:nowrap;overflow:hidden;' +
        'text-overflow:ellipsis;vertical-align:top';
      let seq = 0, acked = 0;
      const sent = new Map();
      function show() {
        badge.textContent = (seq > acked ? '… ' : '') + (model.status || 'keys ready');
        badge.title = model.status || '';
        badge.dataset.pending = String(seq - acked);
      }
      __KEY_HELPERS__
      function onKey(e) {
        if (!captured(e)) return;
        seq += 1;
        sent.set(seq, performance.now());
        const mods = modifiers(e);
        model.send_msg({key: e.key, seq: seq, modifiers: mods});
        show();
      }
      document.addEventListener('keydown', onKey);
      // The acknowledgement is a property change: it leaves the server with the callback's other
      // changes, as soon as the callback is done (an event message would wait for the next tick).
      model.on('acked', () => {
        const n = model.acked;
        acked = Math.max(acked, n);
        const t0 = sent.get(n);
        if (t0 !== undefined) {
          logAck(n, t0, {});
          sent.delete(n);
        }
        show();
      });
      model.on('status', show);
      const onLeave = () => model.send_msg({leaving: true});
      window.addEventListener('pagehide', onLeave);
      model.on('remove', () => {
        document.removeEventListener('keydown', onKey);
        window.removeEventListener('pagehide', onLeave);
      });
      show();
      el.appendChild(badge);
      // Bokeh marks the models a server patch brings as new until the browser sends a patch of its own, and
      // serialises a new model in full inside an event: the first key would reach the server as a full copy
      // of this component, which the server refuses with a "reference already known" warning. A property
      // change (always sent as a reference) right away ends that state before any key.
      model.rendered = model.rendered + 1;
    }
    """.replace("      __KEY_HELPERS__\n", KEY_HELPERS_JS.lstrip("\n"))

    def __init__(self, **params):
        params.setdefault("width", 320)  # fixed: see the module docstring
        params.setdefault("height", 26)
        super().__init__(**params)

    def _handle_msg(self, msg) -> None:
        if isinstance(msg, dict) and msg.get("leaving") is True:
            self.param.trigger("leaving")
            return
        if not isinstance(msg, dict) or not isinstance(msg.get("key"), str):
            return
        mods = [m for m in msg.get("modifiers") or [] if m in ("shift", "ctrl", "alt", "meta")]
        with pn.io.hold():  # what the watchers change and the acknowledgement leave in one message
            self.param.update(key=msg["key"][:32], modifiers=mods, seq=int(msg.get("seq") or 0))
            self.presses += 1

    def acknowledge(self, seq: int, status: str | None = None) -> None:
        """Tell the page press ``seq`` is done (call it after the work is committed), with a new badge text."""
        self.param.update(status=self.status if status is None else status, acked=int(seq))
