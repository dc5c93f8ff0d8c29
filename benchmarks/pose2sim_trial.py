"""Pose2Sim's balancing trial: cellkit's lifting against Pose2Sim's own triangulation (on demand, not a test).

    python benchmarks/pose2sim_trial.py [--calibration qca] [--threshold 15] [--no-optimise]
                                        [--movenet KP | --videos DIR] [--jobs N]

Reference: `sample_data/pose2sim_trial/pose-3d/*.trc`, Pose2Sim's triangulation of its own BODY_25B
keypoints (`pose-associated`) with its conversion of the Qualisys calibration (Calib_qualisys.toml): per
joint it leaves out cameras until the mean reprojection error is under 15 px, drops a joint still over it
and interpolates the gap. Score: mean distance (mm) over 13 joints (nose, shoulders, elbows, wrists, hips,
knees, ankles) and every frame, after one rigid alignment (Kabsch, no scale) of the whole clip onto the
reference; a joint cellkit leaves NaN is left out of the mean (counted under "not lifted"). This measures
agreement with Pose2Sim, not accuracy: its keypoints are not ground truth (the synthetic cell in
benchmarks/lifting.py is), and with the same rule and threshold cellkit should land on Pose2Sim's points.

Rows: weighted DLT over every confident view (``--threshold 0``) and with per-joint view rejection, then
the same with the clip optimisation (`lift_clip`, 50-frame windows; the rejected views stay out of it).
With ``--videos`` MoveNet (`cellkit pose`, COCO-17) runs first on the videos (timed per frame) and its
keypoints are lifted the same way over the frames the videos have (the shipped clips: 10 frames; the
full trial, 100 frames, is in ../shared/data/pose2sim_demo/balancing_trial/videos); ``--movenet KP``
reuses such a keypoint folder.

Measured (2 cores; `cellkit pose` 0.25 s per frame wall with 2 jobs, 100 s for the 400 frames):

    BODY_25B, Calib.qca.txt           mean mm  nose   rejected   not lifted
    DLT, every confident view           40.3  145.9        0         0
    DLT, rejection 15 px                 2.1    1.9      896         6     (Calib_qualisys.toml: 0.9 mm)
    clip opt., every view               25.8   15.0        0         0
    clip opt., rejection 15 px          16.2   10.0      896         0
    MoveNet, 100 frames
    DLT, every confident view           45.3   56.7        0        22
    DLT, rejection 15 px                46.9   61.1      784        27
    clip opt., every view               44.4   54.4        0         0
    clip opt., rejection 15 px          44.8   58.0      784         0

MoveNet's joints sit elsewhere on the body than OpenPose's (hips, shoulders): a bias that no view rejection
removes.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from cellkit.core.geometry import fit_rigid
from cellkit.core.people.camera_pairing import pair_cameras
from cellkit.core.people.lifting import lift_clip, reprojection_errors, triangulate_clip
from cellkit.core.people.operator import operator_keypoints
from cellkit.core.triangulate import REJECT_THRESHOLD_PX
from cellkit.io.importers import read_pose2sim_toml, read_qualisys_qca
from cellkit.io.people.keypoints import read_keypoint_folder, read_trc

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"
TRIAL = SAMPLE / "pose2sim_trial"
CALIBRATIONS = {"qca": SAMPLE / "pose2sim_calibration" / "Calib.qca.txt",
                "toml": SAMPLE / "pose2sim_calibration" / "Calib_qualisys.toml"}
TRC_JOINTS = {"nose": "Nose", "l_shoulder": "LShoulder", "r_shoulder": "RShoulder", "l_elbow": "LElbow",
              "r_elbow": "RElbow", "l_wrist": "LWrist", "r_wrist": "RWrist", "l_hip": "LHip", "r_hip": "RHip",
              "l_knee": "LKnee", "r_knee": "RKnee", "l_ankle": "LAnkle", "r_ankle": "RAnkle"}


def reference() -> np.ndarray:
    """Pose2Sim's triangulation of the 13 joints, (100, 13, 3) mm in its own (Y-up) frame."""
    names, trc = read_trc(next((TRIAL / "pose-3d").glob("*.trc")))
    return 1000.0 * trc[:, [names.index(n) for n in TRC_JOINTS.values()]]


def keypoints(folder_path: Path, calibration):
    """(schema, frames, keypoints (C, F, J, 3), calibration cameras) of the operator (largest skeleton, tracked)."""
    folder = read_keypoint_folder(folder_path)
    kp = operator_keypoints(folder.people, list(folder.cameras), list(folder.frames), folder.schema, "largest",
                            openpose18=False)
    pairing = pair_cameras(list(folder.cameras), calibration.names)
    return folder.schema, list(folder.frames), kp, [calibration.camera(n) for n in pairing.calibration_names]


