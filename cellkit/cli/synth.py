"""``cellkit synth OUT``: write a synthetic session with known ground truth."""

from __future__ import annotations

import argparse

from tqdm import tqdm

from cellkit.core.lens import LENS_MODELS


def _write_calibration(args: argparse.Namespace) -> None:
    from cellkit.io.synth.session import write_synth_session

    bars = []  # created on the first image, so an early error prints no empty bar

    def progress(done: int, total: int) -> None:
        if not bars:
            bars.append(tqdm(total=total, unit="image", desc="rendering", disable=args.quiet))
        bars[0].update(done - bars[0].n)

    try:
        root = write_synth_session(
            args.out,
            seed=args.seed,
            n_sets=args.sets,
            n_closeups=args.closeups,
            n_cameras=args.cameras,
            progress=progress,
            jobs=args.jobs,
            lens=args.lens,
            layout=args.layout,
            image_scale=args.image_scale,
            depth=tuple(args.depth or ()),
        )
    finally:
        for bar in bars:
            bar.close()
    if not args.quiet:
        print(f"wrote a synthetic calibration session to {root} (ground truth in {root / 'truth.json'})")


def _at_least(minimum: int):
    def parse(text: str) -> int:
        value = int(text)
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value

    parse.__name__ = "integer"
    return parse


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def _write_people(args: argparse.Namespace) -> None:
    from cellkit.core.synth.people import synthesize_people
    from cellkit.io.history import require_new_folder
    from cellkit.io.synth.people import write_people_dataset

    require_new_folder(args.out, "a synthetic people dataset")  # before the synthesis, not after it
    data = synthesize_people(seed=args.seed, n_users=args.users, frames_per_zone=args.frames_per_zone,
                             bystander=args.bystander)
    with tqdm(total=len(data.cameras), unit="camera", desc="writing keypoints", disable=args.quiet) as bar:
        root = write_people_dataset(args.out, data, progress=lambda done, total: bar.update(done - bar.n))
    if not args.quiet:
        print(f"wrote a synthetic people dataset ({len(data.frames)} frames, {len(data.cameras)} cameras) to {root}: "
              "KP/, labels.csv, zones.json, calibration.json, truth_people.json")


# One writer per --kind; a new kind adds its function here and its options in register().
KIND_WRITERS = {"calibration": _write_calibration, "people": _write_people}


def run(args: argparse.Namespace) -> int:
    """Write the requested kind of synthetic session; returns the exit code."""
    KIND_WRITERS[args.kind](args)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``synth`` command."""
    parser = subparsers.add_parser(
        "synth",
        help="write a synthetic session with ground truth",
        description="Render a deterministic synthetic cell (six 1280x720 cameras around a table, a 7x4 board "
        "carried around it) as a session folder with truth.json.",
    )
    parser.add_argument("out", help="output folder (new or empty)")
    parser.add_argument("--kind", choices=sorted(KIND_WRITERS), default="calibration", help="what to synthesise (default: calibration)")
    parser.add_argument("--seed", type=int, default=0, help="random seed; the same seed gives the same session (default 0)")
    parser.add_argument("--sets", type=_at_least(1), default=60, help="synchronised sets, 500 ms apart (default 60)")
    parser.add_argument("--closeups", type=_at_least(0), default=12, help="close-up captures per camera for intrinsics (default 12)")
    parser.add_argument("--cameras", type=_at_least(2), default=6, help="number of cameras (default 6)")
    parser.add_argument("--lens", choices=LENS_MODELS, default="radtan",
                        help="lens of every camera: radtan (D455-like, default), rational (~125 deg wide-angle) "
                        "or fisheye (equidistant, ~150 deg); cellkit.toml names it in [lens]")
    parser.add_argument("--layout", choices=("table", "arc"), default="table",
                        help="table: the cell around a table (default); arc: cameras 35 deg apart on an arc, every one "
                        "seeing the board (60 mm squares) in every set, a small session")
    parser.add_argument("--image-scale", type=_positive, default=1.0,
                        help="arc layout: image size and focal length times this (0.5: 640 x 360; default 1)")
    parser.add_argument("--depth", action="append", metavar="CAM",
                        help="give camera CAM a D455-like depth channel (CAM/depth/<t_ms>.png, [depth.CAM] in "
                        "cellkit.toml, its truth in truth.json); repeat for more cameras")
    parser.add_argument("--jobs", type=_at_least(1), default=None, help="rendering threads (default: all cores)")
    parser.add_argument("--users", type=_at_least(1), default=13, help="people kind: users (default 13)")
    parser.add_argument("--frames-per-zone", type=_at_least(2), default=25,
                        help="people kind: frames per user and zone (default 25: 13 x 4 x 25 = 1300 frames)")
    parser.add_argument("--bystander", action="store_true", help="people kind: add a far bystander")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    parser.set_defaults(func=run)
