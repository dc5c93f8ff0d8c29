"""Bokeh figures the ZoneEditor draws zones on: the top-down plan of the cell (floor grid, cameras with
their fields of view) or one camera's image, with the zones as editable patches and the polygon being drawn.

A figure is built whole and replaced whole when zones arrive from the store: bokeh's PolyEditTool does not
redraw its vertices after a server-side update of its data (bokeh#10670), a new figure has no stale ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from bokeh.models import ColumnDataSource, LabelSet, PanTool, PolyEditTool
from bokeh.plotting import figure

from cellkit.core.people.labeling.zones import PLAN, Zone, camera_wedges, plan_basis, polygon_centroid
from cellkit.widgets.people.zones._zone_tiles import zone_hex

DRAFT_COLOR = "#d6336c"


@dataclass
class ZoneFigure:
    """A figure and the data sources the editor reads and writes."""

    fig: object
    patches: ColumnDataSource   # xs, ys, name, color: the zones drawn on this surface (PolyEditTool edits it)
    labels: ColumnDataSource    # x, y, text: zone names at the centroids
    draft: ColumnDataSource     # x, y: the vertices tapped so far
    vertices: ColumnDataSource  # the PolyEditTool's vertex renderer


def plan_geometry(calibration, cameras: dict) -> tuple[np.ndarray, list[str], np.ndarray]:
    """(plan basis (3, 3), camera labels, wedges (C, 4, 2) mm) of a calibration; ``cameras`` maps
    calibration camera names to the names shown."""
    if calibration is None or not calibration.cameras:
        return np.eye(3), [], np.zeros((0, 4, 2))
    cams = calibration.cameras
    R = np.stack([c.R for c in cams])
    basis = plan_basis(R)
    wedges = camera_wedges(R, np.stack([c.t for c in cams]), np.stack([c.K for c in cams]),
                           np.array([c.image_size for c in cams]), basis, length_mm=1200.0)
    return basis, [cameras.get(c.name, c.name) for c in cams], wedges


def _zone_columns(zones: list[Zone], surface: str) -> tuple[dict, dict]:
    rows = [(i, z) for i, z in enumerate(zones) if len(z.polygon(surface)) >= 3]
    patches = dict(xs=[[float(x) for x, _ in z.polygon(surface)] for _, z in rows],
                   ys=[[float(y) for _, y in z.polygon(surface)] for _, z in rows],
                   name=[z.name for _, z in rows], color=[zone_hex(i) for i, _ in rows])
    centres = [polygon_centroid(np.asarray(z.polygon(surface))) for _, z in rows]
    labels = dict(x=[float(c[0]) for c in centres], y=[float(c[1]) for c in centres],
                  text=[z.name for _, z in rows])
    return patches, labels


def _finish(fig, zones: list[Zone], surface: str) -> ZoneFigure:
    patches_data, labels_data = _zone_columns(zones, surface)
    patches = ColumnDataSource(patches_data)
    labels = ColumnDataSource(labels_data)
    draft = ColumnDataSource(dict(x=[], y=[]))
    vertices = ColumnDataSource(dict(x=[], y=[]))
    renderer = fig.patches("xs", "ys", source=patches, fill_color="color", fill_alpha=0.28, line_color="color",
                           line_width=2)
    fig.add_layout(LabelSet(x="x", y="y", text="text", source=labels, text_align="center", text_baseline="middle",
                            text_font_size="13pt", text_font_style="bold", text_color="#222"))
    fig.line("x", "y", source=draft, line_color=DRAFT_COLOR, line_width=2, line_dash="dashed")
    fig.scatter("x", "y", source=draft, size=9, fill_color=DRAFT_COLOR, line_color="white")
    vertex = fig.scatter("x", "y", source=vertices, size=10, fill_color="white", line_color="#222")
    edit = PolyEditTool(renderers=[renderer], vertex_renderer=vertex)
    fig.add_tools(edit)
    fig.toolbar.active_drag = fig.select_one(PanTool)
    fig.toolbar.logo = None
    return ZoneFigure(fig, patches, labels, draft, vertices)


def plan_figure(zones: list[Zone], basis: np.ndarray, names: list[str], wedges: np.ndarray,
                width: int = 640, height: int = 520) -> ZoneFigure:
    """The top-down plan (mm): a floor grid, each camera as a dot with its field of view, the zones."""
    pts = [wedges.reshape(-1, 2)] if len(wedges) else []
    pts += [np.asarray(z.plan) for z in zones if len(z.plan)]
    allp = np.concatenate(pts) if pts else np.array([[-3000.0, -3000.0], [3000.0, 3000.0]])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.08 * max(float((hi - lo).max()), 1000.0)
    fig = figure(width=width, height=height, match_aspect=True, tools="pan,wheel_zoom,reset",
                 active_scroll="wheel_zoom", x_range=(lo[0] - pad, hi[0] + pad), y_range=(lo[1] - pad, hi[1] + pad),
                 title="plan of the cell seen from above, mm (cameras and their fields of view)",
                 x_axis_label="plan x (mm)", y_axis_label="plan y (mm)")
    fig.grid.grid_line_color = "#d9dee5"
    fig.title.text_font_size = "10pt"
    if len(wedges):
        xs = [[w[1, 0], w[0, 0], w[3, 0]] for w in wedges]
        ys = [[w[1, 1], w[0, 1], w[3, 1]] for w in wedges]
        fig.multi_line(xs, ys, line_color="#8a94a6", line_width=1, line_dash="dotted")
        fig.segment(wedges[:, 0, 0], wedges[:, 0, 1], wedges[:, 2, 0], wedges[:, 2, 1], line_color="#8a94a6",
                    line_width=1)
        cams = ColumnDataSource(dict(x=wedges[:, 0, 0], y=wedges[:, 0, 1], name=names))
        fig.scatter("x", "y", source=cams, size=13, marker="square", fill_color="#2f3e57", line_color="white")
        fig.add_layout(LabelSet(x="x", y="y", text="name", source=cams, x_offset=9, y_offset=6, text_font_size="10pt",
                                text_color="#2f3e57"))
    return _finish(fig, zones, PLAN)


def camera_figure(zones: list[Zone], camera: str, size: tuple[int, int], url: str, width: int = 640) -> ZoneFigure:
    """One camera's picture (a JPEG data URL, full image size ``size`` (w, h) px, y down) with the zones
    drawn on it."""
    w, h = size
    fig = figure(width=width, height=max(120, int(round(width * h / max(w, 1)))), match_aspect=True,
                 tools="pan,wheel_zoom,reset", active_scroll="wheel_zoom", x_range=(-0.5, w - 0.5),
                 y_range=(h - 0.5, -0.5), title=f"{camera}, px")
    fig.grid.visible = False
    fig.title.text_font_size = "10pt"
    fig.image_url(url=[url], x=-0.5, y=-0.5, w=w, h=h, anchor="top_left")
    return _finish(fig, zones, camera)