def distances(joints: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per frame and joint distance (mm) after one rigid alignment of ``joints`` onto ``ref``."""
    R, t = fit_rigid(joints, ref)
    return np.linalg.norm(joints @ R.T + t - ref, axis=-1)


def header(title: str) -> None:
    print(f"\n{title}")
    print(f"{'':<30}{'mean mm':>8}{'median':>8}{'nose':>7}{'worst joint':>18}{'rejected':>14}{'not lifted':>11}"
          f"{'reproj px':>10}{'s':>6}")


def row(label, schema, cameras, kp, ref, frames, threshold, optimise) -> None:
    t = time.perf_counter()
    if optimise:
        lifted = lift_clip(cameras, kp, reproj_threshold_px=threshold, bones=schema.bones)
    else:
        lifted = triangulate_clip(cameras, kp, reproj_threshold_px=threshold)
    seconds = time.perf_counter() - t
    ours = [schema.index(j) for j in TRC_JOINTS]
    d = distances(lifted.joints[:, ours], ref[frames])
    per_joint = np.nanmean(d, axis=0)
    worst = int(np.nanargmax(per_joint))
    err = np.where(lifted.rejected, np.nan, reprojection_errors(cameras, lifted.joints, kp, 0.3))
    n_obs = int(lifted.rejected.sum() + lifted.n_views.sum())
    print(f"{label:<30}{np.nanmean(d):>8.1f}{np.nanmedian(d):>8.1f}{per_joint[0]:>7.1f}"
          f"{list(TRC_JOINTS)[worst] + f' {per_joint[worst]:.0f}':>18}{f'{int(lifted.rejected.sum())}/{n_obs}':>14}"
          f"{int(np.isnan(d).sum()):>11}{np.nanmean(err):>10.2f}{seconds:>6.1f}")


def table(title, schema, frames, kp, cameras, ref, threshold, optimise) -> None:
    header(title)
    variants = [("DLT, every confident view", 0.0, False), (f"DLT, rejection {threshold:g} px", threshold, False)]
    if optimise:
        variants += [("clip opt., every view", 0.0, True), (f"clip opt., rejection {threshold:g} px", threshold, True)]
    for label, thr, opt in variants:
        row(label, schema, cameras, kp, ref, frames, thr, opt)


def movenet_keypoints(videos: Path, out: Path, jobs: int) -> float:
    """Run `cellkit pose` (MoveNet) on ``videos`` into ``out``; seconds per frame (wall)."""
    from cellkit.cli import main

    t = time.perf_counter()
    if main(["pose", str(videos), "--out", str(out), "--jobs", str(jobs)]) != 0:
        raise SystemExit("cellkit pose failed")
    n = sum(1 for _ in out.rglob("*.json"))
    return (time.perf_counter() - t) / max(n, 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calibration", choices=sorted(CALIBRATIONS), default="qca",
                        help="qca: Qualisys' own file (default); toml: Pose2Sim's conversion of it")
    parser.add_argument("--threshold", type=float, default=REJECT_THRESHOLD_PX, help="rejection threshold, px")
    parser.add_argument("--no-optimise", action="store_true", help="DLT rows only (the clip rows take ~15-50 s)")
    parser.add_argument("--movenet", type=Path, default=None, help="MoveNet keypoint folder from `cellkit pose`")
    parser.add_argument("--videos", type=Path, default=None, help="run `cellkit pose` on these videos first")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    path = CALIBRATIONS[args.calibration]
    calibration = read_qualisys_qca(path) if path.suffix == ".txt" else read_pose2sim_toml(path)
    ref = reference()
    schema, frames, kp, cameras = keypoints(TRIAL / "pose-associated", calibration)
    table(f"Pose2Sim's BODY_25B keypoints, {len(frames)} frames, {path.name}", schema, frames, kp, cameras, ref,
          args.threshold, not args.no_optimise)
    movenet, per_frame = args.movenet, None
    with tempfile.TemporaryDirectory() as tmp:
        if movenet is None and args.videos is not None:
            movenet = Path(tmp) / "KP"
            per_frame = movenet_keypoints(args.videos, movenet, args.jobs)
        if movenet is not None:
            schema, frames, kp, cameras = keypoints(movenet, calibration)
            timing = f", cellkit pose {per_frame:.2f} s per frame (wall, {args.jobs} jobs)" if per_frame else ""
            table(f"MoveNet keypoints ({schema.name}), {len(frames)} frames{timing}", schema, frames, kp, cameras,
                  ref, args.threshold, not args.no_optimise)


if __name__ == "__main__":
    main()
