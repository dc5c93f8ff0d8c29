"""`cellkit detect | calibrate | report | export | demo`: the calibration commands."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from cellkit.cli._files import write_calibration_over, writing as _writing
from cellkit.cli._progress import ProgressBar, StageBar, add_executor_options, executor_for
from cellkit.core.calib.board import Board
from cellkit.core.errors import CalibrationError, InputError

EXPORT_FORMATS = ("opencv", "pose2sim", "ros", "kalibr", "caliscope")


def _board(args, session) -> Board:
    if args.board:
        if args.square is None and session.board is None:
            raise InputError("--square MM is required with --board (or put [board] square_mm in cellkit.toml)")
        square = args.square if args.square is not None else session.board.square_mm
        return Board.parse(args.board, square)
    if session.board is None:
        raise InputError(f"{session.root / 'cellkit.toml'}: no [board] given; pass --board COLSxROWS --square MM")
    if args.square is not None:
        return dataclasses.replace(session.board, square_mm=args.square, marker_mm=None if session.board.marker_mm is None
                                   else session.board.marker_mm * args.square / session.board.square_mm)
    return session.board


def _require_cameras(args, session) -> frozenset:
    """Check --reference and --disable against the session's cameras before any work; the disabled pairs."""
    names = session.cameras
    if args.reference is not None and args.reference not in names:
        raise InputError(f"--reference {args.reference}: no such camera in {session.root} "
                         f"(cameras: {', '.join(names)})")
    disabled = set()
    for spec in args.disable or []:
        pair = tuple(spec.split("-", 1))
        if len(pair) != 2 or not all(pair):
            raise InputError(f"--disable {spec}: expected a camera pair A-B, e.g. {'-'.join(names[:2])}")
        unknown = [n for n in pair if n not in names]
        if unknown:
            raise InputError(f"--disable {spec}: no camera {', '.join(unknown)} in {session.root} "
                             f"(cameras: {', '.join(names)})")
        disabled.add(pair)
    return frozenset(disabled)


def _held_cameras(fix: str | bool, session) -> bool | list[str]:
    """``--fix-intrinsics``: True (every camera with factory values), False, or the cameras named in
    ``--fix-intrinsics CAM,...`` (each must have factory values)."""
    if not isinstance(fix, str):
        return bool(fix)
    names = [n for n in fix.split(",") if n]
    missing = [n for n in names if n not in session.factory]
    if missing:
        raise InputError(f"--fix-intrinsics {fix}: no factory values for {', '.join(missing)} in "
                         f"{session.root / 'cellkit.toml'} ([factory.<camera>] K, dist); only those can be held")
    return names


def _print_unreadable(detections) -> None:
    """The views that were flagged and left out, so a calibration that goes on says what it skipped."""
    for message in list(detections.errors.values()) + list(detections.closeup_errors.values()):
        print(f"warning: {message}; this view is left out", file=sys.stderr)


def _require_synchronised(session, detections) -> None:
    """Refuse a camera whose captures mostly match no other camera's: its clock is off, and the few
    coincidental matches would pair different board poses."""
    if len(session.cameras) < 2:
        return  # the pipeline says why one camera is not a rig
    present = np.asarray(detections.sets) >= 0
    shared = present & (present.sum(axis=1, keepdims=True) >= 2)
    times = dict(zip(session.cameras, _common_times(session, detections)))
    problems = []
    for c, cam in enumerate(session.cameras):
        n = len(session.frames[cam])
        matched = int(shared[:, c].sum())
        if n >= 2 and matched < 0.5 * n:
            others = np.concatenate([times[o] for o in session.cameras if o != cam])
            offset = detections.clock_offsets_ms.get(cam, 0.0)
            problems.append(
                f"camera {cam}: its timestamps do not match the other cameras' (only {matched} of its {n} "
                f"captures are within {session.sync_tolerance_ms:g} ms of another camera's; its times "
                f"{times[cam].min():.0f}..{times[cam].max():.0f} ms"
                + (f" with its {offset:g} ms clock offset taken off" if offset else "")
                + f", the others' {others.min():.0f}..{others.max():.0f} ms)")
    if problems:
        raise CalibrationError("; ".join(problems) + ". Check the camera clocks (file stems are capture "
                               "times in ms) or raise sync_tolerance_ms in cellkit.toml")


