"""RigView3D: the calibrated cameras as named frustums over the floor of the board cloud, and the board
poses, in 3-D (pyvista through vtk.js).

Every actor is opaque. A translucent one makes vtk.js render through its order-independent translucency
pass, whose framebuffer Panel 1.9's VTK pane first sizes before the page is laid out: each draw call of
that first render warns "GL_INVALID_FRAMEBUFFER_OPERATION: glDrawArrays: Framebuffer is incomplete:
Attachment has zero size" (Chromium stops at 256 per WebGL context, and the pane makes a new context on
every `synchronize`, i.e. every highlight). So boards and floor are outlines, and what was faded is a
lighter colour.
"""

from __future__ import annotations

import os

import numpy as np
import panel as pn
import param
from panel.viewable import Viewer

from cellkit.core.calib.calibration import Calibration
from cellkit.core.sensors.handeye import flange_poses_in_world, robot_frames_in_world
from cellkit.widgets._rig_geometry import (board_outline, convex_footprint, floor_rectangle, frustum_depth,
                                           frustum_points, nice_step, rig_up, view_axes)

# Headless machines have no X server: VTK renders off screen through EGL (Mesa llvmpipe).
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

__all__ = ["RigView3D", "board_outline", "frustum_points"]

SELECTED = "#e0562a"
CAMERA = "#4a7bd0"
BOARD = "#7a7a7a"
GRID = "#9c8c66"
ROBOT = "#444444"
ROBOT_LINK = "#a2a2a2"  # ROBOT at half strength over white
FLOOR_GRID = "#c4baa3"  # GRID at 0.6 over white
AXIS_COLORS = ("#d03030", "#30a030", "#3050d0")  # a robot frame's x, y, z
ROBOT_LABELS = {"base": "robot base", "flange": "flange"}
CAPTURE_TRIAD = 0.5  # length of the flange's triads at the hand-eye captures / frustum depth
LABEL_SIZE = 0.7  # height of a camera's name / frustum depth
LABEL_GAP = 0.15  # space between the top of a frustum and the bottom of its camera's name / frustum depth
ELEVATION_DEG = 40.0  # the first view looks down on the rig from this far above its floor
ZOOM = 1.5  # nearer than the bounding sphere that reset_camera fits: the rig fills the view
_FRUSTUM_LINES = np.array([2, 0, 1, 2, 0, 2, 2, 0, 3, 2, 0, 4, 2, 1, 2, 2, 2, 3, 2, 3, 4, 2, 4, 1])


