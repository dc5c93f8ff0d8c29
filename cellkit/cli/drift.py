"""`cellkit drift | refine`: is every camera still where its calibration says, and where it is now."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from cellkit.cli._progress import ProgressBar
from cellkit.core.errors import InputError


def _clip(args):
    """(frames, keypoint camera names, calibration, camera models, operator keypoints (C, F, J, 3), schema)."""
    from cellkit.cli.pose import _match_cameras, _operator, _read_any_calibration

    folder, names, frames, kp = _operator(args, openpose18=False)
    calibration = _read_any_calibration(args.calibration)
    models = _match_cameras(names, calibration, args.camera_map)
    return frames, names, calibration, models, kp, folder.schema


def _check(args, models, kp, names, schema=None):
    from cellkit.core.people.drift import DriftError, detect_drift

    try:
        return detect_drift(models, kp, window=args.window, reference=args.reference, min_shift_px=args.min_shift,
                            schema=schema, clean=not args.raw)
    except DriftError as exc:
        raise InputError(f"{args.keypoints} with {args.calibration}: {exc}") from None


COMPARED = {"start": "the clip start", "calibration": "the calibration",
            "both": "the calibration and within the clip (its start)"}


def _spans(spans, frames) -> str:
    return ", ".join(f"{frames[a]}-{frames[b]}" if a != b else f"{frames[a]}" for a, b in spans)


def _print_cleaning(report, names) -> None:
    """One line per camera with anything repaired: swaps, joints left out, views showing someone else."""
    cleaning = report.cleaning
    if cleaning is None:
        print("keypoints used as given (--raw)")
        return
    print("keypoints cleaned first (--raw to use them as given):")
    for c, name in enumerate(names):
        n = cleaning.counts(c)
        print(f"  {name:<12} left/right swaps repaired in {n['swapped_frames']} frames ({n['swapped_pairs']} pairs); "
              f"joints left out: {n['low_confidence']} of low confidence, {n['jumps']} jumps, {n['off_reprojection']} "
              f"off the others' triangulation; {n['other_skeleton']} frames of another skeleton left as they are")


def _print_camera(report, c: int, frames) -> None:
    cam = report.cameras[c]
    first = "" if cam.first_flagged is None else f" from frame {frames[cam.first_flagged]}"
    found = (f" ({' and '.join('within the clip' if f == 'clip' else 'against the calibration' for f in cam.found_by)})"
             if cam.found_by else "")
    suspect = f" [frames {_spans(cam.suspect_frames, frames)}]" if cam.suspect_frames else ""
    if not report.references:
        print(f"  {cam.name:<12} {cam.status.upper()}{first}{found}{suspect}: {cam.reason}")
        return
    head = cam.reason.split(" | ")[0] if not cam.reason.startswith("within the clip: ") else ""
    print(f"  {cam.name:<12} {cam.status.upper()}{first}{found}{suspect}" + (f": {head}" if head else ""))
    for label, key in (("within the clip", "start"), ("against the calibration", "calibration")):
        verdict = report.references[key].cameras[c]
        reason = verdict.reason if verdict.reason.startswith(verdict.status) else f"{verdict.status}: {verdict.reason}"
        print(f"      {label}: {reason}")


def run_drift(args) -> int:
    from cellkit.io.people.drift_report import write_drift_report

    if args.window < 4:
        raise InputError(f"--window must be at least 4 frames, got {args.window}")
    frames, names, _, models, kp, schema = _clip(args)
    report = _check(args, models, kp, names, schema)
    print(f"{len(frames)} frames, window {args.window}, compared with {COMPARED[args.reference]}; "
          f"{int(report.bystander.sum())} bystander frames")
    _print_cleaning(report, [m.name for m in models])
    for c in range(len(report.cameras)):
        _print_camera(report, c, frames)
    if args.out:
        print(f"wrote {write_drift_report(args.out, report, frames, [m.name for m in models])}")
    return 0


def run_refine(args) -> int:
    from cellkit.core.people.refinement import RefinementError, refine_extrinsics
    from cellkit.cli._files import write_calibration_over

    frames, names, calibration, models, kp, schema = _clip(args)
    start = 0 if args.from_frame is None else int(sum(f < args.from_frame for f in frames))
    report = None
    if args.cameras:
        wanted = [c.strip() for c in args.cameras.split(",") if c.strip()]
        by_kp = dict(zip(names, [m.name for m in models]))
        refine = [by_kp.get(c, c) for c in wanted]
    else:
        report = _check(args, models, kp, names, schema)
        moved = [(m.name, cam.first_flagged) for m, cam in zip(models, report.cameras) if cam.moved]
        if not moved:
            raise InputError("the drift check flags no camera as moved; name the cameras to refine with --cameras")
        if args.from_frame is None:   # the frames after the move, where the camera is where it now is
            start = min(first for _, first in moved)
        refine = [name for name, _ in moved]
        print(f"refining the camera(s) the drift check flags: {', '.join(refine)}, from frame {frames[start]}")
    if not args.raw:
        from cellkit.core.people.keypoint_cleaning import clean_keypoints

        cleaning = report.cleaning if report is not None else clean_keypoints(models, kp, schema)
        kp = cleaning.keypoints
        swaps = sum(cleaning.counts(c)["swapped_frames"] for c in range(len(models)))
        left = sum(cleaning.counts(c)[k] for c in range(len(models)) for k in ("jumps", "off_reprojection"))
        print(f"keypoints cleaned: {swaps} camera-frames with left/right swaps repaired, {left} joints left out "
              "(jumps, off the others' triangulation)")
    kp, operators = kp[:, start:], None
    if args.operators:
        kp, operators = _by_operator(args.operators, frames[start:], kp)
    bar = ProgressBar(f"refining {', '.join(refine)}", unit="iterations")
    try:
        result = refine_extrinsics(models, kp, refine, bones=schema.bones, operators=operators,
                                   max_frames=args.max_frames, progress=bar)
    except RefinementError as exc:
        raise InputError(f"{args.calibration}: {exc}") from None
    finally:
        bar.close()
    _report_refinement(result)
    for name in result.refined:
        print(f"  {name}: moved {result.rotation_deg[name]:.3f} deg, {result.translation_mm[name]:.1f} mm")
    new = {m.name: m for m in result.cameras}
    cameras = tuple(new.get(c.name, c) for c in calibration.cameras)
    metrics = {**calibration.metrics, "refined_from_people": list(result.refined)}
    out = write_calibration_over(replace(calibration, cameras=cameras, metrics=metrics), Path(args.out))
    print(f"wrote {out}")
    return 0


def _report_refinement(result) -> None:
    """Print what the fit minimised and the error a user compares, before -> after, and which improved."""
    (c0, c1), (a0, a1), (r0, r1) = result.cost, result.rms_px, result.refined_rms_px
    print(f"{result.n_frames} frames ({result.message})")
    print(f"minimised cost {_amount(c0.total)} -> {_amount(c1.total)}: {_verdict(c0.total, c1.total, 'lower')} "
          f"(robust reprojection {_amount(c0.reprojection)} -> {_amount(c1.reprojection)}, bone lengths "
          f"{_amount(c0.bones)} -> {_amount(c1.bones)}, prior {_amount(c0.prior)} -> {_amount(c1.prior)}; "
          "before: the joints fitted to the given poses)")
    verdict = _verdict(r0, r1, "improved")
    print(f"reprojection RMS over the same {result.n_compared} of {result.n_detections} detections (inliers under "
          f"{result.gate_px:.0f} px before or after): all cameras {a0:.2f} -> {a1:.2f} px; refined cameras "
          f"({', '.join(result.refined)}) {r0:.2f} -> {r1:.2f} px: {verdict}")
    f0, f1 = result.fixed_rms_px
    if verdict == "worse":
        print("  the refined cameras' RMS rose: the fit lowers its robust, confidence-weighted cost (bone lengths "
              "and prior included), not this unweighted RMS, and can trade px on doubtful detections for the "
              "confident ones; a camera that did not move has nothing to gain")
    if _verdict(a0, a1, "improved") == "worse":
        print(f"  the RMS over all cameras rose: the fixed cameras' joints move to meet the refined ones too "
              f"(fixed cameras {f0:.2f} -> {f1:.2f} px)")


def _amount(value: float) -> str:
    return f"{value:.3g}" if abs(value) < 100 else f"{value:.0f}"


def _verdict(before: float, after: float, better: str) -> str:
    """``better``, "worse" or "unchanged (within 1%)"; "not compared" where a figure is NaN."""
    if not (before == before and after == after):
        return "not compared"
    if abs(after - before) <= 0.01 * abs(before):
        return "unchanged (within 1%)"
    return better if after < before else "worse"


def _by_operator(path: str, frames: list[int], kp):
    """The frames ``path`` names an operator for, and who it is (frames it leaves out are not used: under
    another person's bone lengths they would bias the refinement)."""
    import numpy as np

    from cellkit.io.people.keypoints import read_operators

    table = read_operators(path)
    keep = np.array([f in table for f in frames], dtype=bool)
    if not keep.any():
        raise InputError(f"{path}: names no operator for any of the {len(frames)} frames used "
                         f"({frames[0]}-{frames[-1]})")
    operators = [table[f] for f, k in zip(frames, keep) if k]
    left = len(frames) - int(keep.sum())
    print(f"{len(set(operators))} operator(s) in {int(keep.sum())} frames, one length per bone each"
          + (f"; {left} frames without an operator left out" if left else ""))
    return kp[:, keep], operators


def _options(p) -> None:
    from cellkit.cli.pose import _keypoint_options

    _keypoint_options(p)
    p.add_argument("--calibration", required=True, help="cellkit calibration JSON, Pose2Sim .toml or Qualisys .qca.txt")
    p.add_argument("--camera-map", default=None, metavar="KP_NAME=CALIB_NAME,...",
                   help="which calibration camera each keypoint camera is (default: by name, else sorted order)")
    p.add_argument("--window", type=int, default=30, help="frames per sliding window (default 30)")
    p.add_argument("--reference", choices=("both", "start", "calibration"), default="both",
                   help="compare with the calibration (a move since calibrating, before the clip too) and with the "
                        "clip's first window (a move during the clip), default both, saying which found what; or "
                        "only one of them")
    p.add_argument("--raw", action="store_true",
                   help="use the keypoints as given (default: left/right swaps repaired, joints of low confidence, "
                        "jumps and joints off the other cameras' triangulation left out first)")
    p.add_argument("--min-shift", type=float, default=None, metavar="PX",
                   help="smallest displacement that counts as a move (default learned from the clip: 0.15%% of the "
                        "image diagonal or twice the clip's own block-to-block wander once its start calibrates the "
                        "statistic, before that the larger of 0.25%% of the diagonal and the keypoint noise; against "
                        "the calibration at least three times the median misfit the other cameras show)")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``drift`` and ``refine`` commands."""
    p = subparsers.add_parser("drift", help="which cameras moved, from the operator's keypoints")
    _options(p)
    p.add_argument("--out", default=None, metavar="REPORT.json", help="write the report as JSON")
    p.set_defaults(func=run_drift)
    r = subparsers.add_parser("refine", help="refine extrinsics by bundle adjustment over the operator's joints")
    _options(r)
    r.add_argument("--cameras", default=None, metavar="CAM,...",
                   help="cameras to refine (default: those the drift check flags as moved); the others stay fixed")
    r.add_argument("--from-frame", type=int, default=None, metavar="N",
                   help="use the frames from N on (default: all with --cameras; after the first flagged move without)")
    r.add_argument("--max-frames", type=int, default=1000, help="use at most this many frames (default 1000)")
    r.add_argument("--operators", default=None, metavar="CSV",
                   help="who the operator is in each frame: a CSV with columns frame and operator (or user, as "
                        "labels.csv has them); one length per bone and operator; frames it names nobody for "
                        "(or with an empty operator) are left out (default: one operator for the clip)")
    r.add_argument("--out", required=True, metavar="NEW", help="the refined calibration (cellkit JSON)")
    r.set_defaults(func=run_refine)
