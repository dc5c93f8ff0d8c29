"""A rig session's RGB-D cameras in the rig's bundle adjustment: the depth rows `calibrate_rig(point_sensors=...)` adds,
and the `DepthResult` of each camera after it."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from cellkit.core.geometry import compose


@dataclass
class RigDepth:
    """The RGB-D cameras of one session for one rig calibration.

    Call it as ``point_sensors`` of `cellkit.core.calib.pipeline.calibrate_rig` (it labels the depth frames of every
    set under the colour solution it is given, fits each depth camera with those poses held to start from, and
    returns the depth rows); then `results` turns the run's sensor fits into `DepthResult` s.

    Attributes
    ----------
    session : Session
    board : Board
    detections : SessionDetections
        Their sets must be the observations' sets (the default of `build_observations`).
    fit_scale : bool
    failures : dict of str -> list of str
        Per camera, the depth frames where the board was not found (after a call).
    """

    session: object
    board: object
    detections: object
    fit_scale: bool = True
    failures: dict = field(default_factory=dict)
    _views: list = field(default_factory=list)

    def __call__(self, cameras, board_R: np.ndarray, board_t: np.ndarray) -> list:
        from cellkit.core.sensors.depth_joint import depth_point_sensor
        from cellkit.io.sensors.depth import match_depth_frames, read_depth_cameras
        from cellkit.io.sensors.depth_session import label_and_fit

        names = list(self.detections.cameras)
        sensors, self._views, self.failures = [], [], {}
        for depth_camera in read_depth_cameras(self.session):
            if depth_camera.camera not in names:
                continue
            c = names.index(depth_camera.camera)
            colour = cameras[c]
            nominal = depth_camera.intrinsics or dataclasses.replace(colour, R=np.eye(3), t=np.zeros(3))
            frame_of = self.detections.sets[:, c]
            sets = np.flatnonzero((frame_of >= 0) & np.isfinite(board_t).all(axis=1))
            times = np.array([self.detections.frames[depth_camera.camera][frame_of[s]].time_ms for s in sets])
            match = match_depth_frames(depth_camera, times, self.session.sync_tolerance_ms) if len(sets) else []
            frames = [(depth_camera.frames[k][1], *compose(colour.R, colour.t, board_R[s], board_t[s]), s)
                      for s, k in zip(sets, match) if k >= 0]
            labels, R_b, t_b, failures, used, fitted = label_and_fit(frames, depth_camera, nominal, self.board,
                                                                     self.fit_scale)
            self.failures[depth_camera.camera] = failures
            if fitted is None:  # fewer than three views: this camera stays out (its failures say why)
                continue
            R, t, scale, _ = fitted
            used_sets = [u[3] for u in used]
            sensors.append(depth_point_sensor(c, labels, used_sets, R_b, t_b, self.board, depth_camera.margin_mm,
                                              dataclasses.replace(nominal, R=R, t=t), scale, depth_camera.noise,
                                              fit_scale=self.fit_scale, name=depth_camera.camera))
            self._views.append((depth_camera, c, nominal, labels, np.array(used_sets), tuple(u[0].name for u in used)))
        return sensors

    def results(self, fits, cameras, board_R: np.ndarray, board_t: np.ndarray) -> tuple:
        """`DepthResult` per depth camera from the run's sensor fits (`CalibrationRun.sensors`, in the order this
        returned them), its cameras and board -> world poses; ATOM's errors under the run's board poses."""
        from cellkit.core.sensors.depth_fit import DepthResult, depth_errors

        out = []
        for fit, (depth_camera, c, nominal, labels, sets, views) in zip(fits, self._views):
            colour = cameras[c]
            R_b, t_b = colour.R @ board_R[sets], board_t[sets] @ colour.R.T + colour.t  # board -> colour
            score = lambda R_, t_, s_: depth_errors(labels, R_b, t_b, self.board, depth_camera.margin_mm,  # noqa: E731
                                                    colour, R_, t_, s_)
            out.append(DepthResult(depth_camera.camera, dataclasses.replace(nominal, R=fit.R, t=fit.t), nominal.R,
                                   nominal.t, fit.scale, depth_camera.aligned, score(nominal.R, nominal.t, 1.0),
                                   score(fit.R, fit.t, fit.scale), len(labels), tuple(fit.std[:3]),
                                   tuple(fit.std[3:6]), float(fit.std[6]), views))
        return tuple(out)