def _common_times(session, detections) -> list[np.ndarray]:
    """Each camera's capture times on the common clock (its clock offset taken off), ms."""
    return [np.array([f.time_ms for f in session.frames[c]], dtype=np.float64) - detections.clock_offsets_ms.get(c, 0.0)
            for c in session.cameras]


def _clock_offsets(specs) -> dict:
    """``--clock-offset CAM=MS|estimate`` options as {camera: ms or "estimate"}; InputError naming a malformed one."""
    out = {}
    for spec in specs or ():
        name, _, value = spec.partition("=")
        if value.strip() == "estimate" and name.strip():
            out[name.strip()] = "estimate"
            continue
        try:
            ms = float(value)
        except ValueError:
            ms = float("nan")
        if not name.strip() or not np.isfinite(ms):
            raise InputError(f"--clock-offset {spec}: expected CAMERA=MILLISECONDS, e.g. cam2=30")
        out[name.strip()] = ms
    return out


def _detect(args, session, board):
    from cellkit.io.calib.detection import detect_session

    bar = ProgressBar("detecting corners")
    try:
        with executor_for(args.jobs, args.scheduler) as executor:
            return detect_session(session, board, executor=executor, progress=bar,
                                  clock_offsets_ms=_clock_offsets(getattr(args, "clock_offset", None)))
    finally:
        bar.close()


def _print_warnings(source) -> None:
    """A session's reading problems, or a calibration's (poorly determined focal length, parallel views)."""
    for warning in source.warnings:
        print(f"warning: {warning}", file=sys.stderr)


def run_detect(args) -> int:
    from cellkit.io.calib.detection import require_board_seen
    from cellkit.io.calib.detection_cache import summarize_detections, write_detections
    from cellkit.io.calib.session import read_session

    session = read_session(args.session)
    _print_warnings(session)
    board = _board(args, session)
    detections = _detect(args, session, board)
    print(summarize_detections(detections))
    if args.out:
        with _writing(args.out):
            print(f"wrote {write_detections(detections, args.out)}")
    if not any(sum(detections.n_found(cam)) for cam in detections.cameras):
        # no board anywhere, and another size is visible: --board is wrong, which exit 0 would hide
        require_board_seen(detections, board, only_with_hint=True)
    return 0


def calibrate_session(args, session, board):
    """Detection, then the pipeline; the detection cache keeps the work if calibration fails.

    Returns the `CalibrationRun` and the session's detections."""
    from cellkit.core.calib.pipeline import calibrate_rig
    from cellkit.core.calib.sync import require_overlap
    from cellkit.io.calib.lens_config import choose_lens_models
    from cellkit.io.calib.detection import build_observations, require_board_seen

    disabled = _require_cameras(args, session)
    fraction = getattr(args, "split", None)
    if fraction is not None and not 0.0 < fraction < 1.0:  # refused before the detection's minutes
        raise InputError(f"--split {fraction:g}: the share of the sets to hold out must lie between 0 and 1, e.g. 0.3")
    detections = _detect(args, session, board)
    _print_unreadable(detections)
    require_board_seen(detections, board)
    require_overlap(detections.sets, session.cameras, _common_times(session, detections), session.sync_tolerance_ms)
    _require_synchronised(session, detections)
    observations = build_observations(detections)
    choice = choose_lens_models(session, getattr(args, "lens", None))
    for note in choice.notes:
        print(f"note: {note}")
    held = _held_cameras(args.fix_intrinsics, session)
    held_names = set(session.factory) if held is True else set(held or ())
    if held_names & set(choice.dropped):
        raise InputError(f"--fix-intrinsics holds {', '.join(sorted(held_names & set(choice.dropped)))} at factory "
                         "values, but --lens gives them another model than their factory dist's: hold none of them "
                         "(name the others: --fix-intrinsics CAM,...) or give the factory dist in that model")
    lens = choice.models
    fit = observations
    if fraction is not None:  # calibrate on a random part of the sets, score on the rest (core/calib/evaluation/holdout.py)
        from cellkit.core.calib.evaluation.holdout import split_sets, subset

        train, test = split_sets(observations.seen, fraction, args.seed)
        fit = subset(observations, train)
    bar = StageBar(f"calibrating ({args.method})" if fraction is None else
                   f"calibrating ({args.method}) on {train.size} of {train.size + test.size} sets")
    depth = _rig_depth(args, session, board, detections) if fraction is None else None
    try:
        run = calibrate_rig(fit, board, method=args.method,
                            reference=args.reference or session.reference, disabled_pairs=disabled,
                            factory=choice.factory, fix_intrinsics=held,
                            progress=bar, lens=lens, point_sensors=depth,
                            sensor_pass=getattr(args, "depth_pass", "joint"))
    finally:
        bar.close()
    if depth is not None:
        for camera, lines in depth.failures.items():
            for line in lines:
                print(f"{camera}: board not found in depth: {line}", file=sys.stderr)
        results = depth.results(run.sensors, run.calibration.cameras, run.board_R, run.board_t)
        run = dataclasses.replace(run, calibration=dataclasses.replace(run.calibration, depth=results))
    if fraction is None:
        return run, detections
    from cellkit.core.calib.evaluation.holdout import score_held_out, with_held_out

    score = score_held_out(observations.corners[:, test], board, run.calibration.cameras)
    return dataclasses.replace(run, calibration=with_held_out(run.calibration, score, seed=args.seed,
                                                              test_fraction=fraction, train=train, test=test)), detections


