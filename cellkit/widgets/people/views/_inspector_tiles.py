"""The views of one frame for the view-selection inspector: JPEG tiles with a coloured frame and a
caption under a status line; a click picks a camera. One message per frame step carries every tile.

With pictures at URLs (`cellkit.widgets.people.views.tile_route`) the browser also loads and decodes the
pictures of ``ahead`` (the frames one may step to next) and keeps them, so a step shows pictures it has.
The grid says how far that is, for tests and benchmarks to wait on: ``data-ahead-wanted`` (pictures of the
frame shown's ``ahead``), ``data-ahead-asked`` (of them, asked for) and ``data-ahead-ready`` (decoded).
"""

from __future__ import annotations

import json

import param
from panel.custom import JSComponent

from cellkit.widgets._state_json import state_json


class InspectorTiles(JSComponent):
    """Tiles in ``n_cols`` columns; ``on_pick(camera)`` is called when one is clicked."""

    frame = param.String(default='{"tiles": [], "status": "", "ahead": []}', doc="JSON of what is shown (set "
                         "with `show`, one value for Panel and Bokeh to send per step): tiles, dicts with src (URL), "
                         "camera, label (caption), color (frame colour), state (a CSS class suffix) and title "
                         "(tooltip); status, a line of HTML above the tiles (built by cellkit, names escaped); "
                         "ahead, picture URLs the browser loads and decodes before they are shown (data URLs are "
                         "left alone: they are already here).")
    camera = param.String(default="", doc="The highlighted camera (outlined). Apart from ``frame``: picking a "
                          "camera does not send the pictures again.")
    n_cols = param.Integer(default=3, bounds=(1, None), doc="Columns of the grid.")
    tile_width = param.Integer(default=300, doc="Width of one tile, px.")

    def show(self, tiles: list[dict], status: str, ahead: list[str]) -> None:
        """Show one frame (see ``frame``)."""
        self.frame = state_json(dict(tiles=tiles, status=status, ahead=ahead))

    @property
    def status(self) -> str:
        """The status line shown (HTML, from ``frame``)."""
        return json.loads(self.frame)["status"]

    _esm = """
    export function render({ model, el }) {
      const status = document.createElement('div');
      status.className = 'ck-views-status';
      status.style.cssText = 'font-family:sans-serif;font-size:14px;margin:2px 0 6px 0;min-height:1.3em';
      const root = document.createElement('div');
      root.className = 'ck-views';
      let figs = [];
      function build(t) {
        const fig = document.createElement('figure');
        const img = document.createElement('img');
        img.style.display = 'block';
        const cap = document.createElement('figcaption');
        cap.style.cssText = 'font-size:12px;padding:2px 4px;white-space:nowrap;overflow:hidden;font-family:sans-serif';
        fig.append(img, cap);
        fig.onclick = () => model.send_msg({camera: fig.dataset.camera});
        return fig;
      }
      let shown = {tiles: [], status: '', ahead: []};
      function draw() {  // the figures are kept from step to step; only their contents change
        shown = JSON.parse(model.frame);
        const w = model.tile_width, tiles = shown.tiles;
        if (status.dataset.html !== shown.status) { status.innerHTML = shown.status; status.dataset.html = shown.status; }
        root.style.cssText = `display:grid;grid-template-columns:repeat(${model.n_cols}, ${w}px);gap:6px`;
        if (figs.length !== tiles.length) {
          figs = tiles.map(build);
          root.replaceChildren(...figs);
        }
        tiles.forEach((t, i) => {
          const fig = figs[i], img = fig.firstChild, cap = fig.lastChild;
          const picked = t.camera === model.camera;
          fig.className = 'ck-view ck-view-' + t.state + (picked ? ' ck-view-picked' : '');
          fig.dataset.camera = t.camera;
          fig.title = t.title || t.label;
          fig.style.cssText = 'margin:0;cursor:pointer;border:4px solid ' + t.color +
            ';outline:' + (picked ? '3px solid #e0562a' : 'none') + ';outline-offset:1px';
          if (img.getAttribute('src') !== t.src) img.src = t.src;  // (.src is absolute)
          img.width = w - 8; img.alt = t.camera;
          cap.textContent = t.label;
          cap.style.background = t.color + '22';
        });
      }
      const held = new Map();  // URL -> decoded Image, oldest first: the browser's memory cache keeps them
      const ready = new Set();  // the URLs of held whose picture is decoded
      function count() {  // how far the frame shown's ahead is (application state to wait on, not time)
        const urls = shown.ahead.filter((u) => !u.startsWith('data:'));
        root.dataset.aheadWanted = urls.length;
        root.dataset.aheadAsked = urls.filter((u) => held.has(u)).length;
        root.dataset.aheadReady = urls.filter((u) => ready.has(u)).length;
      }
      function fetchAhead() {
        for (const url of shown.ahead) {
          if (held.has(url) || url.startsWith('data:')) continue;
          const im = new Image();
          im.src = url;
          // a failed or cancelled one is forgotten, so the next fetchAhead asks again
          im.decode().then(() => { if (held.get(url) === im) ready.add(url); },
                           () => { if (held.get(url) === im) held.delete(url); }).finally(count);
          held.set(url, im);
        }
        const keep = 8 * Math.max(1, shown.tiles.length);
        for (const [url, im] of held) {  // the oldest go; one still loading stops loading
          if (held.size <= keep) break;
          if (!im.complete) im.src = '';
          held.delete(url);
          ready.delete(url);
        }
        count();
      }
      // the next frames' pictures are asked for once this frame is painted and the page is idle
      // (and after a second in any case: an idle callback was seen never to come on a loaded machine, and
      // fetchAhead asks only for what it does not hold)
      const later = window.requestIdleCallback || ((f) => setTimeout(f, 50));
      const redraw = () => { draw(); count(); later(fetchAhead, {timeout: 300}); setTimeout(fetchAhead, 1000); };
      model.on(['frame', 'n_cols', 'tile_width'], redraw);
      model.on(['camera'], redraw);
      redraw();
      el.append(status, root);
    }
    """

    def __init__(self, on_pick=None, **params):
        super().__init__(**params)
        self._on_pick = on_pick

    def _handle_msg(self, msg) -> None:
        if self._on_pick is not None and isinstance(msg, dict) and msg.get("camera"):
            self._on_pick(str(msg["camera"]))
