"""The forest's probability per camera for the view-selection inspector: bars against the threshold,
a mark over each labelled camera, in plain HTML.

A frame step sets a few heights and colours; the browser restyles those boxes alone, where a Bokeh
plot repainted its canvas, axes and text on every step.
"""

from __future__ import annotations

import param
from panel.custom import JSComponent

from cellkit.widgets._state_json import state_json

SELECTED, UNSELECTED, LABELLED = "#2878fa", "#b4b4b4", "#28aa3c"
TOP = 1.12  # the plot's top, in probability (room for the marks over p = 1)


class ProbabilityBars(JSComponent):
    """One bar per camera (its probability), a dashed line at the threshold, ▼ over labelled cameras."""

    cameras = param.List(default=[], doc="Camera names, left to right (shown as text).")
    frame = param.String(default='{"proba": [], "selected": [], "labelled": [], "threshold": 0.5, "title": ""}',
                         doc="JSON of one frame (set with `show`): proba of every camera (0-1), selected (its bar "
                         "blue, else grey), labelled (a ▼ over its bar), the threshold (the dashed line), title.")
    plot_width = param.Integer(default=420, doc="Width of the chart, px.")
    plot_height = param.Integer(default=200, doc="Height of the bars' area, px.")

    def show(self, proba: list, selected: list, labelled: list, threshold: float, title: str) -> None:
        """Draw one frame (one JSON string: a step is one value for Panel and Bokeh to send)."""
        self.frame = state_json(dict(proba=[round(float(p), 3) for p in proba], selected=[bool(v) for v in selected],
                                     labelled=[bool(v) for v in labelled], threshold=float(threshold), title=title))

    _esm = f"""
    const TOP = {TOP};
    export function render({{ model, el }}) {{
      const title = document.createElement('div');
      title.className = 'ck-bars-title';
      title.style.cssText = 'font:bold 13px sans-serif;margin:2px 0 4px 0;height:1.3em;white-space:nowrap';
      const plot = document.createElement('div');
      plot.className = 'ck-bars';
      const line = document.createElement('div');
      line.className = 'ck-bars-threshold';
      let cols = [];
      function layout() {{  // the frame, ticks and one column per camera: only when the cameras change
        const h = model.plot_height;
        plot.style.cssText = `position:relative;margin-left:34px;width:${{model.plot_width - 40}}px;height:${{h}}px;` +
          'border-left:1px solid #999;border-bottom:1px solid #999;display:flex;align-items:flex-end;' +
          'font:11px sans-serif;margin-bottom:20px';
        const ticks = [0, 0.2, 0.4, 0.6, 0.8, 1].map((p) => {{
          const t = document.createElement('div');
          t.style.cssText = `position:absolute;left:-34px;width:30px;text-align:right;color:#444;` +
            `bottom:${{100 * p / TOP}}%;transform:translateY(50%)`;
          t.textContent = String(p);
          const g = document.createElement('div');
          g.style.cssText = `position:absolute;left:0;right:0;bottom:${{100 * p / TOP}}%;border-top:1px solid #eee`;
          return [t, g];
        }}).flat();
        cols = model.cameras.map((name) => {{
          const col = document.createElement('div');
          col.style.cssText = 'position:relative;flex:1;height:100%;display:flex;align-items:flex-end;justify-content:center';
          const bar = document.createElement('div');
          bar.className = 'ck-bar';
          bar.dataset.camera = name;
          bar.style.cssText = 'width:75%;height:0';
          const mark = document.createElement('div');
          mark.className = 'ck-bar-label-mark';
          mark.textContent = '▼';
          mark.style.cssText = `position:absolute;bottom:${{100 * 1.06 / TOP}}%;transform:translateY(50%);` +
            'color:{LABELLED};font-size:14px;line-height:1';
          const cam = document.createElement('div');
          cam.textContent = name;
          cam.style.cssText = 'position:absolute;top:100%;margin-top:3px;color:#444;white-space:nowrap';
          col.append(bar, mark, cam);
          return col;
        }});
        line.style.cssText = 'position:absolute;left:0;right:0;border-top:2px dashed #d01c1c;pointer-events:none';
        plot.replaceChildren(...ticks, ...cols, line);
      }}
      function draw() {{
        const f = JSON.parse(model.frame);
        title.textContent = f.title;
        line.style.bottom = `${{100 * f.threshold / TOP}}%`;
        cols.forEach((col, i) => {{
          const [bar, mark] = col.children, p = f.proba[i] ?? 0;
          bar.style.height = `${{100 * Math.max(0, Math.min(1, p)) / TOP}}%`;
          bar.style.background = f.selected[i] ? '{SELECTED}' : '{UNSELECTED}';
          bar.title = `${{model.cameras[i]}}: p ${{p.toFixed(2)}}`;
          mark.style.visibility = f.labelled[i] ? 'visible' : 'hidden';
        }});
      }}
      model.on(['cameras', 'plot_width', 'plot_height'], () => {{ layout(); draw(); }});
      model.on(['frame'], draw);
      layout(); draw();
      el.append(title, plot);
    }}
    """
