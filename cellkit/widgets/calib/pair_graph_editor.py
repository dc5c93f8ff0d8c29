"""PairGraphEditor: the camera-pair graph; disable or enable edges, pick the reference camera."""

from __future__ import annotations

import numpy as np
import panel as pn
import param
from bokeh.models import ColumnDataSource, LabelSet, TapTool
from bokeh.plotting import figure
from panel.viewable import Viewer

from cellkit.core.calib.calibration import PairResult
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.pairs import shared_views
from cellkit.io.calib.store import Decisions, edge
from cellkit.widgets._figures import on_document
from cellkit.widgets.calib.curation import MIN_SHARED, graph_groups


class PairGraphEditor(Viewer):
    """Cameras as nodes on a circle, an edge per pair that shares at least ``min_shared`` sets, labelled
    with the shared sets and the pair error. Tap an edge (or its button) to disable or enable it; the
    spanning tree of the last calibration is drawn thick; a disconnected graph is said plainly.
    """

    observations = param.ClassSelector(class_=Observations, doc="Corners; edge weights are the sets both cameras saw.")
    pairs = param.List(default=[], item_type=PairResult, doc="Pair results of the last calibration (errors).")
    tree = param.List(default=[], doc="Spanning-tree edges (parent, child) of the last calibration.")
    decisions = param.ClassSelector(class_=Decisions, default=Decisions(), doc="Disabled edges and the "
                                    "reference camera live here; edits replace it.")
    min_shared = param.Integer(default=MIN_SHARED, bounds=(1, None), doc="Shared sets an edge needs (the pipeline's rule).")
    message = param.String(default="", doc="An error from the last calibration to show (e.g. disconnected graph).")
    components = param.List(default=[], constant=True, doc="Camera names of each connected component of the "
                            "enabled graph, largest first; more than one means calibration cannot chain.")

    def __init__(self, **params):
        self._edges = ColumnDataSource(dict(x0=[], y0=[], x1=[], y1=[], a=[], b=[], color=[], width=[], dash=[],
                                            xm=[], ym=[], label=[]))
        self._nodes = ColumnDataSource(dict(x=[], y=[], name=[], color=[]))
        fig = figure(width=460, height=420, tools="tap", x_range=(-1.5, 1.5), y_range=(-1.4, 1.4),
                     title="camera-pair graph (tap an edge to disable / enable)")
        fig.toolbar.logo = None
        fig.axis.visible = False
        fig.grid.visible = False
        seg = fig.segment("x0", "y0", "x1", "y1", source=self._edges, line_color="color", line_width="width",
                          line_dash="dash")
        fig.add_layout(LabelSet(x="xm", y="ym", text="label", source=self._edges, text_font_size="8pt",
                                text_align="center", background_fill_color="white", background_fill_alpha=0.7))
        fig.scatter("x", "y", source=self._nodes, size=34, fill_color="color", line_color="#333")
        fig.add_layout(LabelSet(x="x", y="y", text="name", source=self._nodes, text_align="center",
                                text_baseline="middle", text_font_size="10pt", text_color="white"))
        fig.select_one(TapTool).renderers = [seg]
        self._edges.selected.on_change("indices", self._on_tap)
        self._fig = fig
        self._toggles = pn.widgets.CheckBoxGroup(options=[], value=[], inline=False,
                                                 css_classes=["ck-edge-toggles"])
        self._reference = pn.widgets.Select(label="Reference camera", options=[], width=160)
        self._alert = pn.pane.Alert("", alert_type="danger", visible=False, css_classes=["ck-graph-alert"])
        self._legend = pn.pane.Markdown("", css_classes=["ck-graph-legend"])
        super().__init__(**params)
        self._toggles.param.watch(self._on_toggles, "value")
        self._reference.param.watch(self._on_reference, "value")
        self._layout = pn.Column(
            self._alert,
            pn.Row(pn.pane.Bokeh(fig), pn.Column(self._reference, pn.pane.Markdown("**Enabled pairs**"),
                                                 self._toggles, self._legend)),
        )
        self._redraw()

    def __panel__(self):
        return self._layout

    # ---- derived state ----
    def shared(self) -> np.ndarray:
        """Sets both cameras saw, (C, C) int, after the rejections in ``decisions``."""
        return shared_views(self.decisions.apply(self.observations).seen)

    def candidate_edges(self) -> list[tuple[str, str]]:
        """Pairs with at least ``min_shared`` shared sets, in camera order."""
        names, shared = self.observations.cameras, self.shared()
        return [(a, b) for i, a in enumerate(names) for j, b in enumerate(names)
                if i < j and shared[i, j] >= self.min_shared]

    def enabled_edges(self) -> list[tuple[str, str]]:
        """Candidate edges the user has not disabled."""
        return [e for e in self.candidate_edges() if edge(*e) not in self.decisions.disabled_edges]

    def listed_edges(self) -> list[tuple[str, str]]:
        """The pairs the toggles list: the candidate edges, and the disabled pairs that are not candidates any
        more (rejections thinned them), so a pair the page asks to re-enable is always there."""
        names = list(self.observations.cameras)
        cands = set(self.candidate_edges())
        off = {tuple(e) for e in self.decisions.disabled_edges if set(e) <= set(names)}
        return sorted(cands | off, key=lambda e: (names.index(e[0]), names.index(e[1])))

    # ---- edits ----
    def toggle_edge(self, a: str, b: str) -> None:
        """Disable an enabled edge or enable a disabled one."""
        key = edge(a, b)
        self.decisions = self.decisions.with_edge(a, b, enabled=key in self.decisions.disabled_edges)

    def pick_reference(self, camera: str | None) -> None:
        """Pin ``camera`` as the reference (world) camera."""
        from dataclasses import replace

        if camera != self.decisions.reference:
            self.decisions = replace(self.decisions, reference=camera)

    def _on_tap(self, attr, old, new) -> None:
        if new:
            self.toggle_edge(self._edges.data["a"][new[0]], self._edges.data["b"][new[0]])
            self._edges.selected.indices = []

    def _on_toggles(self, event) -> None:
        if self._syncing:
            return
        enabled = set(event.new)
        d = self.decisions
        for a, b in self.listed_edges():
            d = d.with_edge(a, b, enabled=f"{a}–{b}" in enabled)
        self.decisions = d

    def _on_reference(self, event) -> None:
        if not self._syncing:
            self.pick_reference(event.new)

    # ---- drawing ----
    _syncing = False

    @param.depends("observations", "pairs", "tree", "decisions", "min_shared", "message", watch=True)
    def _redraw(self) -> None:
        if self.observations is None:
            return
        names = list(self.observations.cameras)
        reference = self.decisions.reference or names[0]
        comps = graph_groups(self.observations, self.decisions, self.min_shared)
        with param.edit_constant(self):
            self.components = comps
        self._syncing = True
        try:
            self._toggles.param.update(options=[f"{a}–{b}" for a, b in self.listed_edges()],
                                       value=[f"{a}–{b}" for a, b in self.enabled_edges()])
            self._reference.param.update(options=names, value=reference)
        finally:
            self._syncing = False
        texts = [self._disconnected_text(comps)] if len(comps) > 1 else []
        if self.message and self.message not in " ".join(texts):
            texts.append(self.message)
        self._alert.param.update(object="\n\n".join(texts), visible=bool(texts))
        self._legend.object = ("orange node: reference · thick orange: spanning tree · dashed: disabled"
                               + (f" · {len(self.tree)} tree edges" if self.tree else ""))
        self._draw()

    def _disconnected_text(self, comps: list[list[str]]) -> str:
        """The disconnected graph in words, with the pairs that could join its groups again."""
        names = list(self.observations.cameras)
        group = {n: i for i, c in enumerate(comps) for n in c}
        raw, now = shared_views(self.observations.seen), self.shared()
        off, thin = [], []
        for i, a in enumerate(names):
            for j in range(i + 1, len(names)):
                b = names[j]
                if group[a] == group[b]:
                    continue
                if now[i, j] >= self.min_shared and edge(a, b) in self.decisions.disabled_edges:
                    off.append(f"{a}–{b}")
                elif raw[i, j] >= self.min_shared > now[i, j]:
                    thin.append(f"{a}–{b} ({now[i, j]} of its {raw[i, j]} shared sets left)")
        text = (f"**The camera graph is disconnected**: {len(comps)} groups, "
                + " and ".join("{" + ", ".join(c) + "}" for c in comps) + ". Cameras in different groups share no "
                "enabled pair, so their poses cannot be chained.")
        if off:
            text += f" Re-enable a pair: {', '.join(off)} (tick it under Enabled pairs)."
        if thin:
            text += (f" Rejections left too few sets to {', '.join(thin)}: an edge needs {self.min_shared}; undo the "
                     "bulk action, or keep views of both cameras in more sets.")
        if not off and not thin:
            text += (" Capture sets where cameras of different groups see the board together "
                     f"(an edge needs {self.min_shared} shared sets).")
        return text

    @on_document
    def _draw(self) -> None:
        names = list(self.observations.cameras)
        angle = np.pi / 2 - 2 * np.pi * np.arange(len(names)) / len(names)
        pos = {n: (float(np.cos(a)), float(np.sin(a))) for n, a in zip(names, angle)}
        shared = self.shared()
        errors = {edge(p.a, p.b): p for p in self.pairs}
        tree = {edge(*e) for e in self.tree}
        cols = {k: [] for k in self._edges.data}
        for a, b in self.listed_edges():
            key = edge(a, b)
            off = key in self.decisions.disabled_edges
            p = errors.get(key)
            err = "" if p is None else (f" · {p.mse_px2:.2f} px²" if np.isfinite(p.mse_px2) else
                                        f" · {p.rms_px:.2f} px" if np.isfinite(p.rms_px) else "")
            (x0, y0), (x1, y1) = pos[a], pos[b]
            vals = dict(x0=x0, y0=y0, x1=x1, y1=y1, a=a, b=b, xm=(x0 + x1) / 2, ym=(y0 + y1) / 2,
                        color="#bbbbbb" if off else ("#e0562a" if key in tree else "#4a7bd0"),
                        width=2 if off else (7 if key in tree else 3), dash="dashed" if off else "solid",
                        label=f"{shared[names.index(a), names.index(b)]} sets{err}" + (" (off)" if off else ""))
            for k, v in vals.items():
                cols[k].append(v)
        self._edges.data = cols
        reference = self.decisions.reference or names[0]
        self._nodes.data = dict(x=[pos[n][0] for n in names], y=[pos[n][1] for n in names], name=names,
                                color=["#e0562a" if n == reference else "#2f3e57" for n in names])
