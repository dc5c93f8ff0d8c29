"""``cellkit depth SESSION --calibration CALIB [--out FILE]``: RGB-D depth cameras against their colour cameras."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from cellkit.cli._progress import add_executor_options
from cellkit.core.errors import InputError


def calibrate_camera(args, session, board, base, depth_camera, detections):
    """One RGB-D camera (`cellkit.io.sensors.depth_session.calibrate_depth_camera`); frames where the board was not
    found are named on stderr."""
    from cellkit.io.sensors.depth_session import calibrate_depth_camera

    result, failures = calibrate_depth_camera(session, board, base, depth_camera, detections, source=str(args.calibration),
                                              fit_scale=not args.no_scale, depth_pass=args.depth_pass)
    for line in failures:
        print(f"{depth_camera.camera}: board not found in depth: {line}", file=sys.stderr)
    return result


def run_depth(args) -> int:
    from cellkit.cli._files import write_calibration_over
    from cellkit.cli.calibrate import _board, _detect, _print_warnings
    from cellkit.core.calib.report import format_report
    from cellkit.io.sensors.depth import read_depth_cameras
    from cellkit.io.calib.session import read_session
    from cellkit.io.calibration_file import read_calibration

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
    write_calibration_over(calibration, out)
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
