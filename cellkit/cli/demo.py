"""``cellkit demo``: the README's first command. Calibrates a shipped sample session (the synthetic cell,
rendered on first use, or OpenCV's real stereo pairs), prints the report and serves the review app."""

from __future__ import annotations

import sys
from pathlib import Path

from cellkit.cli._files import write_calibration_over
from cellkit.cli._progress import ProgressBar, add_executor_options
from cellkit.cli.calibrate import _print_warnings, calibrate_session

SAMPLE_ROOT = Path(__file__).resolve().parents[2] / "sample_data"
DEMO_SETS, DEMO_CLOSEUPS = 60, 16  # the rendered sample: ~460 images, ~2 minutes on two cores


def ensure_synth_sample(root: Path) -> Path:
    """The shipped synthetic sample session, rendered on first use (deterministic, so not committed)."""
    from cellkit.io.synth.session import write_synth_session

    if (root / "truth.json").exists():
        return root
    print(f"rendering the synthetic sample cell into {root} (first use only)", file=sys.stderr)
    bar = ProgressBar("rendering")
    try:
        write_synth_session(root, seed=0, n_sets=DEMO_SETS, n_closeups=DEMO_CLOSEUPS, progress=bar)
    finally:
        bar.close()
    return root


def _demo_root(args) -> Path:
    """The sample session to run on: the synthetic cell (rendered on first use) or a copy of the
    shipped OpenCV stereo pairs when ``--root`` names another folder."""
    if args.sample == "synth":
        return ensure_synth_sample(Path(args.root) if args.root else SAMPLE_ROOT / "synth_cell")
    shipped = SAMPLE_ROOT / "opencv_stereo"
    root = Path(args.root) if args.root else shipped
    if not root.exists():
        import shutil

        shutil.copytree(shipped, root)
    return root


def run_demo(args) -> int:
    from cellkit.core.calib.report import format_report
    from cellkit.io.calib.session import read_session

    if not args.no_serve:  # a busy port is said now, not after the calibration
        from cellkit.cli.serve import require_free_port

        require_free_port("127.0.0.1", args.port)
    root = _demo_root(args)
    session = read_session(root)
    args.board, args.square, args.reference, args.disable, args.fix_intrinsics = None, None, None, None, False
    run, _ = calibrate_session(args, session, session.board)
    out = write_calibration_over(run.calibration, root / "calibration.json")
    _print_warnings(run)
    print(format_report(run.calibration))
    if args.sample == "synth":
        from cellkit.io.synth.session import compare_with_truth

        print("\n" + compare_with_truth(run.calibration, root))
    print(f"\nwrote {out}", flush=True)
    if args.no_serve:
        return 0
    from cellkit.cli import build_parser

    serve_args = build_parser("serve").parse_args(["serve", "calibrate", str(root), "--port", str(args.port)])
    return serve_args.func(serve_args)


def register(subparsers) -> None:
    """Add ``demo`` to the ``cellkit`` parser."""
    p = subparsers.add_parser("demo", help="calibrate a shipped sample session, print the report, serve the review app")
    p.add_argument("--sample", choices=("synth", "opencv"), default="synth",
                   help="synth: the synthetic six-camera cell, rendered into sample_data/synth_cell on first use "
                        "(default); opencv: OpenCV's 13 real stereo pairs (sample_data/opencv_stereo)")
    p.add_argument("--root", default=None,
                   help="session folder to use (default: sample_data/synth_cell, or the shipped opencv_stereo)")
    p.add_argument("--port", type=int, default=5006, help="port of the review app (on 127.0.0.1)")
    p.add_argument("--no-serve", action="store_true", help="stop after the report instead of serving the app")
    add_executor_options(p)
    p.set_defaults(func=run_demo, method="ba")
