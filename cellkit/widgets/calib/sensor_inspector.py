"""SensorInspector: a calibration's other sensors: the depth cameras of RGB-D cameras (ATOM's errors before
and after, the depth-plane error of every view) and the hand-eye result."""

from __future__ import annotations

import math

import numpy as np
import panel as pn
import param
from bokeh.models import ColumnDataSource, FactorRange, HoverTool, Legend
from bokeh.plotting import figure
from bokeh.transform import dodge
from panel.viewable import Viewer

from cellkit.core.calib.calibration import Calibration
from cellkit.core.sensors.handeye import robot_frames_in_world
from cellkit.io.calib.ros import StaticTransform
from cellkit.widgets._figures import on_document

BEFORE = "#b0b0b0"
AFTER = "#4a7bd0"
_VIEW_COLUMNS = ("view", "before_orthogonal_mm", "after_orthogonal_mm", "before_longitudinal_mm",
                 "after_longitudinal_mm")


def _fmt(value: float, digits: int = 2) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{round(value, digits) + 0.0:.{digits}f}"  # + 0.0: no "-0.000"


def _rpy_deg(R: np.ndarray, t: np.ndarray) -> tuple[float, float, float]:
    """R as roll, pitch, yaw in degrees: the same angles as the URDF joint of the ROS export."""
    return tuple(float(v) for v in np.degrees(StaticTransform("", "", np.asarray(R, float), np.asarray(t, float)).rpy))


def has_sensor_results(calibration: Calibration | None) -> bool:
    """True when ``calibration`` holds depth or hand-eye results (what this inspector shows)."""
    return calibration is not None and (bool(calibration.depth) or calibration.hand_eye is not None)


