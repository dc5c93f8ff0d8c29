"""The drawing behind `SkeletonView3D`: projected 2-D lines, dots and names in one SVG.

A frame step changes the attributes of a few dozen SVG elements (the skeleton's bones and joints); the
rig, floor and names are rebuilt only when they change. The browser repaints that alone, where a Bokeh
plot repainted its whole canvas (axes, text measurement, every glyph) on each step. Wheel zooms round
the pointer, a drag pans, a double click resets the view.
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
      for (const k of ['grid', 'frusta', 'names', 'bones', 'joints']) layers[k] = make('g', {});
      layers.grid.setAttribute('stroke', '#c9b98f');
      layers.grid.setAttribute('stroke-opacity', 0.7);
      svg.append(floor, layers.grid, layers.frusta, layers.names, layers.bones, layers.joints);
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
        for (const t of layers.names.children) { t.setAttribute('font-size', font); t.setAttribute('dy', -0.4 * font); }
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
                           {'text-anchor': 'middle', 'font-family': 'sans-serif'});
        rig.names.forEach((r, i) => { set(texts[i], {x: r[0], y: -r[1], fill: r[3]}); texts[i].textContent = r[2]; });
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
      model.on(['bounds'], () => { home(); drawView(); });
      model.on(['floor', 'grid', 'size'], drawScene);
      model.on(['rig'], () => { drawRig(); drawView(); });
      model.on(['pose'], drawSkeleton);
      el.append(title, svg);
    }
    """