class RigView3D(Viewer):
    """Cameras as frustums scaled to the camera spacing, each named by a 3-D label facing the first view
    (the selected camera highlighted), every board pose of the calibration as its outline, and the outline
    of a floor with a grid under the board cloud (under the cameras when no board pose is known)."""

    calibration = param.ClassSelector(class_=Calibration, doc="The calibrated rig.")
    board_R = param.Array(default=None, allow_None=True, doc="Board -> world rotations (S, 3, 3); NaN unused.")
    board_t = param.Array(default=None, allow_None=True, doc="Board -> world translations (S, 3), mm.")
    camera = param.String(default="", doc="The highlighted camera.")
    frustum_mm = param.Number(default=0.0, bounds=(0, None), doc=(
        "Frustum depth, mm (0: 18 % of the median distance from a camera to its nearest neighbour)."))
    height = param.Integer(default=420, doc="Height of the 3-D view, px.")

    def __init__(self, **params):
        import pyvista as pv

        pv.OFF_SCREEN = True
        super().__init__(**params)
        self._plotter = pv.Plotter(off_screen=True, window_size=(640, self.height))
        self._plotter.set_background("white")
        # No orientation widget: Panel 1.9 rebuilds the vtk.js render window on every synchronize (the
        # highlight, a new run) and leaves the old widget observing resizes of a deleted window, an
        # uncaught error on the page at the next resize. The floor and the names orient the view instead.
        self._pane = pn.pane.VTK(self._plotter.ren_win, orientation_widget=False, sizing_mode="stretch_width",
                                 height=self.height, enable_keybindings=False)
        self._note = pn.pane.Markdown("", css_classes=["ck-rig-note"])
        self._summary = ""
        self._layout = pn.Column(self._note, self._pane, sizing_mode="stretch_width")
        self._build()

    def __panel__(self):
        return self._layout

    @property
    def actor_names(self) -> list[str]:
        """Names of the scene's actors: ``camera:<name>`` (frustum), ``apex:<name>``, ``label:<name>``
        (the 3-D name), ``board:<set>``, ``floor`` and ``floor:grid``; with a hand-eye result
        ``robot:<base|flange>:<x|y|z>`` (axis lines, origin first), ``label:robot:<base|flange>``, with
        both ``robot:link`` (base to flange), and with recorded flange poses ``robot:captures:<x|y|z>``
        (one line per capture, origin first)."""
        return sorted(self._plotter.actors)

    def actor_color(self, name: str) -> tuple[float, float, float]:
        """RGB (0-1) of an actor, e.g. ``camera:C1``."""
        return tuple(self._plotter.actors[name].GetProperty().GetColor())

    def actor_points(self, name: str) -> np.ndarray:
        """World points (n, 3), mm, of an actor's mesh, e.g. the 5 of ``camera:C1`` (apex first)."""
        return np.asarray(self._plotter.actors[name].GetMapper().GetInput().points, dtype=float)

    def label_text(self, name: str) -> str:
        """The text a ``label:<camera>`` actor spells (kept with its mesh)."""
        return str(self._plotter.actors[name].GetMapper().GetInput().field_data["text"][0])

    def _depth(self) -> float:
        if self.frustum_mm > 0:
            return self.frustum_mm
        board = self.calibration.board
        fallback = 8.0 * board.square_mm if board is not None else 200.0
        return frustum_depth(np.array([c.center for c in self.calibration.cameras]), fallback_mm=fallback)

    def _board_poses(self) -> list[tuple[int, np.ndarray, np.ndarray]]:
        if self.board_R is None or self.board_t is None:
            return []
        return [(s, R, t) for s, (R, t) in enumerate(zip(np.asarray(self.board_R), np.asarray(self.board_t)))
                if np.isfinite(R).all() and np.isfinite(t).all()]

    @param.depends("calibration", "board_R", "board_t", "frustum_mm", watch=True)
    def _build(self) -> None:
        import pyvista as pv

        self._plotter.clear_actors()
        calib = self.calibration
        if calib is None:
            self._note.object = "No calibration yet: calibrate to see the rig."
            self._pane.synchronize()
            return
        depth = self._depth()
        centers = np.array([c.center for c in calib.cameras])
        up = rig_up(np.array([c.R for c in calib.cameras]))
        poses = self._board_poses()
        board_pts = [board_outline(calib.board, R, t) if calib.board is not None else t[None] for _, R, t in poses]
        for s, quad in zip((p[0] for p in poses), board_pts):
            if len(quad) == 4:
                self._plotter.add_mesh(pv.PolyData(quad, faces=np.array([4, 0, 1, 2, 3])), color=BOARD,
                                       style="wireframe", line_width=1.5, name=f"board:{s}")
        grid = self._add_floor(np.vstack(board_pts) if board_pts else None, centers, up)
        scene = np.vstack([centers, *board_pts])
        toward_eye = self._toward_eye(scene.mean(axis=0), up)
        axes = view_axes(up, toward_eye)
        for cam in calib.cameras:
            color = SELECTED if cam.name == self.camera else CAMERA
            pts = frustum_points(cam, depth)
            self._plotter.add_mesh(pv.PolyData(pts, lines=_FRUSTUM_LINES), color=color, line_width=3,
                                   name=f"camera:{cam.name}")
            self._plotter.add_mesh(pv.Sphere(radius=depth * 0.07, center=pts[0]), color=color,
                                   name=f"apex:{cam.name}")
            # Above the frustum as the first view shows it (the screen's up), so the two never overlap there.
            lift = max(float(((pts - pts[0]) @ axes[:, 1]).max()), 0.0) + depth * (LABEL_GAP + LABEL_SIZE / 2)
            self._plotter.add_mesh(_label_mesh(cam.name, depth * LABEL_SIZE, axes, pts[0] + lift * axes[:, 1]),
                                   color=color, name=f"label:{cam.name}")
        robot = self._add_robot(depth, axes)
        self._plotter.view_vector(toward_eye, viewup=up)
        self._plotter.reset_camera()
        self._plotter.camera.Dolly(ZOOM)  # (not Zoom: Panel sends vtk.js no view angle, only the position)
        self._plotter.renderer.ResetCameraClippingRange()
        self._summary = (f"{len(calib.cameras)} cameras ({', '.join(calib.names)}), {len(poses)} board poses · "
                         f"reference **{calib.reference}** · frustum depth {depth:.0f} mm"
                         + (f" · floor grid {grid:.0f} mm" if grid else "") + robot)
        self._show_note()
        self._pane.synchronize()

    def _add_robot(self, depth: float, axes: np.ndarray) -> str:
        """The robot frames the hand-eye result places (`robot_frames_in_world`) as axis triads (x red,
        y green, z blue, ``depth`` long), each named below it, and a straight grey line from the
        base to the flange (where they link, not the arm's links); smaller triads where the flange was at
        the hand-eye captures (when recorded and the base is placed); returns the note's part on them."""
        import pyvista as pv

        h = self.calibration.hand_eye
        frames = robot_frames_in_world(self.calibration)
        for name, (R, t) in frames.items():
            for letter, axis, color in zip("xyz", R.T, AXIS_COLORS):
                self._plotter.add_mesh(pv.Line(t, t + axis * depth), color=color, line_width=4,
                                       name=f"robot:{name}:{letter}")
            # Below the triad as the first view shows it, so the name never crosses its axes there.
            size = depth * LABEL_SIZE * 0.7
            drop = max(float(-(R.T * depth @ axes[:, 1]).min()), 0.0) + depth * LABEL_GAP + size / 2
            self._plotter.add_mesh(_label_mesh(ROBOT_LABELS[name], size, axes, t - drop * axes[:, 1]),
                                   color=ROBOT, name=f"label:robot:{name}")
        if len(frames) == 2:
            self._plotter.add_mesh(pv.Line(frames["base"][1], frames["flange"][1]), color=ROBOT_LINK,
                                   line_width=1, name="robot:link")
        captures = flange_poses_in_world(self.calibration)
        if captures is not None and len(captures[1]):  # one actor per axis: a few vtk.js actors, not 3 per capture
            R_all, t_all = captures
            n = len(t_all)
            lines = np.c_[np.full(n, 2), np.arange(0, 2 * n, 2), np.arange(1, 2 * n, 2)].ravel()
            for k, (letter, color) in enumerate(zip("xyz", AXIS_COLORS)):
                ends = np.stack([t_all, t_all + R_all[:, :, k] * depth * CAPTURE_TRIAD], axis=1).reshape(-1, 3)
                self._plotter.add_mesh(pv.PolyData(ends, lines=lines), color=_faded(color, 0.6), line_width=2,
                                       name=f"robot:captures:{letter}")
        if not frames:
            return ""
        at = f", the flange at its {len(captures[1])} captures" if captures is not None and len(captures[1]) else ""
        if h.mode == "eye-to-hand":
            return f" · robot base ({h.camera} eye-to-hand){at}"
        flange = f"flange where {h.camera} stands ({h.camera} eye-in-hand)"
        if "base" in frames:
            return f" · robot base and {flange}{at}"
        return f" · robot {flange}, base not placed in this world"

    def _toward_eye(self, middle: np.ndarray, up: np.ndarray) -> np.ndarray:
        """Unit direction from the scene's middle to the first view's eye: from behind the reference
        camera (it sits nearest, the rig spread out beyond it), ``ELEVATION_DEG`` above the floor."""
        ref = next((c for c in self.calibration.cameras if c.name == self.calibration.reference),
                   self.calibration.cameras[0])
        for side in (ref.center - middle, -ref.R[2], np.eye(3)[np.argmin(np.abs(up))]):
            flat = side - np.dot(side, up) * up
            if np.linalg.norm(flat) > 1e-6 * max(np.linalg.norm(side), 1e-12):
                break
        flat /= np.linalg.norm(flat)
        el = np.radians(ELEVATION_DEG)
        return np.cos(el) * flat + np.sin(el) * up

    def _add_floor(self, board_pts: np.ndarray | None, centers: np.ndarray, up: np.ndarray) -> float:
        """The floor under the board cloud (a rectangle with a round-numbered grid; returns its step, mm),
        or under the cameras (their convex footprint; returns 0)."""
        import pyvista as pv

        if board_pts is None:
            if len(centers) < 3:
                return 0.0
            ring = convex_footprint(centers, up)
            if len(ring) >= 3:
                self._plotter.add_mesh(pv.PolyData(ring, faces=np.r_[len(ring), np.arange(len(ring))]),
                                       color=GRID, style="wireframe", line_width=1.5, name="floor")
            return 0.0
        quad = floor_rectangle(board_pts, up)
        self._plotter.add_mesh(pv.PolyData(quad, faces=np.array([4, 0, 1, 2, 3])), color=GRID, style="wireframe",
                               line_width=1.5, name="floor")
        a, b = quad[1] - quad[0], quad[3] - quad[0]
        step = nice_step(max(np.linalg.norm(a), np.linalg.norm(b)))
        segments = [(quad[0] + f * a, quad[0] + f * a + b) for f in _ticks(np.linalg.norm(a), step)]
        segments += [(quad[0] + f * b, quad[0] + f * b + a) for f in _ticks(np.linalg.norm(b), step)]
        pts = np.array(segments).reshape(-1, 3)
        lines = np.c_[np.full(len(segments), 2), np.arange(0, len(pts), 2), np.arange(1, len(pts), 2)].ravel()
        self._plotter.add_mesh(pv.PolyData(pts, lines=lines), color=FLOOR_GRID, line_width=1,
                               name="floor:grid")
        return step

    def _show_note(self) -> None:
        self._note.object = f"{self._summary} · highlighted **{self.camera or '-'}**"

    @param.depends("camera", watch=True)
    def _highlight(self) -> None:
        if self.calibration is None:
            return
        for cam in self.calibration.cameras:
            for kind in ("camera", "apex", "label"):
                actor = self._plotter.actors.get(f"{kind}:{cam.name}")
                if actor is not None:
                    actor.GetProperty().SetColor(_rgb(SELECTED if cam.name == self.camera else CAMERA))
        self._show_note()
        self._pane.synchronize()


