"""``cellkit depth SESSION --calibration CALIB [--out FILE]``: RGB-D depth cameras against their colour cameras."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

from cellkit.cli._progress import add_executor_options
from cellkit.core.errors import CalibrationError, InputError


def _board_poses(colour, board, detections, camera: str):
    """(frame index, R, t, corners) of every colour frame whose board pose PnP fixes with the calibrated intrinsics."""
    from cellkit.core.calib.board import usable_corners
    from cellkit.core.calib.pose import solve_board_pose
    from cellkit.core.geometry import rotvec_to_matrix

    poses = []
    objects = board.object_points()
    for i, det in enumerate(detections.detections[camera]):
        if det is None or not det.found or not usable_corners(det.corners, board, 6):
            continue
        seen = np.isfinite(det.corners).all(axis=1)
        pose = solve_board_pose(objects[seen], det.corners[seen], colour.K, colour.dist, colour.model)
        if pose is not None:
            poses.append((i, rotvec_to_matrix(pose[0].ravel()), pose[1].ravel(), det.corners))
    return poses


def calibrate_camera(args, session, board, base, depth_camera, detections):
    """One RGB-D camera: label every paired depth frame, fit, label the frames missed again from the fit, score."""
    from cellkit.core.sensors.depth_fit import DepthResult, depth_errors, fit_depth_extrinsics
    from cellkit.core.sensors.depth_joint import fit_depth_joint
    from cellkit.core.sensors.depth_label import DepthLabelError, label_board
    from cellkit.core.geometry import compose
    from cellkit.io.sensors.depth import match_depth_frames, read_depth_png

    name = depth_camera.camera
    if name not in base.names:
        raise InputError(f"{args.calibration}: camera '{name}' has depth frames but is not in this calibration "
                         f"(cameras: {', '.join(base.names)})")
    colour = base.camera(name)
    nominal = depth_camera.intrinsics or dataclasses.replace(colour, R=np.eye(3), t=np.zeros(3))
    poses = _board_poses(colour, board, detections, name)
    times = np.array([detections.frames[name][i].time_ms for i, _, _, _ in poses])
    match = match_depth_frames(depth_camera, times, session.sync_tolerance_ms) if poses else np.zeros(0, int)
    frames = [(depth_camera.frames[k][1], R_b, t_b, uv) for (_, R_b, t_b, uv), k in zip(poses, match) if k >= 0]
    images = [read_depth_png(path) for path, _, _, _ in frames]

    def label_all(R_d, t_d):
        """Label every paired frame with the board predicted through extrinsics (R_d, t_d)."""
        labels, used, failures = [], [], []
        for (path, R_b, t_b, uv), image in zip(frames, images):
            try:
                labels.append(label_board(image, nominal, board, depth_camera.margin_mm, *compose(R_d, t_d, R_b, t_b),
                                          depth_camera.noise))
                used.append((R_b, t_b, path.name, uv))
            except DepthLabelError as exc:
                failures.append(f"{path}: {exc}")
        return (labels, np.array([u[0] for u in used]).reshape(-1, 3, 3), np.array([u[1] for u in used]).reshape(-1, 3),
                failures, tuple(u[2] for u in used), np.array([u[3] for u in used]))

    def fit(found):
        return fit_depth_extrinsics(found[0], found[1], found[2], board, depth_camera.margin_mm, nominal,
                                    depth_camera.noise, fit_scale=not args.no_scale)

    found = label_all(nominal.R, nominal.t)
    if len(found[0]) >= 3:
        R, t, scale, std = fit(found)
        if found[3]:  # the device's extrinsics may be too far off to find the board in some frames: try again
            again = label_all(R, t)
            if len(again[0]) > len(found[0]):
                found = again
                R, t, scale, std = fit(found)
    labels, board_R, board_t, failures, views, corners = found
    for line in failures:
        print(f"{name}: board not found in depth: {line}", file=sys.stderr)
    if len(labels) < 3:
        raise CalibrationError(
            f"camera '{name}': the board was found in {len(labels)} depth frames of {len(depth_camera.frames)} "
            f"({len(poses)} colour frames with a board pose, {int((match >= 0).sum())} with a depth frame within "
            f"{session.sync_tolerance_ms:g} ms); 3 are needed" + "".join(f"\n  {line}" for line in failures[:5]))
    if getattr(args, "depth_pass", "joint") == "joint":  # the board poses free, against the colour corners too
        joint = fit_depth_joint(labels, corners, board_R, board_t, board, depth_camera.margin_mm, colour,
                                dataclasses.replace(nominal, R=R, t=t), scale, depth_camera.noise,
                                fit_scale=not args.no_scale)
        R, t, scale, std = joint.R, joint.t, joint.scale, joint.std
    score = lambda R_, t_, s_: depth_errors(labels, board_R, board_t, board, depth_camera.margin_mm, colour, R_, t_, s_)  # noqa: E731
    return DepthResult(name, dataclasses.replace(nominal, R=R, t=t), nominal.R, nominal.t, scale, depth_camera.aligned,
                       score(nominal.R, nominal.t, 1.0), score(R, t, scale), len(labels), tuple(std[:3]),
                       tuple(std[3:6]), float(std[6]), views)


def run_depth(args) -> int:
    from cellkit.cli.calibrate import _board, _detect, _print_warnings, _writing
    from cellkit.core.calib.report import format_report
    from cellkit.io.sensors.depth import read_depth_cameras
    from cellkit.io.calib.session import read_session
    from cellkit.io.calibration_file import read_calibration, write_calibration

    session = read_session(args.session)
    _print_warnings(session)
    depth_cameras = read_depth_cameras(session)
    if not depth_cameras:
        raise InputError(f"{session.root}: no camera has a depth/ folder (<cam>/depth/<t_ms>.png, 16-bit mm)")
    board = _board(args, session)
    base = read_calibration(args.calibration)
    names = tuple(d.camera for d in depth_cameras)
    one = dataclasses.replace(session, cameras=names, frames={n: session.frames[n] for n in names}, closeups={})
    detections = _detect(args, one, board)
    results = {r.camera: r for r in base.depth}
    for depth_camera in depth_cameras:
        result = calibrate_camera(args, session, board, base, depth_camera, detections)
        results[result.camera] = result
    calibration = dataclasses.replace(base, depth=tuple(results.values()))
    out = Path(args.out or args.calibration)
    with _writing(out):
        write_calibration(calibration, out)
    print(format_report(calibration))
    print(f"\nwrote {out}")
    return 0


def register(subparsers) -> None:
    """Add ``cellkit depth`` to the parser."""
    p = subparsers.add_parser("depth", help="calibrate RGB-D depth cameras against their colour cameras (ATOM's "
                                            "orthogonal and longitudinal depth residuals)")
    p.add_argument("session", help="session folder: <cam>/<t_ms>.png colour, <cam>/depth/<t_ms>.png 16-bit mm, "
                                   "cellkit.toml with [depth] and [depth.<cam>]")
    p.add_argument("--calibration", required=True, help="the colour calibration (intrinsics); the result is added to it")
    p.add_argument("--out", help="calibration file to write (default: --calibration)")
    p.add_argument("--board", help="inner corners COLSxROWS (default: cellkit.toml)")
    p.add_argument("--square", type=float, help="square size in mm (default: cellkit.toml)")
    p.add_argument("--no-scale", action="store_true", help="hold the depth scale at 1 (fit the pose only)")
    p.add_argument("--pass", dest="depth_pass", choices=("joint", "second_stage"), default="joint",
                   help="joint (default): the board poses refined with the depth camera against the colour corners "
                        "and the depth points together; second_stage: the colour board poses (PnP) held")
    add_executor_options(p)
    p.set_defaults(func=run_depth, clock_offset=None)
