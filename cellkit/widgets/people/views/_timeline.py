"""The clip at a glance for the view-selection inspector: per frame and camera whether it was selected
(and whether the labels agree), a row of the frames where selection and labels disagree, a band with the
per-frame nDCG, and the current frame; a click jumps to the frame under it.

The cells are one small PNG (a pixel per frame and row) scaled up without smoothing, the nDCG an SVG
path and the cursor a positioned line, so a frame step moves the cursor alone: no canvas is repainted
(a Bokeh plot repainted its whole canvas, axes and labels for the cursor, ~20 ms a step without a GPU,
and its server-side update cost as much again). Wheel zooms along the clip, a drag pans, the ↺ button
shows the whole clip again.
"""

from __future__ import annotations

import base64

import cv2
import numpy as np
import param
from panel.custom import JSComponent

from cellkit.widgets._images import png_data_url

# RGB of a cell: selected and labelled, selected only, labelled only, neither (labelled frame),
# selected in an unlabelled frame, nothing (unlabelled frame)
BOTH, EXTRA, MISSED, NEITHER = (40, 170, 60), (250, 150, 0), (225, 40, 40), (232, 232, 232)
CHOSEN, BLANK = (40, 120, 250), (246, 246, 246)
DISAGREE = (208, 28, 28)
ROW_PX = 16  # height of a row of cells


def cell_colors(selected: np.ndarray, labelled: np.ndarray, has_label: np.ndarray) -> np.ndarray:
    """RGB (C, F, 3) uint8 of every camera and frame (see the module's colour table)."""
    sel, lab = np.asarray(selected, bool).T, np.asarray(labelled, bool).T
    has = np.broadcast_to(np.asarray(has_label, bool), sel.shape)
    code = np.where(has, np.where(sel & lab, 0, np.where(sel, 1, np.where(lab, 2, 3))), np.where(sel, 4, 5))
    return np.array([BOTH, EXTRA, MISSED, NEITHER, CHOSEN, BLANK], np.uint8)[code]


