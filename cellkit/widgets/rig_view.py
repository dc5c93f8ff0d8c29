"""RigView3D: the calibrated cameras as frustums and the board poses in 3-D (pyvista through vtk.js)."""

from __future__ import annotations

import os

import numpy as np
import panel as pn
import param
from panel.viewable import Viewer

from cellkit.core.calib.calibration import Calibration

# Headless machines have no X server: VTK renders off screen through EGL (Mesa llvmpipe).
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

SELECTED = "#e0562a"
CAMERA = "#4a7bd0"
BOARD = "#7a7a7a"


def frustum_points(camera, depth_mm: float) -> np.ndarray:
    """World coordinates (5, 3), mm, of a camera centre and its image corners pushed to ``depth_mm``."""
    w, h = camera.image_size
    pix = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    rays = np.linalg.solve(camera.K, np.c_[pix, np.ones(4)].T).T  # z = 1 in the camera frame
    cam_pts = np.vstack([np.zeros(3), rays * depth_mm])
    return (cam_pts - camera.t) @ camera.R  # R^T (x_cam - t), row-wise


def board_outline(board, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World corners (4, 3), mm, of the board's outer squares for a board -> world pose."""
    s = board.square_mm
    corners = np.array([[-s, -s, 0], [board.cols * s, -s, 0], [board.cols * s, board.rows * s, 0],
                        [-s, board.rows * s, 0]])
    return corners @ R.T + t


class RigView3D(Viewer):
    """Cameras as frustums (the selected one highlighted) and every board pose of the calibration."""

    calibration = param.ClassSelector(class_=Calibration, doc="The calibrated rig.")
    board_R = param.Array(default=None, allow_None=True, doc="Board -> world rotations (S, 3, 3); NaN unused.")
    board_t = param.Array(default=None, allow_None=True, doc="Board -> world translations (S, 3), mm.")
    camera = param.String(default="", doc="The highlighted camera.")
    frustum_mm = param.Number(default=0.0, bounds=(0, None), doc="Frustum depth, mm (0: a third of the rig size).")
    height = param.Integer(default=420, doc="Height of the 3-D view, px.")

    def __init__(self, **params):
        import pyvista as pv

        pv.OFF_SCREEN = True
        super().__init__(**params)
        self._plotter = pv.Plotter(off_screen=True, window_size=(640, self.height))
        self._plotter.set_background("white")
        self._pane = pn.pane.VTK(self._plotter.ren_win, orientation_widget=True, sizing_mode="stretch_width",
                                 height=self.height, enable_keybindings=False)
        self._note = pn.pane.Markdown("", css_classes=["ck-rig-note"])
        self._layout = pn.Column(self._note, self._pane, sizing_mode="stretch_width")
        self._build()

    def __panel__(self):
        return self._layout

    @property
    def actor_names(self) -> list[str]:
        """Names of the scene's actors: ``camera:<name>``, ``label:<name>``, ``board:<set>``."""
        return sorted(self._plotter.actors)

    def actor_color(self, name: str) -> tuple[float, float, float]:
        """RGB (0-1) of an actor, e.g. ``camera:C1``."""
        return tuple(self._plotter.actors[name].GetProperty().GetColor())

    def _depth(self) -> float:
        if self.frustum_mm > 0:
            return self.frustum_mm
        centers = np.array([c.center for c in self.calibration.cameras])
        span = float(np.ptp(centers, axis=0).max()) if len(centers) > 1 else 0.0
        return max(span / 3.0, 4.0 * self.calibration.board.square_mm, 1.0)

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
        for cam in calib.cameras:
            pts = frustum_points(cam, depth)
            lines = np.array([2, 0, 1, 2, 0, 2, 2, 0, 3, 2, 0, 4, 2, 1, 2, 2, 2, 3, 2, 3, 4, 2, 4, 1])
            mesh = pv.PolyData(pts, lines=lines)
            color = SELECTED if cam.name == self.camera else CAMERA
            self._plotter.add_mesh(mesh, color=color, line_width=3, name=f"camera:{cam.name}")
            self._plotter.add_mesh(pv.Sphere(radius=depth * 0.06, center=pts[0]), color=color,
                                   name=f"label:{cam.name}")
        n_boards = 0
        if self.board_R is not None and self.board_t is not None:
            for s, (R, t) in enumerate(zip(np.asarray(self.board_R), np.asarray(self.board_t))):
                if not (np.isfinite(R).all() and np.isfinite(t).all()):
                    continue
                quad = pv.PolyData(board_outline(calib.board, R, t), faces=np.array([4, 0, 1, 2, 3]))
                self._plotter.add_mesh(quad, color=BOARD, opacity=0.35, show_edges=True, name=f"board:{s}")
                n_boards += 1
        # Look obliquely from above the rig (cameras use y down, so "up" is -y).
        self._plotter.view_vector((0.8, -1.2, -1.0), viewup=(0.0, -1.0, 0.0))
        self._plotter.reset_camera()
        self._note.object = (f"{len(calib.cameras)} cameras, {n_boards} board poses · reference "
                             f"**{calib.reference}** · highlighted **{self.camera or '-'}**")
        self._pane.synchronize()

    @param.depends("camera", watch=True)
    def _highlight(self) -> None:
        if self.calibration is None:
            return
        for cam in self.calibration.cameras:
            for kind in ("camera", "label"):
                actor = self._plotter.actors.get(f"{kind}:{cam.name}")
                if actor is not None:
                    actor.GetProperty().SetColor(_rgb(SELECTED if cam.name == self.camera else CAMERA))
        self._note.object = self._note.object.rsplit("highlighted", 1)[0] + f"highlighted **{self.camera or '-'}**"
        self._pane.synchronize()


def _rgb(hex_color: str) -> tuple[float, float, float]:
    h = hex_color.lstrip("#")
    return tuple(int(h[i:i + 2], 16) / 255.0 for i in (0, 2, 4))
