"""SkeletonView3D: a lifted skeleton beside the calibrated rig, in a light orbiting 3-D projection (Bokeh).

An orthographic view drawn as 2-D glyphs: no WebGL or vtk.js, so it renders wherever Bokeh does and a
frame step only sends the skeleton's few segments.
"""

from __future__ import annotations

import numpy as np
import panel as pn
import param
from bokeh.models import ColumnDataSource, Range1d
from bokeh.plotting import figure
from panel.viewable import Viewer

from cellkit.core.people.keypoints import OPENPOSE18
from cellkit.widgets.people._projection import floor_square, orbit_axes, project
from cellkit.widgets._rig_geometry import frustum_depth, frustum_points, rig_up

SELECTED = "#2878fa"
HIGHLIGHT = "#e0562a"
CAMERA = "#9a9a9a"
LEFT, RIGHT, MIDDLE = "#2f7fd8", "#e0482a", "#555555"
FLOOR, GRID = "#e9e1cc", "#c9b98f"
_FRUSTUM = ((0, 1), (0, 2), (0, 3), (0, 4), (1, 2), (2, 3), (3, 4), (4, 1))


def _side(name: str) -> str:
    return LEFT if name.startswith("l_") else RIGHT if name.startswith("r_") else MIDDLE


class SkeletonView3D(Viewer):
    """The calibrated cameras as frustums (the selected ones blue, the highlighted one orange) and one
    skeleton's 3-D joints (left side blue, right side red) over a floor, seen from an orbiting viewpoint."""

    cameras = param.List(default=[], doc="Calibrated cameras (cellkit CameraModel), world frame in mm.")
    joints = param.Array(default=None, allow_None=True, doc="3-D joints (J, 3) mm; NaN rows are not drawn.")
    joint_names = param.List(default=list(OPENPOSE18.joints),
                             doc="Name of every joint (l_/r_ prefixes colour the sides).")
    bones = param.List(default=[list(b) for b in OPENPOSE18.bones], doc="Joint index pairs drawn as bones.")
    selected = param.List(default=[], doc="Names of the cameras drawn as selected.")
    camera = param.String(default="", doc="The highlighted camera.")
    scene_points = param.Array(default=None, allow_None=True,
                               doc="Points (n, 3) mm the view is framed on and the floor laid under (e.g. joints "
                                   "of the whole clip); default: the joints shown.")
    azimuth = param.Number(default=-60.0, bounds=(-180.0, 180.0), doc="Viewpoint around the rig's up axis, degrees.")
    elevation = param.Number(default=30.0, bounds=(-10.0, 90.0), doc="Viewpoint above the floor, degrees.")
    size = param.Integer(default=420, bounds=(150, 2000), doc="Width and height of the plot, px.")

    def __init__(self, **params):
        super().__init__(**params)
        self._fig = figure(width=self.size, height=self.size, match_aspect=True, tools="pan,wheel_zoom,reset",
                           active_scroll="wheel_zoom", x_range=Range1d(-1, 1), y_range=Range1d(-1, 1),
                           title="3-D: lifted from the selected views")
        self._fig.toolbar.logo = None
        self._fig.axis.visible = False
        self._fig.grid.visible = False
        self._floor = ColumnDataSource(dict(x=[], y=[]))
        self._grid = ColumnDataSource(dict(xs=[], ys=[]))
        self._frusta = ColumnDataSource(dict(xs=[], ys=[], color=[], width=[]))
        self._names = ColumnDataSource(dict(x=[], y=[], text=[], color=[]))
        self._bones = ColumnDataSource(dict(x0=[], y0=[], x1=[], y1=[], color=[]))
        self._points = ColumnDataSource(dict(x=[], y=[], color=[]))
        self._fig.patch("x", "y", source=self._floor, fill_color=FLOOR, fill_alpha=0.6, line_color=GRID)
        self._fig.multi_line("xs", "ys", source=self._grid, line_color=GRID, line_alpha=0.7)
        self._fig.multi_line("xs", "ys", source=self._frusta, line_color="color", line_width="width")
        self._fig.text("x", "y", text="text", source=self._names, text_color="color", text_font_size="11px",
                       text_align="center", text_baseline="bottom", y_offset=-4)
        # the skeleton (new every frame) on the overlay layer: a step repaints it, not the rig under it
        self._fig.segment("x0", "y0", "x1", "y1", source=self._bones, line_color="color", line_width=4, level="overlay")
        self._fig.scatter("x", "y", source=self._points, size=6, fill_color="color", line_color="white",
                          level="overlay")
        self._layout = pn.Column(
            pn.pane.Bokeh(self._fig),
            pn.Row(pn.widgets.FloatSlider.from_param(self.param.azimuth, step=5, width=self.size // 2 - 10),
                   pn.widgets.FloatSlider.from_param(self.param.elevation, step=5, width=self.size // 2 - 10)),
        )
        self._draw_scene()

    def __panel__(self):
        return self._layout

    def _axes(self) -> np.ndarray | None:
        if not self.cameras:
            return None
        return orbit_axes(rig_up(np.array([c.R for c in self.cameras])), self.azimuth, self.elevation)

    def _scene(self) -> np.ndarray:
        pts = [np.array([c.center for c in self.cameras])]
        for extra in (self.scene_points, self.joints):
            if extra is not None and np.size(extra):
                pts.append(np.asarray(extra, dtype=float).reshape(-1, 3))
                break
        p = np.vstack(pts)
        return p[np.isfinite(p).all(axis=1)]

    @param.depends("cameras", "scene_points", "azimuth", "elevation", watch=True)
    def _draw_scene(self) -> None:
        """Floor, frusta, names and the plot's ranges (they change only with the rig or the viewpoint)."""
        axes = self._axes()
        if axes is None:
            self._fig.title.text = "3-D: no calibration"
            return
        up = rig_up(np.array([c.R for c in self.cameras]))
        scene = self._scene()
        centers = np.array([c.center for c in self.cameras])
        self._depth = frustum_depth(centers, fallback_mm=300.0)
        people = scene[len(centers):]
        if len(people):
            quad = floor_square(people, up)
            flat = project(quad, axes)
            self._floor.data = dict(x=flat[:, 0].tolist(), y=flat[:, 1].tolist())
            a, b = quad[1] - quad[0], quad[3] - quad[0]
            lines = [(quad[0] + f * a, quad[0] + f * a + b) for f in np.linspace(0, 1, 7)]
            lines += [(quad[0] + f * b, quad[0] + f * b + a) for f in np.linspace(0, 1, 7)]
            ends = project(np.array(lines), axes)
            self._grid.data = dict(xs=ends[..., 0].tolist(), ys=ends[..., 1].tolist())
        flat = project(np.vstack([scene] + [frustum_points(c, self._depth) for c in self.cameras]), axes)
        lo, hi = flat.min(axis=0), flat.max(axis=0)
        mid, half = (lo + hi) / 2, max(*(hi - lo)) / 2 * 1.12 + 1.0
        self._fig.x_range.update(start=mid[0] - half, end=mid[0] + half)
        self._fig.y_range.update(start=mid[1] - half, end=mid[1] + half)
        self._draw_cameras()
        self._draw_joints()

    @param.depends("selected", "camera", watch=True)
    def _draw_cameras(self) -> None:
        axes = self._axes()
        if axes is None:
            return
        xs, ys, colors, widths, names = [], [], [], [], dict(x=[], y=[], text=[], color=[])
        for cam in self.cameras:
            color = HIGHLIGHT if cam.name == self.camera else SELECTED if cam.name in self.selected else CAMERA
            pts = project(frustum_points(cam, self._depth), axes)
            for a, b in _FRUSTUM:
                xs.append([pts[a, 0], pts[b, 0]])
                ys.append([pts[a, 1], pts[b, 1]])
                colors.append(color)
                widths.append(3 if color != CAMERA else 1.5)
            top = pts[np.argmax(pts[:, 1])]
            names["x"].append(float(top[0]))
            names["y"].append(float(top[1]))
            names["text"].append(cam.name)
            names["color"].append(color)
        self._frusta.data = dict(xs=xs, ys=ys, color=colors, width=widths)
        self._names.data = names

    @param.depends("joints", "bones", "joint_names", watch=True)
    def _draw_joints(self) -> None:
        axes = self._axes()
        if axes is None:
            return
        joints = np.full((0, 3), np.nan) if self.joints is None else np.asarray(self.joints, dtype=float)
        ok = np.isfinite(joints).all(axis=1)
        flat = project(np.where(ok[:, None], joints, 0.0), axes)
        bones = [(a, b) for a, b in self.bones if a < len(joints) and b < len(joints) and ok[a] and ok[b]]
        names = list(self.joint_names) + [""] * max(0, len(joints) - len(self.joint_names))
        side = [_side(names[b]) if _side(names[a]) == MIDDLE else _side(names[a]) for a, b in bones]
        self._bones.data = dict(x0=[flat[a, 0] for a, _ in bones], y0=[flat[a, 1] for a, _ in bones],
                                x1=[flat[b, 0] for _, b in bones], y1=[flat[b, 1] for _, b in bones], color=side)
        idx = np.flatnonzero(ok)
        self._points.data = dict(x=flat[idx, 0].tolist(), y=flat[idx, 1].tolist(),
                                 color=[_side(names[i]) for i in idx])
        self._fig.title.text = (f"3-D: {int(ok.sum())} of {len(joints)} joints lifted" if len(joints)
                                else "3-D: no skeleton")

    @property
    def title(self) -> str:
        """The plot's title line (what the view shows, e.g. ``3-D: 17 of 18 joints lifted``)."""
        return self._fig.title.text

    def drawn_bones(self) -> int:
        """How many bones the plot shows (for tests and status lines)."""
        return len(self._bones.data["x0"])
