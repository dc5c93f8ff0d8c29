"""`cellkit detect | calibrate | report | export | demo`: the calibration commands."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cellkit.cli._progress import ProgressBar, StageBar, add_executor_options, executor_for
from cellkit.core.board import Board
from cellkit.core.errors import CalibrationError, InputError

EXPORT_FORMATS = ("opencv", "pose2sim", "ros", "kalibr")
SAMPLE_ROOT = Path(__file__).resolve().parents[2] / "sample_data"


def _board(args, session) -> Board:
    if args.board:
        if args.square is None and session.board is None:
            raise InputError("--square MM is required with --board (or put [board] square_mm in cellkit.toml)")
        square = args.square if args.square is not None else session.board.square_mm
        return Board.parse(args.board, square)
    if session.board is None:
        raise InputError(f"{session.root / 'cellkit.toml'}: no [board] given; pass --board COLSxROWS --square MM")
    if args.square is not None:
        return Board(session.board.cols, session.board.rows, args.square)
    return session.board


def _detect(args, session, board):
    from cellkit.io.detection import detect_session

    bar = ProgressBar("detecting corners")
    try:
        with executor_for(args.jobs, args.scheduler) as executor:
            return detect_session(session, board, executor=executor, progress=bar)
    finally:
        bar.close()


def _print_warnings(session) -> None:
    for warning in session.warnings:
        print(f"warning: {warning}", file=sys.stderr)


def run_detect(args) -> int:
    from cellkit.io.detection_cache import summarize_detections, write_detections
    from cellkit.io.session import read_session

    session = read_session(args.session)
    _print_warnings(session)
    board = _board(args, session)
    detections = _detect(args, session, board)
    print(summarize_detections(detections))
    if args.out:
        print(f"wrote {write_detections(detections, args.out)}")
    return 0


def calibrate_session(args, session, board):
    """Detection, then the pipeline; the detection cache keeps the work if calibration fails."""
    from cellkit.core.pipeline import calibrate_rig
    from cellkit.core.sync import require_overlap
    from cellkit.io.detection import build_observations, require_board_seen

    detections = _detect(args, session, board)
    require_board_seen(detections, board)
    times = [[f.time_ms for f in session.frames[c]] for c in session.cameras]
    require_overlap(detections.sets, session.cameras, [__import__("numpy").asarray(t) for t in times],
                    session.sync_tolerance_ms)
    observations = build_observations(detections)
    disabled = frozenset(tuple(p.split("-", 1)) for p in (args.disable or []))
    bar = StageBar(f"calibrating ({args.method})")
    try:
        return calibrate_rig(observations, board, method=args.method,
                             reference=args.reference or session.reference, disabled_pairs=disabled,
                             factory=session.factory, fix_intrinsics=args.fix_intrinsics, progress=bar)
    finally:
        bar.close()


def run_calibrate(args) -> int:
    from cellkit.core.report import format_report
    from cellkit.io.calibration_file import write_calibration
    from cellkit.io.session import read_session

    session = read_session(args.session)
    _print_warnings(session)
    board = _board(args, session)
    run = calibrate_session(args, session, board)
    out = Path(args.out) if args.out else session.root / "calibration.json"
    write_calibration(run.calibration, out)
    print(format_report(run.calibration))
    print(f"\nwrote {out}")
    return 0


def run_report(args) -> int:
    from cellkit.core.report import format_report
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
    for path in export_calibration(calibration, args.format, args.out):
        print(f"wrote {path}")
    return 0


def ensure_synth_sample(root: Path) -> Path:
    """The shipped synthetic sample session, rendered on first use (deterministic, so not committed)."""
    from cellkit.io.synth_session import write_synth_session

    if (root / "truth.json").exists():
        return root
    print(f"rendering the synthetic sample cell into {root} (first use only)", file=sys.stderr)
    bar = ProgressBar("rendering")
    try:
        write_synth_session(root, seed=0, n_sets=40, n_closeups=10, progress=bar)
    finally:
        bar.close()
    return root


def run_demo(args) -> int:
    from cellkit.core.report import format_report
    from cellkit.io.calibration_file import write_calibration
    from cellkit.io.session import read_session

    root = ensure_synth_sample(Path(args.root)) if args.sample == "synth" else SAMPLE_ROOT / "opencv_stereo"
    session = read_session(root)
    args.board, args.square, args.reference, args.disable, args.fix_intrinsics = None, None, None, None, False
    run = calibrate_session(args, session, session.board)
    out = write_calibration(run.calibration, root / "calibration.json")
    print(format_report(run.calibration))
    if args.sample == "synth":
        from cellkit.io.synth_session import compare_with_truth

        print("\n" + compare_with_truth(run.calibration, root))
    print(f"\nwrote {out}")
    return 0


def _calibration_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", help="session folder (see docs/design.md for the layout)")
    p.add_argument("--board", help="inner corners COLSxROWS, e.g. 7x4 (default: cellkit.toml)")
    p.add_argument("--square", type=float, help="square size in mm (default: cellkit.toml)")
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
    p.add_argument("--fix-intrinsics", action="store_true", help="hold the factory intrinsics of cellkit.toml fixed")
    p.add_argument("--out", help="calibration file (default SESSION/calibration.json)")
    p.set_defaults(func=run_calibrate)

    p = subparsers.add_parser("report", help="print the report of a calibration file")
    p.add_argument("calibration")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=run_report)

    p = subparsers.add_parser("export", help="export a calibration to another tool's format")
    p.add_argument("calibration")
    p.add_argument("--format", choices=EXPORT_FORMATS, required=True)
    p.add_argument("--out", required=True, help="output file (a folder for ros)")
    p.set_defaults(func=run_export)

    p = subparsers.add_parser("demo", help="calibrate a shipped sample session and print the report")
    p.add_argument("--sample", choices=("synth", "opencv"), default="synth")
    p.add_argument("--root", default=str(SAMPLE_ROOT / "synth_cell"), help="where the synthetic sample lives")
    add_executor_options(p)
    p.set_defaults(func=run_demo, method="ba")