class TimelineView(JSComponent):
    """The timeline in the browser (see the module docstring); a click sends the frame index under it."""

    rows = param.List(default=[], doc="Row names, top to bottom (the rows of ``grid``).")
    n_frames = param.Integer(default=1, bounds=(1, None), doc="Frames of the clip (the columns of ``grid``).")
    grid = param.String(default="", doc="PNG data URL, one pixel per frame and row.")
    ndcg = param.List(default=[], doc="nDCG per frame (0-1, None: none); empty: no nDCG band.")
    cursor = param.Integer(default=0, doc="Frame index marked by the cursor.")
    title = param.String(default="", doc="The line above the timeline (text).")
    plot_width = param.Integer(default=1200, doc="Width of the whole timeline, px.")

    _esm = f"""
    const ROW = {ROW_PX}, BAND = 34, LEFT = 48;
    export function render({{ model, el }}) {{
      const div = (css, cls) => {{ const d = document.createElement('div'); d.style.cssText = css || '';
                                   if (cls) d.className = cls; return d; }};
      const title = div('font:bold 11px sans-serif;margin:0 0 3px ' + LEFT + 'px;white-space:nowrap', 'ck-timeline-title');
      const labels = div('position:absolute;left:0;top:0;width:' + (LEFT - 6) + 'px;text-align:right;font:11px sans-serif');
      const frame = div('position:absolute;top:0;overflow:hidden;border:1px solid #999;box-sizing:content-box;cursor:crosshair',
                        'ck-timeline-frame');
      const img = document.createElement('img');
      img.style.cssText = 'position:absolute;top:0;image-rendering:pixelated;pointer-events:none';
      img.draggable = false;
      const NS = 'http://www.w3.org/2000/svg';
      const svg = document.createElementNS(NS, 'svg');
      svg.setAttribute('preserveAspectRatio', 'none');
      svg.style.cssText = 'position:absolute;pointer-events:none;border-top:1px solid #ccc;border-bottom:1px solid #ccc;box-sizing:border-box';
      const path = document.createElementNS(NS, 'path');
      path.setAttribute('fill', 'none'); path.setAttribute('stroke', '#4a7bd0'); path.setAttribute('stroke-width', 1.5);
      path.setAttribute('vector-effect', 'non-scaling-stroke');
      svg.append(path);
      const cursor = div('position:absolute;top:0;bottom:0;width:2px;margin-left:-1px;background:#111;pointer-events:none',
                         'ck-timeline-cursor');
      frame.append(img, svg, cursor);
      const axis = div('position:absolute;height:16px;font:11px sans-serif;color:#444');
      const reset = document.createElement('button');
      reset.textContent = '↺'; reset.title = 'the whole clip';
      reset.style.cssText = 'position:absolute;top:0;font-size:13px;padding:0 5px;cursor:pointer';
      const body = div('position:relative');
      body.append(labels, frame, axis, reset);
      let a = -0.5, b = 0.5;  // the frames shown, data x (frame index) at the left and right edges
      const W = () => model.plot_width - LEFT - 40;
      const px = (x) => (x - a) / (b - a) * W();
      function home() {{ a = -0.5; b = model.n_frames - 0.5; }}
      function layout() {{
        const n = model.rows.length, band = model.ndcg.length ? BAND : 0, h = n * ROW + band;
        body.style.height = (h + 22) + 'px';
        frame.style.cssText += `;left:${{LEFT}}px;width:${{W()}}px;height:${{h}}px`;
        img.style.height = (n * ROW) + 'px';
        svg.style.top = (n * ROW) + 'px'; svg.style.height = band + 'px'; svg.style.display = band ? '' : 'none';
        axis.style.cssText += `;left:${{LEFT}}px;width:${{W()}}px;top:${{h + 3}}px`;
        reset.style.left = (LEFT + W() + 8) + 'px';
        const names = model.rows.map((r, i) => {{
          const d = div(`position:absolute;right:0;top:${{i * ROW}}px;height:${{ROW}}px;line-height:${{ROW}}px;white-space:nowrap`);
          d.textContent = r; return d; }});
        if (band) {{ const d = div(`position:absolute;right:0;top:${{n * ROW + band / 2 - 7}}px`); d.textContent = 'nDCG'; names.push(d); }}
        labels.replaceChildren(...names);
      }}
      function drawNdcg() {{
        let d = '', pen = 'M';
        model.ndcg.forEach((v, i) => {{
          if (v === null || v === undefined) {{ pen = 'M'; return; }}
          d += `${{pen}}${{i}} ${{(1 - v).toFixed(3)}}`; pen = 'L';
        }});
        path.setAttribute('d', d);
      }}
      function place() {{  // what the window [a, b] shows: cells, nDCG, cursor and ticks
        const w = W(), span = b - a, n = model.n_frames;
        img.style.left = px(-0.5) + 'px'; img.style.width = (n * w / span) + 'px';
        svg.style.left = px(-0.5) + 'px'; svg.style.width = (n * w / span) + 'px';
        svg.setAttribute('viewBox', `-0.5 0 ${{n}} 1`);
        cursor.style.left = px(model.cursor) + 'px';
        const raw = span / 10, mag = Math.pow(10, Math.floor(Math.log10(raw)));
        const step = Math.max(1, [1, 2, 5, 10].map((k) => k * mag).find((s) => s >= raw));
        const ticks = [];
        for (let t = Math.ceil(a / step) * step; t <= b; t += step) {{
          const d = div(`position:absolute;left:${{px(t)}}px;transform:translateX(-50%);border-left:1px solid #999;padding-top:2px`);
          d.textContent = String(t); ticks.push(d);
        }}
        const label = div('position:absolute;left:50%;top:14px;transform:translateX(-50%);font-style:italic');
        label.textContent = 'frame index';
        axis.replaceChildren(...ticks, label);
      }}
      let drag = null;
      frame.addEventListener('pointerdown', (e) => {{ drag = {{x: e.clientX, a, b, moved: false}}; frame.setPointerCapture(e.pointerId); }});
      frame.addEventListener('pointermove', (e) => {{
        if (!drag) return;
        const dx = (e.clientX - drag.x) / W() * (drag.b - drag.a);
        if (Math.abs(e.clientX - drag.x) > 3) drag.moved = true;
        if (!drag.moved) return;
        a = drag.a - dx; b = drag.b - dx; place();
      }});
      frame.addEventListener('pointerup', (e) => {{
        const click = drag && !drag.moved;
        drag = null;
        if (!click) return;
        const r = frame.getBoundingClientRect();
        model.send_msg({{x: a + (e.clientX - r.left) / W() * (b - a)}});
      }});
      frame.addEventListener('wheel', (e) => {{
        e.preventDefault();
        const r = frame.getBoundingClientRect(), x = a + (e.clientX - r.left) / W() * (b - a);
        const k = Math.exp(0.0015 * e.deltaY), n = model.n_frames;
        const span = Math.min(n, Math.max(5, (b - a) * k));
        a = Math.max(-0.5, x - (x - a) / (b - a) * span); b = Math.min(n - 0.5, a + span); a = b - span;
        place();
      }}, {{passive: false}});
      reset.addEventListener('click', () => {{ home(); place(); }});
      model.on('cursor', () => {{ cursor.style.left = px(model.cursor) + 'px'; }});
      model.on('grid', () => {{ img.src = model.grid; }});
      model.on('ndcg', drawNdcg);
      model.on('title', () => {{ title.textContent = model.title; }});
      model.on(['rows', 'n_frames', 'plot_width'], () => {{ home(); layout(); place(); }});
      title.textContent = model.title; img.src = model.grid;
      home(); layout(); drawNdcg(); place();
      el.append(title, body);
    }}
    """

    def __init__(self, on_x=None, **params):
        super().__init__(**params)
        self._on_x = on_x

    def _handle_msg(self, msg) -> None:
        if self._on_x is not None and isinstance(msg, dict) and isinstance(msg.get("x"), (int, float)):
            self._on_x(float(msg["x"]))


