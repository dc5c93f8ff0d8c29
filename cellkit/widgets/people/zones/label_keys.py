"""LabelKeys: the labeler's page-wide keys, which no lost connection drops.

A `KeyListener` whose presses stay in the page until the server acknowledges them: every press is kept in
the tab's ``sessionStorage`` (per address and annotator) from the keydown on, and goes away only with its
acknowledgement, which the server sends after the work is committed. When the websocket is lost (Bokeh's
``connection_lost`` document event: at once when the server dies) the page says so within a second: it is
veiled under a red banner (``.ck-offline``) and the badge turns red; keys pressed meanwhile are kept and
listed as waiting, never as saved. The page asks the server every second or so whether it answers again
(a HEAD of BokehJS's static file); when it does, the page reloads itself (a Bokeh page cannot take up a new
server session in place) at the annotator's next pause of 0.7 s (a key pressed in the tenth of a second the
browser swaps the pages in would reach neither), and the new page sends every press kept, oldest first,
marked as sent again. Each
press carries an id of the page's making, which the server records with what the press committed
(`cellkit.io.people.label_store.LabelStore.committed`), so a press that had been committed before the
connection went, but never acknowledged, is not done twice. Keys pressed while the reloaded page loads are
caught by a script at the top of its head (`early_keys_template`) and sent after those. After three reloads in a row that did not hold
a connection for ten seconds the page stops reloading by itself and leaves it to the banner's Reconnect
button.

For tests the badge says ``data-online`` (``true``/``false``) and ``data-pending`` (presses not
acknowledged, waiting or in flight); ``window.cellkitKeyAcks`` lists ``{seq, status, ms, press}``.
"""

from __future__ import annotations

import json

import panel as pn
import param

from cellkit.widgets.keyboard import KEY_HELPERS_JS, KeyListener

MAX_PRESS = 80
RELOADING = "cellkit-zones-reloading"  # sessionStorage: set by the page that reloads itself to reconnect

# Loaded in the page's head (before BokehJS draws anything): after a reload to reconnect, keys pressed while
# the new page loads are caught here, and `LabelKeys` takes them over as soon as it is drawn.
_EARLY = """(function () {
  var wanted = %s, reloading = false;
  try { reloading = window.sessionStorage.getItem('%s') === location.pathname; } catch (e) {}
  if (!reloading || window.cellkitEarlyKeys) return;
  var early = window.cellkitEarlyKeys = [];
  window.cellkitEarlyKeyListener = function (e) {
    var t = (e.composedPath && e.composedPath()[0]) || e.target;
    if (t && t.tagName && (t.isContentEditable || ['INPUT', 'TEXTAREA', 'SELECT'].indexOf(t.tagName) >= 0)) return;
    if (wanted.length && wanted.indexOf(e.key) < 0) return;
    e.preventDefault();
    var mods = [];
    if (e.shiftKey) mods.push('shift');
    if (e.ctrlKey) mods.push('ctrl');
    if (e.altKey) mods.push('alt');
    if (e.metaKey) mods.push('meta');
    early.push({key: e.key, mods: mods});
  };
  document.addEventListener('keydown', window.cellkitEarlyKeyListener);
})();"""


def early_keys_template(keys: list[str]) -> str:
    """A page template (for ``Document.template``; Panel extends its own base with it) whose head starts with
    the script that catches ``keys`` while a page reloaded to reconnect is loading, before BokehJS loads."""
    code = _EARLY % (json.dumps(list(keys)), RELOADING)
    return ("{% block preamble %}{{ super() }}{% raw %}<script>" + code + "</script>{% endraw %}{% endblock %}")