def _ticks(length: float, step: float) -> np.ndarray:
    """Fractions (0-1) of a side of ``length`` at both ends and every ``step`` from its middle."""
    half = np.arange(step, length / 2, step) if step > 0 else np.array([])
    return np.unique(np.r_[0.0, 1.0, 0.5, 0.5 - half / length, 0.5 + half / length])


def _label_mesh(text: str, height: float, axes: np.ndarray, center: np.ndarray):
    """``text`` as a 3-D mesh ``height`` mm tall (cap height), centred on ``center``, laid in the plane
    of ``axes``' first two columns (reading along the first); the text is kept in its field data."""
    import pyvista as pv

    mesh = pv.Text3D(text, depth=0.08)
    cap = pv.Text3D("C", depth=0.08).bounds
    scale = height / (cap[3] - cap[2])
    pts = (np.asarray(mesh.points, dtype=float) - np.asarray(mesh.center)) * scale
    mesh.points = pts @ axes.T + center
    mesh.field_data["text"] = np.array([text])
    return mesh


def _faded(hex_color: str, alpha: float) -> str:
    """``hex_color`` drawn at ``alpha`` over the white background, as an opaque colour."""
    rgb = np.array(_rgb(hex_color)) * alpha + (1.0 - alpha)
    return "#" + "".join(f"{round(255 * c):02x}" for c in rgb)


def _rgb(hex_color: str) -> tuple[float, float, float]:
    h = hex_color.lstrip("#")
    return tuple(int(h[i:i + 2], 16) / 255.0 for i in (0, 2, 4))