def _rig_depth(args, session, board, detections):
    """The session's RGB-D cameras as the rig refinement's point sensors (`cellkit.io.sensors.depth_rig.RigDepth`),
    None when it has none or ``--depth-pass off`` (and with --split: its sets are not the detections')."""
    from cellkit.io.sensors.depth import read_depth_cameras
    from cellkit.io.sensors.depth_rig import RigDepth

    if getattr(args, "depth_pass", "joint") == "off" or not read_depth_cameras(session):
        return None
    return RigDepth(session, board, detections)


def run_calibrate(args) -> int:
    from cellkit.core.calib.report import format_report
    from cellkit.io.calib.session import read_session

    session = read_session(args.session)
    _print_warnings(session)
    board = _board(args, session)
    run, detections = calibrate_session(args, session, board)
    out = Path(args.out) if args.out else session.root / "calibration.json"
    calibration = carry_sensors_forward(run.calibration, out, session, board, detections,
                                        rerun_depth=getattr(args, "depth_pass", "joint") != "off")
    write_calibration_over(calibration, out)
    _print_warnings(run)
    print(format_report(calibration))
    print(f"\nwrote {out}")
    return 0


def carry_sensors_forward(calibration, out: Path, session, board, detections, *, rerun_depth: bool = True):
    """``calibration`` with the hand-eye and depth results of the file it replaces, re-run, carried, or carried
    marked stale (`cellkit.io.sensors.sensor_refresh.refresh_sensors`), each said in a line."""
    from cellkit.io.calibration_file import read_calibration
    from cellkit.io.sensors.sensor_refresh import STALE_KEY, refresh_sensors

    if not out.is_file():
        return calibration
    try:
        previous = read_calibration(out)
    except InputError as exc:
        print(f"warning: the calibration it replaces cannot be read, so nothing of it is carried forward ({exc})",
              file=sys.stderr)
        return calibration
    if previous.hand_eye is None and not previous.depth:
        return calibration
    fresh = {d.camera for d in calibration.depth}
    carried = refresh_sensors(calibration, previous, session, board, detections, made_by=f"the previous {out.name}",
                              rerun_depth=rerun_depth, written_to=str(out))
    stale = carried.metrics.get(STALE_KEY) or {}
    if carried.hand_eye is not None:
        what = f"hand-eye ({carried.hand_eye.mode}) of {carried.hand_eye.camera}"
        print(f"{what}: carried forward, STALE: {stale['hand_eye']}" if "hand_eye" in stale else
              f"{what}: carried forward from the previous {out.name} (its camera is unchanged)")
    for result in carried.depth:
        if result.camera in fresh:
            continue
        note = (stale.get("depth") or {}).get(result.camera)
        old = any(r is result for r in previous.depth)
        print(f"depth of {result.camera}: " + (f"carried forward, STALE: {note}" if note else
                                              "carried forward (its camera is unchanged)" if old else
                                              "re-run against this calibration"))
    return carried