class LabelKeys(KeyListener):
    """Page-wide key presses for the labeler, kept in the page until acknowledged and sent again after a
    lost connection (see the module docstring)."""

    owner = param.String(default="", doc="Whose presses these are: presses kept in the page are sent again only "
                         "by a page of the same annotator at the same address.")
    frame = param.Integer(default=0, doc="The frame the next key acts on (named beside the keys waiting offline).")
    press = param.String(default="", doc="The page's id of the last press (the same id when it is sent again).")
    replayed = param.Boolean(default=False, doc="Whether the last press was sent again after the connection "
                             "came back (it may have been committed before).")

    _rename = {**KeyListener._rename, "press": None, "replayed": None}

    _esm = """
    const RELOADING = '__RELOADING__';
    const STYLE = 'font:13px sans-serif;padding:2px 8px;border-radius:10px;display:inline-block;box-sizing:border-box;' +
      'max-width:100%;white-space:nowrap;overflow:hidden;text-overflow:ellipsis;vertical-align:top';
    export function render({ model, el, view }) {
      const badge = document.createElement('span');
      badge.className = 'ck-keys';
      // Offline: the page is veiled (what it shows may be out of date) under a red banner.
      const veil = document.createElement('div');
      veil.className = 'ck-offline';
      veil.style.cssText = 'position:fixed;inset:0;z-index:10000;display:none;pointer-events:none;' +
        'background:rgba(255,255,255,.55)';
      const banner = document.createElement('div');
      banner.setAttribute('role', 'alert');
      banner.style.cssText = 'padding:10px 16px;pointer-events:auto;font:15px sans-serif;background:#b3261e;' +
        'color:white;box-shadow:0 2px 6px rgba(0,0,0,.35)';
      const note = document.createElement('span');
      note.className = 'ck-offline-text';
      const again = document.createElement('button');
      again.className = 'ck-reconnect';
      again.textContent = 'Reconnect';
      again.style.cssText = 'margin-left:12px;font:inherit;padding:2px 10px';
      again.addEventListener('click', () => location.reload());
      banner.append(note, again);
      veil.appendChild(banner);
      document.body.appendChild(veil);

      const ns = 'cellkit-zones:' + location.pathname + ':' + (model.owner || '') + ':';
      function load(name, fallback) {
        try { const v = window.sessionStorage.getItem(ns + name); return v === null ? fallback : JSON.parse(v); }
        catch (e) { return fallback; }
      }
      function save(name, value) {
        try { window.sessionStorage.setItem(ns + name, JSON.stringify(value)); } catch (e) { /* kept in memory */ }
      }
      const page = Math.random().toString(36).slice(2, 10) + Date.now().toString(36);
      let pending = load('pending', []);  // presses not acknowledged, oldest first: {id, key, mods, frame}
      let seq = 0, count = 0, acked = 0, online = true, tries = 0, timer = null, replaying = false;
      let lastKey = -1e9, serverBack = false;
      const PAUSE_MS = 700;
      const sent = new Map();  // seq -> {t0, id}

      function keyName(k) { return k === ' ' ? 'Space' : k; }
      function waitingText() {
        const shown = pending.slice(0, 6).map((p, i) => keyName(p.key) +
          (i === 0 && p.frame !== null && p.frame !== undefined ? ` (frame ${p.frame})` : ''));
        return shown.join(', ') + (pending.length > 6 ? ', …' : '');
      }
      function show() {
        const n = pending.length, keys = `${n} key${n === 1 ? '' : 's'}`;
        let text;
        if (!online) text = `⚠ offline · ${keys} waiting, not saved`;
        else if (replaying && n) text = `… sending ${keys} kept while offline`;
        else text = (seq > acked ? '… ' : '') + (model.status || 'keys ready');
        badge.textContent = text;
        badge.title = online ? (model.status || '') : text;
        badge.dataset.pending = String(n);
        badge.dataset.online = String(online);
        badge.style.cssText = STYLE + (online ? ';background:#eef2f7;color:#234' : ';background:#fde7e7;color:#b3261e;font-weight:bold');
        veil.style.display = online ? 'none' : 'block';
        if (!online) {
          note.textContent = '⚠ Lost the connection to the server: nothing is saved until it is back. ' +
            (n ? `${keys} kept in this page, not saved yet: ${waitingText()}; they are sent when it is back. `
               : 'Keys you press are kept in this page and sent when it is back. ') +
            (serverBack ? 'The server is back: the page reconnects as soon as you pause.'
                        : tries ? `Reconnecting… (try ${tries})` : 'Reconnecting…');
        }
      }
      __KEY_HELPERS__
      const gone = new Set();  // ids this page sent (in press order: a new key never overtakes a kept one)
      const fresh = new Set();  // ids of presses made in this page (the others may have been committed before)
      function flush() {
        for (const p of pending) {
          if (gone.has(p.id)) continue;
          gone.add(p.id);
          seq += 1;
          sent.set(seq, {t0: performance.now(), id: p.id});
          model.send_msg({key: p.key, seq: seq, modifiers: p.mods, press: p.id, replay: !fresh.has(p.id)});
        }
      }
      function onKey(e) {
        if (!captured(e)) return;
        lastKey = performance.now();
        const mods = modifiers(e);
        count += 1;
        const p = {id: `${page}-${count}`, key: e.key, mods: mods, frame: pending.length ? null : model.frame};
        fresh.add(p.id);
        pending = pending.concat([p]);
        save('pending', pending);
        if (online) flush();
        show();
      }
      document.addEventListener('keydown', onKey);
      // The acknowledgement is a property change: it leaves the server with the callback's other
      // changes, as soon as the callback is done (an event message would wait for the next tick).
      model.on('acked', () => {
        const n = model.acked;
        acked = Math.max(acked, n);
        const s = sent.get(n);
        if (s !== undefined) {
          sent.delete(n);
          pending = pending.filter((p) => p.id !== s.id);
          save('pending', pending);
          if (!pending.length) replaying = false;
          logAck(n, s.t0, {press: s.id});
        }
        show();
      });
      model.on('status', show);

      function offline() {
        if (!online) return;
        online = false;
        sent.clear();  // what was in flight stays pending: sent again (marked so) by the reloaded page
        gone.clear();
        replaying = false;
        show();
        probe_later(300);
      }
      function probeUrl() {  // a static file of the server (a HEAD of the page itself would be refused)
        const script = document.querySelector('script[src*="static/js/bokeh"]');
        return script ? script.src : location.href;
      }
      function probe_later(ms) { clearTimeout(timer); timer = setTimeout(probe, ms); }
      async function probe() {
        tries += 1;
        show();
        try {
          const r = await fetch(probeUrl(), {method: 'HEAD', cache: 'no-store', credentials: 'same-origin'});
          if (r.status < 500) return when_paused(performance.now());
        } catch (e) { /* not answering yet */ }
        probe_later(Math.min(3000, 500 + 250 * tries));
      }
      // A key pressed in the tenth of a second the browser swaps the pages in reaches neither: reload when
      // the annotator pauses (or after a minute of keys without a pause).
      function when_paused(back) {
        serverBack = true;
        show();
        const now = performance.now();
        if (now - lastKey >= PAUSE_MS || now - back >= 60000) return reload();
        timer = setTimeout(() => when_paused(back), 100);
      }
      function reload() {
        const n = load('reloads', 0);
        if (n >= 3) {  // reloads that do not hold a connection: leave it to the Reconnect button
          note.textContent = `⚠ The server answers but the page does not stay connected (${n} tries). ` +
            (pending.length ? `${pending.length} key(s) kept in this page, not saved yet. ` : '') + 'Try again:';
          return;
        }
        save('reloads', n + 1);
        try { window.sessionStorage.setItem(RELOADING, location.pathname); } catch (e) { /* no early keys */ }
        note.textContent = '⟳ Reconnecting now: the page reloads (the keys kept are sent by the new page); ' +
          'wait for it before pressing on.';
        location.reload();
      }
      const hooks = window.cellkitLabelKeys = window.cellkitLabelKeys || {docs: new WeakSet(), current: null};
      hooks.current = {offline: offline};
      const doc = view && view.model ? view.model.document : null;
      if (doc && !hooks.docs.has(doc)) {
        hooks.docs.add(doc);
        doc.on_event('connection_lost', () => hooks.current && hooks.current.offline());
      }
      const steady = setTimeout(() => save('reloads', 0), 10000);

      const onLeave = () => { if (online) model.send_msg({leaving: true}); };
      window.addEventListener('pagehide', onLeave);
      model.on('remove', () => {
        document.removeEventListener('keydown', onKey);
        window.removeEventListener('pagehide', onLeave);
        clearTimeout(timer);
        clearTimeout(steady);
        veil.remove();
      });
      show();
      el.appendChild(badge);
      // Bokeh marks the models a server patch brings as new until the browser sends a patch of its own, and
      // serialises a new model in full inside an event: the first key would reach the server as a full copy
      // of this component, which the server refuses with a "reference already known" warning. A property
      // change (always sent as a reference) right away ends that state before any key.
      model.rendered = model.rendered + 1;
      // Presses a page before this one kept are sent again, oldest first; then the keys pressed while this
      // page was loading after a reload (caught by the early script in the head).
      if (window.cellkitEarlyKeyListener) document.removeEventListener('keydown', window.cellkitEarlyKeyListener);
      try { window.sessionStorage.removeItem(RELOADING); } catch (e) { /* nothing to clear */ }
      for (const k of (window.cellkitEarlyKeys || []).splice(0)) {
        count += 1;
        fresh.add(`${page}-${count}`);
        pending = pending.concat([{id: `${page}-${count}`, key: k.key, mods: k.mods, frame: null}]);
      }
      save('pending', pending);
      replaying = pending.length > 0;
      if (pending.length) setTimeout(() => { if (online) flush(); show(); }, 0);
    }
    """.replace("__RELOADING__", RELOADING).replace("      __KEY_HELPERS__\n", KEY_HELPERS_JS.lstrip("\n"))

    def _handle_msg(self, msg) -> None:
        if isinstance(msg, dict) and msg.get("leaving") is True:
            self.param.trigger("leaving")
            return
        if not isinstance(msg, dict) or not isinstance(msg.get("key"), str):
            return
        mods = [m for m in msg.get("modifiers") or [] if m in ("shift", "ctrl", "alt", "meta")]
        press = msg.get("press") if isinstance(msg.get("press"), str) else ""
        with pn.io.hold():  # what the watchers change and the acknowledgement leave in one message
            self.param.update(key=msg["key"][:32], modifiers=mods, seq=int(msg.get("seq") or 0),
                              press=press[:MAX_PRESS], replayed=bool(press) and msg.get("replay") is True)
            self.presses += 1