class Timeline:
    """The selection grid of a clip (and, with ``labels``, its disagreement row and nDCG band).

    ``on_jump(index)`` is called with the frame index clicked; ``view`` is what the page shows.
    """

    def __init__(self, cameras, n_frames: int, on_jump, labels: bool = True, width: int = 1200):
        self.cameras, self.n_frames, self._on_jump, self.labels = list(cameras), int(n_frames), on_jump, labels
        legend = ("green selected and labelled, orange selected only, red labelled only · top row: frames that "
                  "disagree · bottom: nDCG" if labels else "blue: selected")
        self.view = TimelineView(on_x=self.click, rows=(["≠"] if labels else []) + self.cameras,
                                 n_frames=max(self.n_frames, 1), plot_width=width,
                                 title=f"timeline · click to jump · {legend}", css_classes=["ck-timeline"])

    def update(self, selected: np.ndarray, labelled: np.ndarray, has_label: np.ndarray, disagree: np.ndarray,
               ndcg: np.ndarray) -> None:
        """Redraw the grid (selection (F, C) against labels), the disagreement row and the nDCG line."""
        grid = cell_colors(selected, labelled, has_label)
        if self.labels:
            row = np.where(np.asarray(disagree, bool)[:, None], np.array(DISAGREE, np.uint8), np.uint8(255))
            grid = np.concatenate([row[None], grid], axis=0)
        y = np.asarray(ndcg, dtype=float)
        self.view.param.update(grid=png_data_url(grid), ndcg=[None if not np.isfinite(v) else round(float(v), 4)
                                                             for v in y] if self.labels else [])

    def move(self, index: int) -> None:
        """Put the cursor on frame ``index``."""
        self.view.cursor = int(index)

    def marked(self) -> list[int]:
        """Frame indices the disagreement row shows, read back from the picture sent to the page."""
        if not self.labels or not self.view.grid:
            return []
        png = base64.b64decode(self.view.grid.split(",", 1)[1])
        rgb = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        return np.flatnonzero((rgb[0] == DISAGREE).all(axis=1)).tolist()

    def index_at(self, x: float) -> int | None:
        """The frame index under data x (None outside the clip)."""
        if x is None or not np.isfinite(x):
            return None
        index = int(np.floor(float(x) + 0.5))
        return index if 0 <= index < self.n_frames else None

    def click(self, x: float) -> None:
        """A click at data x (frame index units): jump to the frame under it."""
        index = self.index_at(x)
        if index is not None:
            self._on_jump(index)