def run_report(args) -> int:
    from cellkit.core.calib.report import format_report
    from cellkit.io.calibration_file import read_calibration

    calibration = read_calibration(args.calibration)
    if args.json:
        print(json.dumps(calibration.metrics, indent=2))
    else:
        print(format_report(calibration))
    return 0


def run_export(args) -> int:
    from cellkit.io.calibration_file import read_calibration
    from cellkit.io.exporters import export_calibration

    calibration = read_calibration(args.calibration)
    with _writing(args.out):
        paths = export_calibration(calibration, args.format, args.out)
    for path in paths:
        print(f"wrote {path}")
    return 0


def _calibration_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", help='session folder (its layout: README.md, "A session on disk")')
    p.add_argument("--board", help="inner corners COLSxROWS, e.g. 7x4 (default: cellkit.toml)")
    p.add_argument("--square", type=float, help="square size in mm (default: cellkit.toml)")
    p.add_argument("--clock-offset", action="append", metavar="CAM=MS",
                   help="a camera's clock offset in ms (its clock ahead: positive) or 'estimate' (from the "
                        "board's motion in videos), over cellkit.toml's [rig] clock_offsets_ms; repeat per camera")
    add_executor_options(p)


def register(subparsers) -> None:
    """Add the calibration commands to the ``cellkit`` parser."""
    p = subparsers.add_parser("detect", help="detect board corners in every capture of a session")
    _calibration_options(p)
    p.add_argument("--out", help="write the detections as JSON to this file")
    p.set_defaults(func=run_detect)

    p = subparsers.add_parser("calibrate", help="calibrate the rig of a session")
    _calibration_options(p)
    p.add_argument("--reference", help="camera whose frame is the world frame (default: cellkit.toml or the first)")
    p.add_argument("--method", choices=("ba", "pso"), default="ba",
                   help="global refinement: joint bundle adjustment (default) or the seed's particle swarm")
    p.add_argument("--disable", action="append", metavar="A-B", help="disable a camera pair, e.g. cam1-cam4")
    p.add_argument("--fix-intrinsics", nargs="?", const=True, default=False, metavar="CAM,...",
                   help="hold the factory intrinsics of cellkit.toml fixed (of every camera that has them, or of "
                        "the cameras named)")
    p.add_argument("--lens", action="append", metavar="MODEL|CAM=MODEL",
                   help="lens model: radtan (default), rational or fisheye, for every camera or one "
                        "(repeatable); wins over [lens] of cellkit.toml and says so")
    p.add_argument("--split", type=float, metavar="FRACTION",
                   help="hold out this share of the sets (e.g. 0.3): calibrate on the rest, report reprojection "
                        "RMS and board rigidity on the held-out sets (metrics 'held_out')")
    p.add_argument("--seed", type=int, default=0, help="seed of the random --split (default 0)")
    p.add_argument("--depth-pass", choices=("joint", "second_stage", "off"), default="joint",
                   help="cameras with depth frames (<cam>/depth/): their depth camera refined with the rig, the board "
                        "poses feeling corners and depth points (joint, default), fitted after it with the poses held "
                        "(second_stage), or not at all (off; `cellkit depth` adds it later)")
    p.add_argument("--out", help="calibration file (default SESSION/calibration.json)")
    p.set_defaults(func=run_calibrate)

    p = subparsers.add_parser("report", help="print the report of a calibration file")
    p.add_argument("calibration", help="a cellkit calibration file (e.g. SESSION/calibration.json)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=run_report)

    p = subparsers.add_parser("export", help="export a calibration to another tool's format")
    p.add_argument("calibration", help="a cellkit calibration file (e.g. SESSION/calibration.json)")
    p.add_argument("--format", choices=EXPORT_FORMATS, required=True,
                   help="opencv: one cv2.FileStorage YAML; pose2sim: a Pose2Sim/anipose Calib.toml; ros: a folder "
                        "of camera_info YAMLs with the static transforms (tf2 YAML, launch file, URDF); kalibr: "
                        "camchain.yaml; caliscope: camera_array.toml")
    p.add_argument("--out", required=True, help="output file (a folder for ros; an existing folder gets the "
                   "format's own file name inside it); a file there is replaced")
    p.set_defaults(func=run_export)
