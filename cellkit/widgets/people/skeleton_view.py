"""SkeletonView3D: a lifted skeleton beside the calibrated rig, in a light orbiting 3-D projection.

An orthographic view drawn as 2-D lines in one SVG (`_orbit_sketch`): no WebGL or vtk.js, so it renders
in any browser, and a frame step only sends and redraws the skeleton's few segments.
"""

from __future__ import annotations

import numpy as np
import panel as pn
import param
from panel.viewable import Viewer

from cellkit.core.people.keypoints import OPENPOSE18
from cellkit.widgets.people._orbit_sketch import OrbitSketch
from cellkit.widgets.people._projection import floor_square, orbit_axes, project
from cellkit.widgets._rig_geometry import frustum_depth, frustum_points, rig_up

SELECTED = "#2878fa"
HIGHLIGHT = "#e0562a"
CAMERA = "#9a9a9a"
FLOOR = "#e9e1cc"  # the fill of `_orbit_sketch`'s floor
LEFT, RIGHT, MIDDLE = "#2f7fd8", "#e0482a", "#555555"
_FRUSTUM = ((0, 1), (0, 2), (0, 3), (0, 4), (1, 2), (2, 3), (3, 4), (4, 1))


def _rows(values: np.ndarray) -> list:
    """Nested lists of floats at 0.1 mm (what goes to the browser)."""
    return np.round(np.asarray(values, dtype=float), 1).tolist()


def _side(name: str) -> str:
    return LEFT if name.startswith("l_") else RIGHT if name.startswith("r_") else MIDDLE


# What every colour of the drawing means: (kind of swatch, colour, meaning); a camera is drawn as a frustum,
# the skeleton as bones with dots, so the blue and the orange of each read apart.
LEGEND = (("camera", SELECTED, "selected camera"), ("camera", HIGHLIGHT, "highlighted camera (click a view)"),
          ("camera", CAMERA, "other camera"), ("bone", LEFT, "left side of the body"),
          ("bone", RIGHT, "right side"), ("bone", MIDDLE, "head and trunk"), ("floor", FLOOR, "floor"))
_SWATCH = {  # 22 x 12 px inline SVG per kind
    "camera": "<polygon points='2,11 20,11 11,2' fill='none' stroke='{c}' stroke-width='2'/>",
    "bone": "<line x1='2' y1='6' x2='18' y2='6' stroke='{c}' stroke-width='4' stroke-linecap='round'/>"
            "<circle cx='18' cy='6' r='3' fill='{c}'/>",
    "floor": "<rect x='1' y='2' width='20' height='9' fill='{c}' fill-opacity='0.6' stroke='#c9b98f'/>",
}


def legend_html() -> str:
    """The legend under the 3-D view: one swatch and meaning per colour of `LEGEND` (static text)."""
    items = "".join(f"<span class='ck-legend-item' data-color='{c}' style='white-space:nowrap;margin-right:10px'>"
                     f"<svg width='22' height='12' style='vertical-align:middle'>{_SWATCH[kind].format(c=c)}</svg> "
                     f"{text}</span> " for kind, c, text in LEGEND)
    return f"<div class='ck-legend-3d' style='font:12px sans-serif;color:#333;line-height:1.7'>{items}</div>"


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
        self._sketch = OrbitSketch(size=self.size)
        self._sketch.show_pose([], [], "3-D: lifted from the selected views")
        self._legend = pn.pane.HTML(legend_html(), width=self.size, margin=(2, 5))
        self._layout = pn.Column(
            self._sketch, self._legend,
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
            self._sketch.show_pose([], [], "3-D: no calibration")
            return
        up = rig_up(np.array([c.R for c in self.cameras]))
        scene = self._scene()
        centers = np.array([c.center for c in self.cameras])
        self._depth = frustum_depth(centers, fallback_mm=300.0)
        people = scene[len(centers):]
        floor, grid = [], []
        if len(people):
            quad = floor_square(people, up)
            floor = _rows(project(quad, axes))
            a, b = quad[1] - quad[0], quad[3] - quad[0]
            lines = [(quad[0] + f * a, quad[0] + f * a + b) for f in np.linspace(0, 1, 7)]
            lines += [(quad[0] + f * b, quad[0] + f * b + a) for f in np.linspace(0, 1, 7)]
            grid = _rows(project(np.array(lines), axes).reshape(-1, 4))
        flat = project(np.vstack([scene] + [frustum_points(c, self._depth) for c in self.cameras]), axes)
        lo, hi = flat.min(axis=0), flat.max(axis=0)
        mid, half = (lo + hi) / 2, max(*(hi - lo)) / 2 * 1.12 + 1.0
        with pn.io.hold():
            self._sketch.param.update(floor=floor, grid=grid, bounds=_rows(np.r_[mid[0] - half, mid[0] + half,
                                                                                 mid[1] - half, mid[1] + half]))
            self._draw_cameras()
        self._draw_joints()

    @param.depends("selected", "camera", watch=True)
    def _draw_cameras(self) -> None:
        axes = self._axes()
        if axes is None:
            return
        frusta, names = [], []
        for cam in self.cameras:
            color = HIGHLIGHT if cam.name == self.camera else SELECTED if cam.name in self.selected else CAMERA
            pts = project(frustum_points(cam, self._depth), axes)
            width = 3 if color != CAMERA else 1.5
            frusta += [row + [color, width] for row in _rows(np.hstack([pts[[a for a, _ in _FRUSTUM]],
                                                                         pts[[b for _, b in _FRUSTUM]]]))]
            top = pts[np.argmax(pts[:, 1])]
            names.append(_rows(top) + [cam.name, color])
        # unchanged lists are not sent again (param compares them): a step that keeps the selection costs nothing
        self._sketch.show_rig(frusta, names)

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
        ends = _rows(np.hstack([flat[[a for a, _ in bones]], flat[[b for _, b in bones]]]).reshape(-1, 4))
        idx = np.flatnonzero(ok)
        self._sketch.show_pose(
            [row + [c] for row, c in zip(ends, side)],
            [row + [_side(names[i])] for row, i in zip(_rows(flat[idx]), idx)],
            f"3-D: {int(ok.sum())} of {len(joints)} joints lifted" if len(joints) else "3-D: no skeleton")

    @property
    def title(self) -> str:
        """The plot's title line (what the view shows, e.g. ``3-D: 17 of 18 joints lifted``)."""
        return self._sketch.title

    def drawn_bones(self) -> int:
        """How many bones the plot shows (for tests and status lines)."""
        return len(self._sketch.bones)
