"""`cellkit pose | views | lift`: 2-D pose estimation, view selection and 3-D lifting over the data contract."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from cellkit.cli._progress import ProgressBar, add_executor_options, executor_for
from cellkit.core.errors import InputError


def run_pose(args) -> int:
    from cellkit.io.people.pose_inference import estimate_poses

    options = {"input_size": args.input_size} if args.model.startswith("movenet") and args.input_size else {}
    bar = ProgressBar(f"{args.model} poses")
    try:
        with executor_for(args.jobs, args.scheduler) as executor:
            n = estimate_poses(args.input, args.out, args.model, args.model_dir, executor=executor,
                               progress=bar, resume=args.resume, track=args.track, **options)
    finally:
        bar.close()
    print(f"wrote {n} keypoint files to {args.out}")
    return 0


def _operator(args, cameras=None, openpose18=True):
    """(folder, cameras, frames, keypoints (C, F, J, 3)) of the operator from a keypoint folder."""
    from cellkit.core.people.operator import operator_keypoints
    from cellkit.io.people.keypoints import read_keypoint_folder

    folder = read_keypoint_folder(args.keypoints, schema=args.schema, cameras=cameras, strict=not args.lenient)
    for problem in folder.problems:
        print(f"warning: {problem}", file=sys.stderr)
    kp = operator_keypoints(folder.people, list(folder.cameras), list(folder.frames), folder.schema,
                            args.operator, openpose18=openpose18)
    return folder, list(folder.cameras), list(folder.frames), kp


def _labelled(args):
    from cellkit.core.people.view_selection import view_features, zone_labels
    from cellkit.io.people.keypoints import read_labels, read_zone_map

    folder, cameras, frames, kp = _operator(args)
    labels = read_labels(args.labels)
    keep = [i for i, f in enumerate(frames) if f in labels]
    unlabelled = len(frames) - len(keep)
    if not keep:
        raise InputError(f"{args.labels}: none of the {len(frames)} keypoint frames has a label")
    if unlabelled:
        print(f"warning: {unlabelled} keypoint frame(s) have no label and are left out", file=sys.stderr)
    users = [labels[frames[i]][0] for i in keep]
    zones = [labels[frames[i]][1] for i in keep]
    targets = zone_labels(zones, read_zone_map(args.zone_map), cameras)
    return cameras, view_features(kp[:, keep]), targets, users


def run_views_evaluate(args) -> int:
    from cellkit.core.people.view_selection import evaluate_views

    cameras, X, Y, users = _labelled(args)
    bar = ProgressBar("leave-one-user-out folds" if args.folds == "users" else "80/20 split", unit="fold")
    try:
        with executor_for(args.jobs, args.scheduler) as executor:
            ev = evaluate_views(X, Y, users, cameras, args.folds, n_estimators=args.trees, seed=args.seed,
                                top_k=args.top_k, executor=executor, progress=bar)
    finally:
        bar.close()
    print(f"{'fold':<12}{'precision':>10}{'recall':>10}{'accuracy':>10}{'nDCG':>10}{'frames':>8}")
    for r in ev.rows:
        print(f"{r['fold']:<12}{r['precision']:>10.3f}{r['recall']:>10.3f}{r['accuracy']:>10.3f}{r['ndcg']:>10.3f}{r['n_frames']:>8}")
    m = ev.mean
    print(f"{'mean':<12}{m['precision']:>10.3f}{m['recall']:>10.3f}{m['accuracy']:>10.3f}{m['ndcg']:>10.3f}")
    kinds = ev.importance_by_kind()
    print("importance by feature kind: " + ", ".join(f"{k} {v:.3f}" for k, v in kinds.items()))
    if args.out:
        top = np.argsort(-ev.importances)[:20]
        doc = {"folds": args.folds, "rows": [{**r, "fold": str(r["fold"])} for r in ev.rows], "mean": m,
               "importance_by_kind": kinds,
               "top_features": [{"name": ev.feature_names[i], "importance": float(ev.importances[i])} for i in top]}
        Path(args.out).write_text(json.dumps(doc, indent=1))
        print(f"wrote {args.out}")
    return 0


def run_views_train(args) -> int:
    from cellkit.core.people.view_selection import train_view_selector
    from cellkit.io.people.models import save_view_model

    cameras, X, Y, _ = _labelled(args)
    model = train_view_selector(X, Y, cameras, n_estimators=args.trees, seed=args.seed)
    print(f"trained on {len(X)} frames of {len(cameras)} cameras; wrote {save_view_model(model, args.model_out)}")
    return 0


def run_views_predict(args) -> int:
    from cellkit.core.people.view_selection import select_views, view_features
    from cellkit.io.people.keypoints import read_keypoint_folder, write_selection
    from cellkit.io.people.models import load_view_model

    model = load_view_model(args.model)
    available = read_keypoint_folder(args.keypoints, schema=args.schema, strict=False).cameras
    missing = [c for c in model.cameras if c not in available]
    if missing:
        raise InputError(f"{args.keypoints}: the model was trained on {len(model.cameras)} cameras "
                         f"({', '.join(model.cameras)}) but camera(s) {', '.join(missing)} have no keypoints")
    _, cameras, frames, kp = _operator(args, cameras=list(model.cameras))
    proba = model.predict_proba(view_features(kp))
    selected = select_views(proba, args.threshold, args.top_k)
    out = Path(args.out or "selection.json")
    write_selection(out, cameras, frames, proba, selected)
    print(f"{len(frames)} frames; cameras selected per frame: mean {selected.sum(1).mean():.2f}; wrote {out}")
    return 0


def _read_any_calibration(path: str):
    from cellkit.io.calibration_file import read_calibration
    from cellkit.io.importers import read_pose2sim_toml, read_qualisys_qca

    p = Path(path)
    if p.suffix == ".toml":
        return read_pose2sim_toml(p)
    if p.suffix in (".qca", ".txt", ".xml"):
        return read_qualisys_qca(p)
    return read_calibration(p)


def _match_cameras(kp_cameras: list[str], calibration, camera_map: str | None = None) -> list:
    """Calibration camera per keypoint camera (`cellkit.core.people.camera_pairing`); prints a pairing
    that did not go by name."""
    from cellkit.core.people.camera_pairing import BY_NAME, CameraPairingError, pair_cameras, parse_camera_map

    try:
        mapping = parse_camera_map(camera_map) if camera_map is not None else None
        pairing = pair_cameras(kp_cameras, calibration.names, mapping)
    except CameraPairingError as exc:
        raise InputError(f"--camera-map: {exc}" if camera_map is not None else f"{exc} with --camera-map") from None
    if pairing.method != BY_NAME:
        print(f"cameras paired by {pairing.method}: {pairing.describe()}")
    return [calibration.camera(name) for name in pairing.calibration_names]


def run_lift(args) -> int:
    from cellkit.core.people.lifting import lift_clip, reprojection_errors
    from cellkit.core.triangulate import REJECT_THRESHOLD_PX
    from cellkit.io.people.keypoints import read_selection, write_joints_json, write_trc

    threshold = REJECT_THRESHOLD_PX if args.reproj_threshold is None else args.reproj_threshold
    if not threshold >= 0:
        raise InputError(f"--reproj-threshold must be >= 0 px (0 = no view rejection), got {threshold:g}")
    folder, cameras, frames, kp = _operator(args, openpose18=False)
    calibration = _read_any_calibration(args.calibration)
    if args.old_camera_map is not None:
        if args.camera_map is not None:
            raise InputError("--cameras is the old name of --camera-map: give one of them")
        print("note: `lift --cameras` is now `--camera-map` (as in `cellkit drift`; `--cameras` names cameras to "
              "act on)", file=sys.stderr)
        args.camera_map = args.old_camera_map
    models = _match_cameras(cameras, calibration, args.camera_map)
    selection = None
    if args.selection:
        sel_cameras, chosen = read_selection(args.selection)
        selection = np.array([[c in chosen.get(f, set(cameras)) for c in cameras] for f in frames])
    if args.clean:
        from cellkit.core.people.keypoint_cleaning import clean_keypoints

        cleaning = clean_keypoints(models, kp, folder.schema, args.min_confidence, threshold or None)
        kp = cleaning.keypoints
        counts = [cleaning.counts(c) for c in range(len(models))]
        print(f"keypoints cleaned: {sum(n['swapped_frames'] for n in counts)} camera-frames with left/right swaps "
              f"repaired, {sum(n['jumps'] + n['off_reprojection'] for n in counts)} joints left out (jumps, off the "
              "others' triangulation)")
    lifted = lift_clip(models, kp, selection, optimise=not args.no_optimise, min_confidence=args.min_confidence,
                       reproj_threshold_px=threshold, bones=folder.schema.bones)
    err = np.where(lifted.rejected, np.nan, reprojection_errors(models, lifted.joints, kp, args.min_confidence))
    rejected = (f"{int(lifted.rejected.sum())} views rejected (joint's mean reprojection over "
                f"{threshold:g} px)" if threshold > 0 else "view rejection off")
    print(f"{len(frames)} frames, {kp.shape[2]} joints ({folder.schema.name}): reprojection {np.nanmean(err):.2f} px mean, "
          f"{np.nanmedian(err):.2f} px median over the views used; {rejected}; "
          f"{int(lifted.fell_back.sum())} joints fell back to every confident view; "
          f"{int(np.isnan(lifted.joints).any(-1).sum())} joints not lifted")
    out = Path(args.out)
    if out.suffix == ".trc":
        write_trc(out, lifted.joints, list(folder.schema.joints), frames, args.rate)
    else:
        write_joints_json(out, lifted.joints, list(folder.schema.joints), frames, schema=folder.schema.name,
                          calibration=str(args.calibration))
    print(f"wrote {out}")
    return 0


def _keypoint_options(p) -> None:
    p.add_argument("--keypoints", required=True, metavar="KP", help="folder KP/<camera>/<frame>.json")
    p.add_argument("--schema", default=None, help="joint order of the files (default: from the joint count)")
    p.add_argument("--operator", choices=("largest", "lowest_neck"), default="largest",
                   help="who the operator is: the largest skeleton, tracked (default), or the seed's lowest neck")
    p.add_argument("--lenient", action="store_true", help="skip unreadable keypoint files (listed as warnings)")


def _label_options(p) -> None:
    p.add_argument("--labels", required=True, help="CSV with columns frame,user,zone")
    p.add_argument("--zone-map", required=True, help='JSON {"zone": ["camera", ...]}')
    p.add_argument("--trees", type=int, default=100, help="trees per camera forest (default 100)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the forests (default 0)")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``pose``, ``views`` and ``lift`` commands."""
    p = subparsers.add_parser("pose", help="2-D poses of images or videos -> OpenPose JSON (KP/<camera>/<frame>.json)")
    p.add_argument("input", help="a video or image, or a folder of videos / camera folders of images")
    p.add_argument("--model", choices=("movenet", "movenet-int8", "blazepose"), default="movenet",
                   help="movenet: MoveNet MultiPose, COCO-17, up to 6 people (default); movenet-int8: the same with "
                        "an int8 backbone (faster on CPUs with VNNI); blazepose: BlazePose, MediaPipe-33, one person")
    p.add_argument("--out", required=True, metavar="KP", help="output keypoint folder")
    p.add_argument("--model-dir", default=None, help="folder with the ONNX files (default: sample_data/models)")
    p.add_argument("--input-size", type=int, default=None, help="MoveNet input size (256 default; 512 for small people)")
    p.add_argument("--resume", action="store_true", help="keep keypoint files that already exist")
    p.add_argument("--track", type=int, default=None, metavar="PX",
                   help="MoveNet: search a crop around the previous frame's operator, fed to the network at this "
                        "longer side (e.g. 192); only the people in the crop are written")
    add_executor_options(p)
    p.set_defaults(func=run_pose)

    views = subparsers.add_parser("views", help="pose-guided view selection (random forest per camera)")
    vsub = views.add_subparsers(dest="views_command", required=True)
    ev = vsub.add_parser("evaluate", help="cross-validate: per-user table of precision, recall, accuracy, nDCG")
    _keypoint_options(ev)
    _label_options(ev)
    ev.add_argument("--folds", choices=("users", "split"), default="users", help="leave-one-user-out (default) or an 80/20 split")
    ev.add_argument("--top-k", type=int, default=None, help="select at most K cameras per frame")
    ev.add_argument("--out", default=None, help="write the table as JSON")
    add_executor_options(ev)
    ev.set_defaults(func=run_views_evaluate)
    tr = vsub.add_parser("train", help="train on every labelled frame and save the model")
    _keypoint_options(tr)
    _label_options(tr)
    tr.add_argument("--model-out", required=True, help="model file (.skops, or .joblib)")
    tr.set_defaults(func=run_views_train)
    pr = vsub.add_parser("predict", help="probability and selection per frame and camera")
    _keypoint_options(pr)
    pr.add_argument("--model", required=True, help="model file from `views train`")
    pr.add_argument("--threshold", type=float, default=0.5,
                    help="a camera is selected when its probability is over this (default 0.5)")
    pr.add_argument("--top-k", type=int, default=None, help="select at most K cameras per frame")
    pr.add_argument("--out", default=None, help="selection JSON (default selection.json)")
    pr.set_defaults(func=run_views_predict)

    lf = subparsers.add_parser("lift", help="3-D joints per frame from the keypoints of calibrated cameras")
    _keypoint_options(lf)
    lf.add_argument("--calibration", required=True, help="cellkit calibration JSON, Pose2Sim .toml or Qualisys .qca.txt")
    lf.add_argument("--selection", default=None, help="selection JSON from `views predict` (default: every camera)")
    lf.add_argument("--out", required=True, help="output .json or .trc")
    lf.add_argument("--no-optimise", action="store_true", help="weighted DLT only, no clip optimisation")
    lf.add_argument("--min-confidence", type=float, default=0.3,
                    help="keypoints under this confidence are not used (default 0.3, Pose2Sim's)")
    lf.add_argument("--camera-map", default=None, metavar="KP_NAME=CALIB_NAME,...",
                    help="which calibration camera each keypoint camera is (default: by name; when the names "
                         "differ and the counts match, by sorted order, printed); as in `cellkit drift`")
    lf.add_argument("--cameras", dest="old_camera_map", default=None, help=argparse.SUPPRESS)  # before --camera-map
    lf.add_argument("--reproj-threshold", type=float, default=None, metavar="PX",
                    help="per joint, leave out views while the mean reprojection error of its views is over PX "
                         "and more than two remain; a joint still over it is not lifted by the DLT "
                         "(default 15, Pose2Sim's; 0 = every confident view)")
    lf.add_argument("--rate", type=float, default=30.0, help="frame rate for TRC times (default 30)")
    lf.add_argument("--clean", action="store_true",
                    help="repair left/right swaps and leave out jumping joints and joints off the other cameras' "
                         "triangulation first, as `cellkit drift` does (off by default: on Pose2Sim's own keypoints "
                         "it moves the joints 0.9 -> 5.0 mm from Pose2Sim's triangulation; with +3 px and swap "
                         "bursts added, 51.7 -> 47.1 mm)")
    lf.set_defaults(func=run_lift)
