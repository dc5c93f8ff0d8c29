"""A grid of JPEG tiles drawn in the browser, reporting clicks and key presses back to Python.

One message per update carries every tile (data URLs), so a frame step costs one round trip.
"""

from __future__ import annotations

import param
from panel.custom import JSComponent


class TileGrid(JSComponent):
    """Tiles in ``n_cols`` columns; ``on_event`` receives {'kind': 'click'|'key', ...} dicts."""

    tiles = param.List(default=[], doc="Dicts with src (data URL), label, status ('', 'rejected', "
                       "'flagged', 'kept', 'none'), selected (bool), key ([set_index, camera]), "
                       "title (tooltip).")
    n_cols = param.Integer(default=1, bounds=(1, None), doc="Columns of the grid.")
    tile_width = param.Integer(default=240, doc="Width of one tile, px.")
    header = param.List(default=[], doc="Column titles.")

    _esm = """
    const COLORS = {rejected: '#e62828', flagged: '#fa9a00', kept: '#28c83c', none: '#777', '': '#444'};
    export function render({ model, el }) {
      const root = document.createElement('div');
      root.className = 'ck-grid';
      root.tabIndex = 0;
      root.style.outline = 'none';
      function draw() {
        const cols = model.n_cols, w = model.tile_width;
        root.style.display = 'grid';
        root.style.gridTemplateColumns = `repeat(${cols}, ${w}px)`;
        root.style.gap = '6px';
        const nodes = [];
        for (const h of model.header) {
          const d = document.createElement('div');
          d.className = 'ck-head'; d.textContent = h;
          d.style.cssText = 'font-weight:600;text-align:center;font-size:13px';
          nodes.push(d);
        }
        model.tiles.forEach((t, i) => {
          const fig = document.createElement('figure');
          fig.className = 'ck-tile' + (t.selected ? ' ck-selected' : '') + (t.status ? ' ck-' + t.status : '');
          fig.dataset.index = i;
          fig.title = t.title || t.label;
          fig.style.cssText = 'margin:0;cursor:pointer;border:3px solid ' + (COLORS[t.status] || '#444') +
            ';box-shadow:' + (t.selected ? '0 0 0 3px #2878fa' : 'none');
          const img = document.createElement('img');
          img.src = t.src; img.width = w - 6; img.alt = t.label; img.style.display = 'block';
          const cap = document.createElement('figcaption');
          cap.textContent = t.label;
          cap.style.cssText = 'font-size:11px;padding:2px;white-space:nowrap;overflow:hidden';
          fig.append(img, cap);
          fig.onclick = () => { root.focus(); model.send_msg({kind: 'click', key: t.key}); };
          nodes.push(fig);
        });
        root.replaceChildren(...nodes);
      }
      root.addEventListener('keydown', (e) => {
        if (e.target !== root) return;
        model.send_msg({kind: 'key', key: e.key, shift: e.shiftKey});
        if (e.key.startsWith('Arrow') || e.key === ' ') e.preventDefault();
      });
      model.on(['tiles', 'n_cols', 'tile_width', 'header'], draw);
      draw();
      el.appendChild(root);
    }
    """

    def __init__(self, on_event=None, **params):
        super().__init__(**params)
        self._on_event = on_event

    def _handle_msg(self, msg) -> None:
        if self._on_event is not None:
            self._on_event(msg)
