"""UncertaintyTable: per-camera standard deviations of a calibration and its warnings, naming cameras."""

from __future__ import annotations

import math

import numpy as np
import panel as pn
import param
from panel.viewable import Viewer

from cellkit.core.calib.calibration import Calibration


def _number(value: float, digits: int) -> str:
    """A std for the table: NaN is a parameter held fixed, inf one the views do not determine."""
    if math.isnan(value):
        return "fixed"
    if math.isinf(value):
        return "undetermined"
    return f"{value:.{digits}f}"


class UncertaintyTable(Viewer):
    """How well a calibration pins each camera (1-sigma, from the bundle adjustment's covariance) and
    what the calibration warns about.

    One row per camera: focal lengths fx, fy in percent of their value, the orientation (the largest
    of the std about the camera's own x, y, z axes, degrees) and the camera centre (length of its std
    vector, mm), and the camera's RMS. Below, every warning of ``metrics["warnings"]``, each with the
    camera it concerns.
    """

    calibration = param.ClassSelector(class_=Calibration, default=None, allow_None=True,
                                      doc="The calibration to show (None: nothing calibrated yet).")

    def __init__(self, **params):
        super().__init__(**params)
        self._table = pn.pane.Markdown("", css_classes=["ck-std-table"], sizing_mode="stretch_width")
        self._warnings = pn.pane.Markdown("", css_classes=["ck-warnings"], sizing_mode="stretch_width")
        self._layout = pn.Column(self._warnings, self._table, sizing_mode="stretch_width")
        self._render()

    def __panel__(self):
        return self._layout

    @property
    def rows(self) -> list[dict]:
        """The table's rows: camera, fx_pct, fy_pct, rotation_deg, center_mm, rms_px (NaN where unknown)."""
        calib = self.calibration
        if calib is None:
            return []
        out = []
        for cam in calib.cameras:
            std = cam.std
            if std is None:
                fx = fy = rot = centre = float("nan")
            else:
                fx, fy = 100.0 * std.fx / cam.K[0, 0], 100.0 * std.fy / cam.K[1, 1]
                rot = float(np.max(std.rotation_deg)) if not np.isnan(std.rotation_deg).all() else float("nan")
                centre = float(np.linalg.norm(std.center_mm))
            out.append(dict(camera=cam.name, fx_pct=fx, fy_pct=fy, rotation_deg=rot, center_mm=centre,
                            rms_px=float(cam.rms_px)))
        return out

    @property
    def warnings(self) -> list[str]:
        """Each warning as shown: ``camera: message`` (``rig: message`` for the rig as a whole)."""
        if self.calibration is None:
            return []
        return [f"{w.get('camera') or 'rig'}: {w['message']}" for w in self.calibration.metrics.get("warnings", ())]

    @param.depends("calibration", watch=True)
    def _render(self) -> None:
        calib = self.calibration
        if calib is None:
            self._table.object, self._warnings.object = "Calibrate to see how well each camera is determined.", ""
            return
        lines = ["| camera | fx std % | fy std % | rotation std deg | centre std mm | RMS px |",
                 "|---|---|---|---|---|---|"]
        for r in self.rows:
            lines.append(f"| {r['camera']} | {_number(r['fx_pct'], 3)} | {_number(r['fy_pct'], 3)} | "
                         f"{_number(r['rotation_deg'], 3)} | {_number(r['center_mm'], 2)} | "
                         f"{_number(r['rms_px'], 3)} |")
        if all(c.std is None for c in calib.cameras):
            lines.append("\n(no covariance for this calibration: the particle swarm and imported files have none)")
        else:
            lines.append("\n1 sigma from the bundle adjustment's covariance, the reference camera's pose held fixed.")
        self._table.object = "\n".join(lines)
        shown = self.warnings
        self._warnings.object = ("**⚠ Warnings**\n\n" + "\n".join(f"- {w}" for w in shown)) if shown else \
            "No warnings."
