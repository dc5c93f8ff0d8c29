"""The drawing behind `SkeletonView3D`: projected 2-D lines, dots and names in one SVG.

A frame step changes the attributes of a few dozen SVG elements (the skeleton's bones and joints); the
rig, floor and names are rebuilt only when they change. The browser repaints that alone, where a Bokeh
plot repainted its whole canvas (axes, text measurement, every glyph) on each step. Wheel zooms round
the pointer, a drag pans, a double click resets the view. Names that would overlap on screen (cameras
near each other in the view) go below, right or left of their frustum instead, or stacked above it with a
thin line to it; a white halo keeps a name readable over lines.
"""

from __future__ import annotations

import json

import param
from panel.custom import JSComponent

from cellkit.widgets._state_json import state_json


class OrbitSketch(JSComponent):
    """Screen coordinates in mm (x right, y up) of the rig and the skeleton, drawn into ``size`` px."""

    bounds = param.List(default=[-1.0, 1.0, -1.0, 1.0], doc="Shown box x0, x1, y0, y1 (mm, screen axes).")
    floor = param.List(default=[], doc="Floor polygon [[x, y], ...].")
    grid = param.List(default=[], doc="Floor grid lines [[x0, y0, x1, y1], ...].")
    rig = param.String(default='{"frusta": [], "names": []}', doc="JSON of the cameras (set with `show_rig`): "
                       "frusta [[x0, y0, x1, y1, colour, width px], ...], names [[x, y, text, colour], ...] "
                       "(text drawn as text, not HTML).")
    pose = param.String(default='{"bones": [], "joints": [], "title": ""}', doc="JSON of the skeleton (set with "
                        "`show_pose`): bones [[x0, y0, x1, y1, colour], ...], joints [[x, y, colour], ...] and the "
                        "title line above the drawing.")
    size = param.Integer(default=420, doc="Width and height of the drawing, px.")

    # What changes on a frame step travels as one JSON string per kind: Panel and Bokeh walk and encode
    # a nested list element by element (about 1,300 elements a step), a string as one value.
    def show_rig(self, frusta: list, names: list) -> None:
        """Draw the cameras (see ``rig``)."""
        self.rig = state_json({"frusta": frusta, "names": names})

    def show_pose(self, bones: list, joints: list, title: str) -> None:
        """Draw the skeleton (see ``pose``)."""
        self.pose = state_json({"bones": bones, "joints": joints, "title": title})

    @property
    def title(self) -> str:
        """The title line shown (from ``pose``)."""
        return json.loads(self.pose)["title"]

    @property
    def bones(self) -> list:
        """The bones drawn (from ``pose``)."""
        return json.loads(self.pose)["bones"]

    _esm = """
    const NS = 'http://www.w3.org/2000/svg';
    const make = (tag, attrs) => { const e = document.createElementNS(NS, tag); set(e, attrs); return e; };
    const set = (e, attrs) => { for (const k in attrs) e.setAttribute(k, attrs[k]); return e; };
    export function render({ model, el }) {
      const title = document.createElement('div');
      title.className = 'ck-sketch-title';
      title.style.cssText = 'font:bold 13px sans-serif;margin:2px 0 4px 0;height:1.3em';
      const svg = make('svg', {class: 'ck-sketch'});
      const floor = make('polygon', {fill: '#e9e1cc', 'fill-opacity': 0.6, stroke: '#c9b98f',
                                     'vector-effect': 'non-scaling-stroke'});
      const layers = {};
      for (const k of ['grid', 'frusta', 'leaders', 'names', 'bones', 'joints']) {
        layers[k] = make('g', {class: 'ck-sketch-' + k});
      }
      layers.grid.setAttribute('stroke', '#c9b98f');
      layers.grid.setAttribute('stroke-opacity', 0.7);
      svg.append(floor, layers.grid, layers.frusta, layers.leaders, layers.names, layers.bones, layers.joints);
      let view = null;  // [x0, y0 (top, = -y1), w, h] in SVG units (y down)
      function home() {
        const [x0, x1, y0, y1] = model.bounds;
        view = [x0, -y1, x1 - x0, y1 - y0];
      }
      function pool(layer, n, tag, attrs) {  // the layer's first n children, made as needed, the rest hidden
        while (layer.children.length < n) layer.append(make(tag, attrs));
        if (layer.shown !== n) {  // the count changes seldom: leave the elements' style alone otherwise
          [...layer.children].forEach((c, i) => { c.style.display = i < n ? '' : 'none'; });
          layer.shown = n;
        }
        return layer.children;
      }
      function line(e, x0, y0, x1, y1, attrs) {
        set(e, {x1: x0, y1: -y0, x2: x1, y2: -y1, ...attrs});
      }
      function drawLines(layer, rows, style) {
        const els = pool(layer, rows.length, 'line', {'vector-effect': 'non-scaling-stroke', 'stroke-linecap': 'round'});
        rows.forEach((r, i) => line(els[i], r[0], r[1], r[2], r[3], style(r)));
      }
      function drawView() {
        const s = model.size;
        svg.setAttribute('width', s); svg.setAttribute('height', s);
        svg.setAttribute('viewBox', view.join(' '));
        const font = 11 * view[2] / s;  // 11 px whatever the zoom
        for (const t of layers.names.children) {
          set(t, {'font-size': font, 'stroke-width': 0.3 * font, dy: -0.4 * font,
                  x: t.dataset.x ?? t.getAttribute('x')});
        }
        declutter(font);
      }
      // A name goes above its camera's frustum; where it would overlap another name or frustum it goes below,
      // right or left of it instead, and where none is free it is stacked above, with a line to its camera.
      function declutter(font) {
        const texts = [...layers.names.children].filter((t) => t.style.display !== 'none');
        const rig = JSON.parse(model.rig), per = texts.length ? rig.frusta.length / texts.length : 0;
        const frusta = texts.map((_, i) => {  // each camera's frustum box (SVG units, y down)
          const rows = rig.frusta.slice(i * per, (i + 1) * per);
          const xs = rows.flatMap((r) => [r[0], r[2]]), ys = rows.flatMap((r) => [-r[1], -r[3]]);
          const x = Math.min(...xs), y = Math.min(...ys);
          return {x: x, y: y, width: Math.max(...xs) - x, height: Math.max(...ys) - y};
        });
        let boxes;
        try { boxes = texts.map((t) => t.getBBox()); } catch (e) { return; }  // not laid out yet
        if (boxes.some((b) => !b.width)) return;
        const gap = 0.25 * font, placed = [], stacked = [];
        const hit = (a, b) => a.x < b.x + b.width && b.x < a.x + a.width &&
                              a.y < b.y + b.height && b.y < a.y + a.height;
        const free = (b) => !placed.some((o) => hit(b, o)) && !frusta.some((o) => hit(b, o));
        texts.forEach((t, i) => {
          const b = boxes[i], f = frusta[i], w = b.width, h = b.height, cy = f.y + f.height / 2 - h / 2;
          const tries = [{x: b.x, y: b.y}, {x: f.x + f.width / 2 - w / 2, y: f.y + f.height + gap},
                         {x: f.x + f.width + gap, y: cy}, {x: f.x - gap - w, y: cy}];
          let at = tries.map((p) => ({...p, width: w, height: h})).find(free), how = 'beside';
          if (!at) {  // stacked above the frustum, clear of the names placed
            at = {x: b.x, y: b.y, width: w, height: h};
            for (let over = placed.filter((o) => hit(at, o)); over.length; over = placed.filter((o) => hit(at, o))) {
              at.y = Math.min(...over.map((o) => o.y)) - h - gap;
            }
            how = 'stacked';
            stacked.push([t, at]);
          }
          t.dataset.x = t.dataset.x ?? t.getAttribute('x');
          set(t, {x: +t.dataset.x + at.x - b.x, dy: -0.4 * font + at.y - b.y});
          t.dataset.place = at.x === b.x && at.y === b.y ? 'above' : how;  // where it went
          placed.push(at);
        });
        const lines = pool(layers.leaders, stacked.length, 'line', {'vector-effect': 'non-scaling-stroke'});
        stacked.forEach(([t, b], i) => set(lines[i], {x1: t.dataset.x, y1: t.getAttribute('y'),
          x2: b.x + b.width / 2, y2: b.y + b.height, stroke: t.getAttribute('fill'), 'stroke-width': 1,
          'stroke-opacity': 0.7}));
      }
      function drawScene() {
        floor.setAttribute('points', model.floor.map(([x, y]) => `${x},${-y}`).join(' '));
        floor.style.display = model.floor.length ? '' : 'none';
        drawLines(layers.grid, model.grid, () => ({'stroke-width': 1}));
        drawRig();
        drawView();
      }
      function drawRig() {
        const rig = JSON.parse(model.rig);
        drawLines(layers.frusta, rig.frusta, (r) => ({stroke: r[4], 'stroke-width': r[5]}));
        const texts = pool(layers.names, rig.names.length, 'text',
                           {'text-anchor': 'middle', 'font-family': 'sans-serif', 'paint-order': 'stroke',
                            stroke: '#fff', 'stroke-linejoin': 'round'});
        rig.names.forEach((r, i) => {
          set(texts[i], {x: r[0], y: -r[1], fill: r[3]});
          texts[i].dataset.x = r[0];  // where it belongs (`declutter` may move it)
          texts[i].textContent = r[2];
        });
      }
      function drawSkeleton() {
        const pose = JSON.parse(model.pose);
        drawLines(layers.bones, pose.bones, (r) => ({stroke: r[4], 'stroke-width': 4}));
        // a joint: a zero-length line with round caps, a dot of the same size at every zoom
        drawLines(layers.joints, pose.joints.map(([x, y, c]) => [x, y, x, y, c]),
                  (r) => ({stroke: r[4], 'stroke-width': 7}));
        title.textContent = pose.title;
      }
      let drag = null;
      const scale = () => view[2] / model.size;  // SVG units per px
      svg.addEventListener('wheel', (e) => {
        e.preventDefault();
        const r = svg.getBoundingClientRect(), k = Math.exp(0.0015 * e.deltaY);
        const px = view[0] + (e.clientX - r.left) * scale(), py = view[1] + (e.clientY - r.top) * scale();
        view = [px - (px - view[0]) * k, py - (py - view[1]) * k, view[2] * k, view[3] * k];
        drawView();
      }, {passive: false});
      svg.addEventListener('pointerdown', (e) => { drag = [e.clientX, e.clientY]; svg.setPointerCapture(e.pointerId); });
      svg.addEventListener('pointermove', (e) => {
        if (!drag) return;
        view[0] -= (e.clientX - drag[0]) * scale(); view[1] -= (e.clientY - drag[1]) * scale();
        drag = [e.clientX, e.clientY];
        drawView();
      });
      svg.addEventListener('pointerup', () => { drag = null; });
      svg.addEventListener('dblclick', () => { home(); drawView(); });
      svg.style.cssText = 'display:block;border:1px solid #e5e5e5;background:#fff;cursor:grab;touch-action:none';
      home(); drawScene(); drawSkeleton();
      requestAnimationFrame(drawView);  // laid out by then: the names can be measured
      model.on(['bounds'], () => { home(); drawView(); });
      model.on(['floor', 'grid', 'size'], drawScene);
      model.on(['rig'], () => { drawRig(); drawView(); });
      model.on(['pose'], drawSkeleton);
      el.append(title, svg);
    }
    """
