"""The views of one frame for the view-selection inspector: JPEG tiles with a coloured frame and a
caption under a status line; a click picks a camera. One message per frame step carries every tile."""

from __future__ import annotations

import param
from panel.custom import JSComponent


class InspectorTiles(JSComponent):
    """Tiles in ``n_cols`` columns; ``on_pick(camera)`` is called when one is clicked."""

    tiles = param.List(default=[], doc="Dicts with src (data URL), camera, label (caption), color (frame "
                       "colour), state (a CSS class suffix) and title (tooltip).")
    n_cols = param.Integer(default=3, bounds=(1, None), doc="Columns of the grid.")
    tile_width = param.Integer(default=300, doc="Width of one tile, px.")
    camera = param.String(default="", doc="The highlighted camera (outlined).")
    status = param.String(default="", doc="A line of HTML above the tiles (built by cellkit, names escaped).")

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
      function draw() {  // the figures are kept from step to step; only their contents change
        const w = model.tile_width;
        status.innerHTML = model.status;
        root.style.cssText = `display:grid;grid-template-columns:repeat(${model.n_cols}, ${w}px);gap:6px`;
        if (figs.length !== model.tiles.length) {
          figs = model.tiles.map(build);
          root.replaceChildren(...figs);
        }
        model.tiles.forEach((t, i) => {
          const fig = figs[i], img = fig.firstChild, cap = fig.lastChild;
          const picked = t.camera === model.camera;
          fig.className = 'ck-view ck-view-' + t.state + (picked ? ' ck-view-picked' : '');
          fig.dataset.camera = t.camera;
          fig.title = t.title || t.label;
          fig.style.cssText = 'margin:0;cursor:pointer;border:4px solid ' + t.color +
            ';outline:' + (picked ? '3px solid #e0562a' : 'none') + ';outline-offset:1px';
          if (img.src !== t.src) img.src = t.src;
          img.width = w - 8; img.alt = t.camera;
          cap.textContent = t.label;
          cap.style.background = t.color + '22';
        });
      }
      let pending = false;  // several properties change in one step: draw once
      const schedule = () => { if (!pending) { pending = true; queueMicrotask(() => { pending = false; draw(); }); } };
      model.on(['tiles', 'n_cols', 'tile_width', 'camera', 'status'], schedule);
      draw();
      el.append(status, root);
    }
    """

    def __init__(self, on_pick=None, **params):
        super().__init__(**params)
        self._on_pick = on_pick

    def _handle_msg(self, msg) -> None:
        if self._on_pick is not None and isinstance(msg, dict) and msg.get("camera"):
            self._on_pick(str(msg["camera"]))
