"""`cellkit import caliscope SRC OUT` and `cellkit evaluate SESSION [CALIB ...]`: peer sessions and
calibrations scored on data they never saw."""

from __future__ import annotations

import json

from cellkit.cli._progress import StageBar, add_executor_options
from cellkit.core.errors import InputError


def run_import(args) -> int:
    from cellkit.io.calib.caliscope import import_caliscope

    info = import_caliscope(args.src, args.out, force=args.force)
    for copy in info["kept"]:
        print(f"a file it replaced is kept as {copy}")
    frames = ", ".join(f"{n} {k} frames" for n, k in info["frames"].items())
    print(f"imported {args.src} -> {args.out}: {frames}; {info['board'].describe()}")
    if info["calibration"] is not None:
        print(f"caliscope's calibration: {info['calibration']} (its intrinsics are the factory values in cellkit.toml)")
    return 0


def _cameras_by_name(calibration, names, source) -> list:
    missing = [n for n in names if n not in calibration.names]
    if missing:
        raise InputError(f"{source}: no camera {', '.join(missing)} (it has {', '.join(calibration.names)})")
    return [calibration.camera(n) for n in names]


def run_evaluate(args) -> int:
    from cellkit.cli._files import write_calibration_over
    from cellkit.cli.calibrate import _board, _detect, _print_unreadable, _print_warnings, _require_cameras
    from cellkit.core.calib.evaluation.holdout import score_held_out, split_sets, subset, with_held_out
    from cellkit.core.calib.pipeline import calibrate_rig
    from cellkit.core.calib.report import format_report
    from cellkit.io.calib.detection import build_observations, require_board_seen
    from cellkit.io.calib.session import read_session
    from cellkit.io.calibration_file import read_calibration

    session = read_session(args.session)
    _print_warnings(session)
    board = _board(args, session)
    others = [(path, read_calibration(path)) for path in args.calibrations]  # bad files fail before any work
    disabled = _require_cameras(args, session)
    detections = _detect(args, session, board)
    _print_unreadable(detections)
    require_board_seen(detections, board)
    observations = build_observations(detections)
    train, test = split_sets(observations.seen, args.test_fraction, args.seed)
    bar = StageBar(f"calibrating on {train.size} of {train.size + test.size} sets")
    try:
        run = calibrate_rig(subset(observations, train), board, reference=args.reference or session.reference,
                            disabled_pairs=disabled, factory=session.factory, fix_intrinsics=args.fix_intrinsics,
                            progress=bar)
    finally:
        bar.close()
    held_corners = observations.corners[:, test]
    scores = {"cellkit (train sets)": score_held_out(held_corners, board, run.calibration.cameras)}
    for path, calibration in others:
        scores[str(path)] = score_held_out(held_corners, board, _cameras_by_name(calibration, session.cameras, path))
    calibration = with_held_out(run.calibration, scores["cellkit (train sets)"], seed=args.seed,
                                test_fraction=args.test_fraction, train=train, test=test)
    _print_warnings(run)
    print(format_report(calibration))
    print(f"\nheld-out sets: {test.size} of {train.size + test.size} (seed {args.seed}); "
          "board poses fitted with each calibration held fixed")
    names = list(session.cameras)
    header = ["calibration", "rms px", *[f"{n} px" for n in names], "rigidity RMSE mm", "median mm", "bias mm"]
    rows = []
    for label, score in scores.items():
        r = score.rigidity
        rows.append([label, f"{score.rms_px:.3f}", *[f"{score.per_camera_rms_px[n]:.3f}" for n in names],
                     f"{r['rmse_mm']:.3f}", f"{r['median_mm']:.3f}", f"{r['bias_mm']:+.3f}"])
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(header)]
    for line in [header, *rows]:
        print("  ".join(c.rjust(w) for c, w in zip(line, widths)))
    print("\nheld-out rigidity RMSE per camera pair, mm (triangulated from those two cameras only)")
    pairs = list(next(iter(scores.values())).per_pair_rigidity)
    for label, score in scores.items():
        print(f"  {label}: " + ", ".join(f"{p} {score.per_pair_rigidity[p]['rmse_mm']:.2f}" for p in pairs
                                        if p in score.per_pair_rigidity))
    if args.out:
        write_calibration_over(calibration, args.out)
        print(f"\nwrote {args.out}")
    if args.json:
        print(json.dumps({k: v.as_dict() for k, v in scores.items()}, indent=2))
    return 0


def register(subparsers) -> None:
    """Add ``import`` and ``evaluate`` to the ``cellkit`` parser."""
    p = subparsers.add_parser("import", help="turn another tool's session into a cellkit session")
    kinds = p.add_subparsers(dest="kind", required=True)
    q = kinds.add_parser("caliscope", help="a caliscope recording: cam_<i>.mp4, timestamps.csv, charuco.toml "
                                           "[, camera_array.toml]")
    q.add_argument("src", help="the caliscope recording folder")
    q.add_argument("out", help="the cellkit session folder to write (new or empty)")
    q.add_argument("--force", action="store_true", help="write into a folder that holds files; each file replaced "
                                                        "is kept in OUT/.cellkit/history/")
    q.set_defaults(func=run_import)

    p = subparsers.add_parser("evaluate", help="calibrate on a random part of the sets, score on the rest "
                                               "(reprojection and board rigidity), with other calibrations beside")
    p.add_argument("session", help='session folder (its layout: README.md, "A session on disk")')
    p.add_argument("calibrations", nargs="*", metavar="CALIB",
                   help="calibration files (cellkit JSON) scored on the same held-out sets")
    p.add_argument("--test-fraction", type=float, default=0.3, help="share of the sets held out (default 0.3)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random split (default 0)")
    p.add_argument("--board", help="inner corners COLSxROWS (default: cellkit.toml)")
    p.add_argument("--square", type=float, help="square size in mm (default: cellkit.toml)")
    p.add_argument("--reference", help="camera whose frame is the world frame")
    p.add_argument("--disable", action="append", metavar="A-B", help="disable a camera pair")
    p.add_argument("--fix-intrinsics", action="store_true", help="hold the factory intrinsics fixed")
    p.add_argument("--out", help="write the calibration from the training sets (with its held-out scores)")
    p.add_argument("--json", action="store_true", help="also print the scores as JSON")
    add_executor_options(p)
    p.set_defaults(func=run_evaluate)