class SensorInspector(Viewer):
    """Per RGB-D camera, ATOM's depth errors under the device's extrinsics (before) and the fitted ones
    (after): orthogonal (depth points to the board plane) and longitudinal (limit points to the board's
    edge) RMS in mm, and depth-to-colour RMS in px; a bar pair per labelled view of one camera's
    depth-plane (orthogonal) error, to find the view that does not fit. Below, the hand-eye result: the
    camera in the flange (eye-in-hand) or robot base (eye-to-hand) frame, R as roll-pitch-yaw in degrees
    (URDF's fixed axes, as the ROS export writes it), t in mm and their 1 sigma, and the robot base in the
    rig's world where something places it (eye-to-hand: the camera's world pose; eye-in-hand: the result's
    ``base_in_world``).
    """

    calibration = param.ClassSelector(class_=Calibration, default=None, allow_None=True,
                                      doc="The calibration to show (None: nothing calibrated yet).")
    camera = param.String(default="", doc="The RGB-D camera whose views the chart shows ('' or an unknown "
                                          "name: the first with depth results).")

    def __init__(self, **params):
        self._views = ColumnDataSource({k: [] for k in _VIEW_COLUMNS})
        fig = figure(height=260, sizing_mode="stretch_width", x_range=FactorRange(), tools="",
                     toolbar_location=None, y_axis_label="orthogonal RMS, mm", title="depth-plane error per view")
        before = fig.vbar(x=dodge("view", -0.18, range=fig.x_range), top="before_orthogonal_mm", width=0.34,
                          source=self._views, fill_color=BEFORE, line_color=None)
        after = fig.vbar(x=dodge("view", 0.18, range=fig.x_range), top="after_orthogonal_mm", width=0.34,
                         source=self._views, fill_color=AFTER, line_color=None)
        fig.add_layout(Legend(items=[("device extrinsics", [before]), ("fitted", [after])],
                              location="top_right", orientation="horizontal"))
        fig.add_tools(HoverTool(tooltips=[("view", "@view"),
                                          ("orthogonal mm", "@before_orthogonal_mm{0.00} → @after_orthogonal_mm{0.00}"),
                                          ("longitudinal mm", "@before_longitudinal_mm{0.00} → "
                                                              "@after_longitudinal_mm{0.00}")]))
        fig.xaxis.major_label_orientation = 0.8
        fig.y_range.start = 0
        self._fig = fig
        self._chart = pn.pane.Bokeh(fig, sizing_mode="stretch_width")
        self._pick = pn.widgets.Select(label="camera", options=[], width=160, visible=False)
        self._depth = pn.pane.Markdown("", css_classes=["ck-depth-table"], sizing_mode="stretch_width")
        self._views_note = pn.pane.Markdown("", css_classes=["ck-depth-views"], sizing_mode="stretch_width")
        self._hand_eye = pn.pane.Markdown("", css_classes=["ck-hand-eye"], sizing_mode="stretch_width")
        self._stale = pn.pane.Alert("", alert_type="warning", visible=False, css_classes=["ck-sensor-stale"],
                                    sizing_mode="stretch_width")
        super().__init__(**params)
        self._pick.param.watch(self._on_pick, "value")
        self._layout = pn.Column(self._stale, self._depth, self._pick, self._views_note, self._chart, self._hand_eye,
                                 sizing_mode="stretch_width")
        self._render()

    def __panel__(self):
        return self._layout

    def _on_pick(self, event) -> None:
        if event.new and event.new != self.shown_camera:  # the user's choice, not _render's own
            self.camera = event.new

    # ---- what is shown, for code and tests ----
    @property
    def depth_rows(self) -> list[dict]:
        """One row per RGB-D camera and stage: camera, when ("before" / "after"), orthogonal_mm,
        longitudinal_mm, depth_to_colour_px, n_views, scale."""
        if self.calibration is None:
            return []
        return [dict(camera=r.camera, when=when, orthogonal_mm=e.orthogonal_mm, longitudinal_mm=e.longitudinal_mm,
                     depth_to_colour_px=e.depth_to_colour_px, n_views=r.n_views,
                     scale=1.0 if when == "before" else r.scale)
                for r in self.calibration.depth for when, e in (("before", r.before), ("after", r.after))]

    @property
    def shown_camera(self) -> str:
        """The RGB-D camera the chart shows ("" when the calibration has no depth results)."""
        names = [r.camera for r in self.calibration.depth] if self.calibration is not None else []
        return self.camera if self.camera in names else (names[0] if names else "")

    @property
    def view_rows(self) -> list[dict]:
        """The chart's bars, one dict per view of `shown_camera`: view, before / after orthogonal and
        longitudinal RMS, mm (empty when the file holds no per-view errors)."""
        data = self._views.data
        return [{k: data[k][i] for k in _VIEW_COLUMNS} for i in range(len(data["view"]))]

    @property
    def stale_notes(self) -> dict:
        """What is stale after a recalibration (`cellkit.io.sensors.sensor_refresh`): {"depth": {camera: note},
        "hand_eye": note}, each note saying what to run; empty when everything shown was fitted to this calibration."""
        if self.calibration is None:
            return {}
        return dict(self.calibration.metrics.get("stale_sensors") or {})

    @property
    def hand_eye_summary(self) -> dict | None:
        """camera, mode, frame ("flange" / "robot base"), rpy_deg (3,), t_mm (3,), rotation_std_deg (3,),
        translation_std_mm (3,), rms_px, n_views, and base_in_world: the robot base in the calibration's
        world ({rpy_deg, t_mm, source, rotation_std_deg, translation_std_mm (NaN: not computed)};
        eye-to-hand from the camera's world pose, eye-in-hand the stored ``base_in_world``; None where
        nothing links them); None without a hand-eye result."""
        h = None if self.calibration is None else self.calibration.hand_eye
        if h is None:
            return None
        base = robot_frames_in_world(self.calibration).get("base")
        source = ("the camera's world pose" if h.mode == "eye-to-hand" else
                  "the fixed board seen by the rig's cameras")
        unknown = ((math.nan,) * 3, (math.nan,) * 3)
        base_std = h.base_in_world_std if h.mode == "eye-in-hand" and h.base_in_world_std is not None else unknown
        return dict(camera=h.camera, mode=h.mode, frame="flange" if h.mode == "eye-in-hand" else "robot base",
                    rpy_deg=_rpy_deg(h.R, h.t), t_mm=tuple(float(v) for v in np.ravel(h.t)),
                    rotation_std_deg=tuple(h.rotation_std_deg), translation_std_mm=tuple(h.translation_std_mm),
                    rms_px=float(h.rms_px), n_views=int(h.n_views),
                    base_in_world=None if base is None else dict(
                        rpy_deg=_rpy_deg(*base), source=source, t_mm=tuple(float(v) for v in base[1]),
                        rotation_std_deg=base_std[0], translation_std_mm=base_std[1]))

    # ---- rendering ----
    def _view_data(self) -> dict:
        result = next((r for r in self.calibration.depth if r.camera == self.shown_camera), None) \
            if self.calibration is not None else None
        if result is None or not result.after.view_orthogonal_mm:
            return {k: [] for k in _VIEW_COLUMNS}
        n = len(result.after.view_orthogonal_mm)
        names = list(result.views) if len(result.views) == n else [f"view {i + 1}" for i in range(n)]
        nan = (float("nan"),) * n  # "before" per view may be missing alone (a hand-edited file)
        pick = lambda values: [float(v) for v in (values if len(values) == n else nan)]  # noqa: E731
        return dict(view=names, before_orthogonal_mm=pick(result.before.view_orthogonal_mm),
                    after_orthogonal_mm=pick(result.after.view_orthogonal_mm),
                    before_longitudinal_mm=pick(result.before.view_longitudinal_mm),
                    after_longitudinal_mm=pick(result.after.view_longitudinal_mm))

    @on_document
    def _draw_views(self) -> None:
        data = self._view_data()
        self._views.data = data
        self._fig.x_range.factors = list(data["view"])
        self._fig.title.text = f"{self.shown_camera}: depth-plane error per view"

    @param.depends("calibration", "camera", watch=True)
    def _render(self) -> None:
        calib = self.calibration
        names = [r.camera for r in calib.depth] if calib is not None else []
        self._pick.param.update(options=names, value=self.shown_camera or None, visible=len(names) > 1)
        self._depth.object = self._depth_text()
        data = self._view_data()
        self._draw_views()
        self._chart.visible = bool(data["view"])
        self._views_note.object = ("" if data["view"] or not names else
                                   f"{self.shown_camera}: this calibration holds no per-view depth errors "
                                   "(run `cellkit depth` again to record them).")
        self._hand_eye.object = self._hand_eye_text()
        notes = self.stale_notes
        lines = [f"- **depth {camera}** is stale: {note}" for camera, note in (notes.get("depth") or {}).items()]
        if notes.get("hand_eye"):
            lines.append(f"- **hand-eye** is stale: {notes['hand_eye']}")
        self._stale.param.update(object="Recalibrated since these were fitted:\n\n" + "\n".join(lines) if lines else "",
                                 visible=bool(lines))

    def _depth_text(self) -> str:
        if self.calibration is None:
            return "Calibrate to see the depth and hand-eye results."
        if not self.calibration.depth:
            return "No depth cameras in this calibration (`cellkit depth` adds them)."
        lines = ["**Depth cameras** (x_depth = R x_colour + t; errors as ATOM reports them, RMS)", "",
                 "| camera | extrinsics | orthogonal mm | longitudinal mm | depth-colour px | views | scale |",
                 "|---|---|---|---|---|---|---|"]
        stale = self.stale_notes.get("depth") or {}
        for r in self.depth_rows:
            lines.append(f"| {r['camera']}{' ⚠ stale' if r['camera'] in stale else ''} | {'device' if r['when'] == 'before' else 'fitted'} | "
                         f"{_fmt(r['orthogonal_mm'])} | {_fmt(r['longitudinal_mm'])} | "
                         f"{_fmt(r['depth_to_colour_px'])} | {r['n_views']} | {_fmt(r['scale'], 5)} |")
        return "\n".join(lines)

    def _hand_eye_text(self) -> str:
        s = self.hand_eye_summary
        if s is None:
            return "No hand-eye result in this calibration (`cellkit handeye` adds one)."
        axis = s["frame"].split()[-1]
        lines = [
            f"**Hand-eye**{' ⚠ stale' if self.stale_notes.get('hand_eye') else ''} ({s['mode']}): camera {s['camera']} in the {s['frame']} frame, x_{axis} = R x_cam + t; "
            f"{s['n_views']} views, reprojection RMS {_fmt(s['rms_px'], 3)} px", "",
            "| | x | y | z | 1 sigma |", "|---|---|---|---|---|",
            f"| R as roll pitch yaw, deg | {' | '.join(_fmt(v, 3) for v in s['rpy_deg'])} | "
            f"{_sigma(s['rotation_std_deg'], 3)} (about the camera's axes) |",
            f"| t, mm | {' | '.join(_fmt(v, 2) for v in s['t_mm'])} | {_sigma(s['translation_std_mm'], 2)} |"]
        base = s["base_in_world"]
        if base is None:
            lines += ["", "Robot base not placed in the rig's world: no rig camera saw the board of the hand-eye "
                          "captures (the ROS export's root is then base_link)."]
        else:
            lines += [f"| robot base in world: R as roll pitch yaw, deg | "
                      f"{' | '.join(_fmt(v, 3) for v in base['rpy_deg'])} | "
                      f"{_sigma(base['rotation_std_deg'], 3)} (about the world's axes) |",
                      f"| robot base in world: t, mm | {' | '.join(_fmt(v, 2) for v in base['t_mm'])} | "
                      f"{_sigma(base['translation_std_mm'], 2)} |",
                      "", f"Robot base in the rig's world: x_world = R x_base + t, from {base['source']}."]
        return "\n".join(lines)


def _sigma(values, digits: int) -> str:
    """Three 1-sigma values, or "not computed" when none is known."""
    if not any(v is not None and math.isfinite(v) for v in values):
        return "not computed"
    return " ".join(_fmt(v, digits) for v in values)
