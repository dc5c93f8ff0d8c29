"""After a recalibration of the colour cameras, the other sensors' results: re-run where cheap, else kept and marked stale.

A depth result is fitted against its colour camera's intrinsics, a hand-eye result against the camera's intrinsics
and the board it saw: a new colour calibration invalidates both. The review app must not drop them silently, so
`refresh_sensors` re-runs the depth calibration of every RGB-D camera whose depth frames are in the session (a second
or so a camera), and keeps what it cannot re-run (a hand-eye result needs the robot's poses, which the session does
not hold; a depth camera whose frames are gone or whose board is no longer found) with a note saying it is stale and
what to run. A result whose camera is unchanged (`cellkit.core.sensors.carry_forward`: the lens within half a
pixel over its image and, for a robot base placed in the world, the rig within 0.1 deg / 1 mm) is carried as it
is, not stale. The notes live in the calibration's ``metrics["stale_sensors"]``: ``{"depth": {camera: note},
"hand_eye": note}`` (absent when nothing is stale).
"""

from __future__ import annotations

import dataclasses

from cellkit.core.calib.calibration import Calibration
from cellkit.core.errors import CellkitError
from cellkit.core.calib.report import STALE_KEY
from cellkit.core.sensors.carry_forward import hand_eye_change, lens_change
_EXPORT_HINT = " (CALIB: the review app's Export, format cellkit, writes it)"


def refresh_sensors(calibration: Calibration, previous: Calibration | None, session, board, detections, *,
                    made_by: str = "an earlier calibration", depth_pass: str = "joint",
                    rerun_depth: bool = True, written_to: str | None = None) -> Calibration:
    """``calibration`` (new, colour only) with the depth and hand-eye results of ``previous`` re-run or carried as stale.

    Parameters
    ----------
    calibration : Calibration
        The new calibration (its own depth results, from the rig's refinement, are kept).
    previous : Calibration or None
        The calibration it replaces (its ``depth`` and ``hand_eye`` are what would otherwise be lost).
    session : Session
    board : Board
    detections : SessionDetections
        The session's colour detections.
    made_by : str
        What ``previous`` was, for the notes (e.g. "run 3", "calibration.json").
    depth_pass : {"joint", "second_stage"}
        How depth is re-run (`cellkit.io.sensors.depth_session.calibrate_depth_camera`).
    rerun_depth : bool
        False: no depth camera is re-run (``cellkit calibrate --depth-pass off``); earlier results are carried.
    written_to : str, optional
        The file the new calibration is written to, named in the notes' commands (default: CALIB, the
        review app's export).

    Returns
    -------
    Calibration
        With ``depth`` (re-run results, then carried stale ones), ``hand_eye`` (carried) and the notes in
        ``metrics["stale_sensors"]``.
    """
    from cellkit.io.sensors.depth import read_depth_cameras
    from cellkit.io.sensors.depth_session import calibrate_depth_camera

    calib = written_to or "CALIB"
    hint = "" if written_to else _EXPORT_HINT
    fresh = {r.camera for r in calibration.depth}  # fitted with this calibration (`RigDepth`): kept as they are
    old_depth = {r.camera: r for r in (previous.depth if previous is not None else ()) if r.camera not in fresh}
    # a result already stale keeps the note that says where it came from
    old_notes = dict((previous.metrics.get(STALE_KEY) or {}) if previous is not None else {})
    depth, stale_depth = list(calibration.depth), {}
    try:
        depth_cameras = read_depth_cameras(session) if rerun_depth else ()
    except CellkitError as exc:  # a broken [depth] section: what was fitted before stays, marked
        depth_cameras, reason = (), f"the session's depth setup cannot be read ({exc})"
    else:
        reason = "the session has no depth frames for it" if rerun_depth else "depth was not re-run (--depth-pass off)"
    for depth_camera in depth_cameras:
        if depth_camera.camera not in calibration.names or depth_camera.camera in fresh:
            continue
        try:
            result, _ = calibrate_depth_camera(session, board, calibration, depth_camera, detections,
                                               source="the new calibration", depth_pass=depth_pass)
        except CellkitError as exc:
            if depth_camera.camera in old_depth:
                stale_depth[depth_camera.camera] = (f"re-running it failed ({exc}); the result shown is from {made_by}: "
                                                    f"fix the depth frames, then run `cellkit depth`")
            continue
        depth.append(result)
        old_depth.pop(depth_camera.camera, None)
    for name, result in old_depth.items():
        if name in (old_notes.get("depth") or {}):
            stale_depth.setdefault(name, old_notes["depth"][name])
        change = lens_change(previous, calibration, name)
        if name not in stale_depth and change is not None:
            stale_depth[name] = (f"from {made_by}, fitted to the colour intrinsics before this calibration ({change}); "
                                 f"{reason}: run `cellkit depth {session.root} --calibration {calib}` on this "
                                 f"calibration{hint}")
        depth.append(result)
    hand_eye = previous.hand_eye if previous is not None else None
    stale = {}
    if stale_depth:
        stale["depth"] = stale_depth
    change = None if hand_eye is None else hand_eye_change(previous, calibration)
    if hand_eye is not None and (change is not None or "hand_eye" in old_notes):
        stale["hand_eye"] = old_notes.get("hand_eye") or (
            f"from {made_by}, fitted to camera {hand_eye.camera}'s calibration before this one ({change}): run `cellkit handeye "
            f"{session.root} --robot-poses POSES.csv --camera {hand_eye.camera} --mode {hand_eye.mode} --calibration "
            f"{calib}` on this calibration{hint}")
    metrics = {k: v for k, v in calibration.metrics.items() if k != STALE_KEY}
    if stale:
        metrics[STALE_KEY] = stale
    return dataclasses.replace(calibration, depth=tuple(depth), hand_eye=hand_eye, metrics=metrics)
