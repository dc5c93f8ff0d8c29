"""The drift check and the refinement from people, measured (on demand, not a test).

    python benchmarks/drift.py [--seeds 2] [--users 4] [--refine-frames 1000] [--skip-refine]

Drift check (`cellkit.core.people.drift.detect_drift`, window 30, compared with the clip start):
* synthetic people cell (6 cameras, 1280 x 720): ``--users`` x 100 frames per seed, one camera bumped at
  frame 200 by 0.5 deg / 10 mm, 1 deg, 20 mm, 1 deg / 20 mm, 2 deg / 50 mm (random axis and direction),
  and the same clips unmoved;
* Pose2Sim's real balancing trial (4 cameras, 1088 x 1920, 100 frames, Calib_qualisys.toml): unmoved, and
  each camera in turn bumped from frame 50 (its detections moved as the bumped camera would see the joints
  triangulated from every camera: the calibration perturbed to stand for a move).
Per case: detection delay (frames from the bump to the frame the move is known), the estimated move, and
false alarms (a camera flagged that did not move) per 10,000 camera-frames checked.

Refinement (`cellkit.core.people.refinement.refine_extrinsics`): a camera bumped by 2 deg / 50 mm for the
whole clip, restored from ``--refine-frames`` frames, against the naive answer (OpenCV's iterative PnP of
the bumped camera against the joints DLT-triangulated by the other cameras). Printed: the error against the
true bumped pose, and (refining all cameras but two) what the unmoved refined cameras do.

Measured (2 shared cores, 2026-12-15; drift ~100 s real + ~200 s synthetic, refinement ~110 s):

    Pose2Sim, 100 frames, bump at 50     delay (frames) per camera cam_01 / 02 / 03 / 04
      unmoved                            none flagged (compared with the start; with the calibration
                                         itself 3 of 4 are flagged: it disagrees with the detections)
      0.5 deg 10 mm                      missed / 31 / 33 / 32
      1 deg                              missed / 14 / 20 / 22   (estimates 1.21-1.38 deg, rotation only)
      20 mm                              missed on all four
      1 deg 20 mm                        missed / 17 / 19 / 20
      2 deg 50 mm                        missed / 10 / 14 / 20
      false alarms                       0 in 6,400 camera-frames (cam_01's keypoint noise, 12-22 px,
                                         sets its threshold above a 1 deg move of it)
    synthetic, 2 seeds x 400 frames, bump at 200 (compared with the start; with the calibration: the same
    within a few frames)
      0.5 deg 10 mm                      missed, 23
      1 deg                              16, 27      (estimates 1.08-1.10 deg)
      20 mm                              120, 100    (estimates 21.3, 20.6 mm)
      1 deg 20 mm                        18, 16
      2 deg 50 mm                        8, 12       (estimates 2.09 deg 51.1 mm, 1.96 deg 47.6 mm)
      false alarms                       0 in 24,800 camera-frames
    refinement, cam3 bumped 2 deg 50 mm, 1000 frames      deg     mm
      naive PnP against the others' DLT                   0.052   5.0
      bundle adjustment of cam3 (89 s)                    0.049   3.7
      all but cam1, cam2 refined (300 frames): cam3 0.052 deg 3.9 mm; unmoved cam4 0.183 deg 0.1 mm,
      cam5 0.008 deg 0.1 mm, cam6 0.154 deg 5.3 mm (worse: refine only the moved camera)
    why (cam3..cam6 refined over 300 frames, seed 7, cam3 bumped; /tmp script, 2026-12-15): the clip holds
    several operators of different heights (n_users = frames / 100), so one length per bone is wrong by
    +-6% and biases the joints the free cameras follow:
      3 operators, one length per bone     cam3 0.129 deg 7.5 mm; cam4 0.002; cam5 0.003; cam6 0.045 deg 1.4 mm
      3 operators, no bone term            cam3 0.046 deg 2.7 mm; cam4 0.003; cam5 0.001; cam6 0.002 deg 0.1 mm
      1 operator, one length per bone      cam3 0.020 deg 1.2 mm; cam4 0.003; cam5 0.001; cam6 0.001 deg 0.0 mm

Drift check with the window fitting rotation AND translation (residual_field.window_scan(dof=6), ridge
0.01) and the threshold at 0.8 of the keypoint noise (python benchmarks/versus.py HEAD benchmarks/drift.py
-- --skip-refine, against the rotation-only default above; 2026-12-15): synthetic 20 mm flagged in 27 / 95
frames (was 120 / 100), 1 deg 9 / 21 (16 / 27), 0.5 deg 10 mm missed / 15 (missed / 23), 2 deg 50 mm
6 / 8 (8 / 12); Pose2Sim 20 mm 47 / 48 / missed / missed (all missed); but false alarms 1 in 24,800
synthetic (cam2 beside the bumped cam5) and 5 in 6,400 Pose2Sim camera-frames (cam_04 whenever cam_02
moved: two views left), so it is not the default. A 20 mm move of a camera 2.7 m from the operator
(f = 643 px) moves its detections 4.3-5.0 px RMS, 1.2 px of them only a translation explains; an
unmoved camera's 30-frame window wanders 0.6-2.2 px, and the threshold is 4.6-5.4 px: within 30 frames
needs a threshold near 2.5 px, which only the statistic (never significant on the unmoved synthetic
clips) could stand in for, not on Pose2Sim (statistic 44-408 unmoved).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from cellkit.core.geometry import rotation_angle_deg
from cellkit.core.people.drift import detect_drift
from cellkit.core.people.keypoints import OPENPOSE18
from cellkit.core.people.lifting import triangulate_clip
from cellkit.core.people.operator import operator_keypoints
from cellkit.core.people.camera_pairing import pair_cameras
from cellkit.core.people.refinement import refine_extrinsics
from cellkit.core.synth.drift import bump_camera, bump_detections, bumped_camera
from cellkit.core.synth.people import synthesize_people
from cellkit.core.triangulate import triangulate_cameras
from cellkit.io.importers import read_pose2sim_toml
from cellkit.io.people.keypoints import read_keypoint_folder

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"
MOVES = ((0.5, 10.0), (1.0, 0.0), (0.0, 20.0), (1.0, 20.0), (2.0, 50.0))


class Tally:
    def __init__(self):
        self.false, self.checked, self.rows = 0, 0, []

    def add(self, label, report, moved, at, n_frames):
        for c, cam in enumerate(report.cameras):
            if c == moved:
                continue
            self.checked += n_frames
            self.false += bool(cam.moved)
        if moved is None:
            flagged = [cam.name for cam in report.cameras if cam.moved]
            self.rows.append(f"{label:<34} unmoved: flagged {flagged or 'none'}")
            return
        cam = report.cameras[moved]
        delay = "missed" if cam.first_flagged is None else f"{cam.first_flagged - at:4d} frames"
        self.rows.append(f"{label:<34} {cam.name}: {cam.status:<8} delay {delay}  estimate {cam.rotation_deg:5.2f} deg "
                         f"{cam.translation_mm:6.1f} mm  others flagged: "
                         f"{[o.name for i, o in enumerate(report.cameras) if i != moved and o.moved] or 'none'}")

    def rate(self):
        return 1e4 * self.false / max(self.checked, 1)


def synthetic(seeds, users, reference="start"):
    tally, t0 = Tally(), time.perf_counter()
    found = {}
    for seed in range(seeds):
        ds = synthesize_people(seed=seed, n_users=users)
        F = ds.keypoints.shape[1]
        tally.add(f"synthetic seed {seed}", detect_drift(ds.cameras, ds.keypoints, reference=reference), None, 0, F)
        for k, (rot, tr) in enumerate(MOVES):
            cam = ds.names[(seed + k) % len(ds.names)]
            moved, _ = bump_camera(ds, cam, rot, tr, from_frame=200, seed=seed * 10 + k)
            report = detect_drift(ds.cameras, moved.keypoints, reference=reference)
            c = ds.names.index(cam)
            tally.add(f"synthetic seed {seed}, {rot} deg {tr:g} mm", report, c, 200, F)
            found.setdefault((rot, tr), []).append(report.cameras[c].first_flagged is not None
                                                   and report.cameras[c].first_flagged - 200 <= 30)
    print(f"\nsynthetic cell, compared with the {reference} ({time.perf_counter() - t0:.0f} s)")
    print("\n".join(tally.rows))
    print(f"false alarms: {tally.false} in {tally.checked} camera-frames = {tally.rate():.1f} per 10,000")
    print("flagged within 30 frames: " + ", ".join(f"{r} deg {t:g} mm {sum(v)}/{len(v)}" for (r, t), v in found.items()))


def real():
    folder = read_keypoint_folder(SAMPLE / "pose2sim_trial" / "pose-associated")
    kp = operator_keypoints(folder.people, list(folder.cameras), list(folder.frames), folder.schema, openpose18=False)
    calib = read_pose2sim_toml(SAMPLE / "pose2sim_calibration" / "Calib_qualisys.toml")
    cams = [calib.camera(n) for n in pair_cameras(list(folder.cameras), calib.names).calibration_names]
    joints = triangulate_clip(cams, kp).joints
    tally, t0 = Tally(), time.perf_counter()
    F = kp.shape[1]
    for reference in ("start", "calibration"):
        report = detect_drift(cams, kp, reference=reference)
        flagged = [c.name for c in report.cameras if c.moved]
        print(f"Pose2Sim unmoved, compared with the {reference}: flagged {flagged or 'none'}")
        if reference == "start":
            tally.add("Pose2Sim unmoved", report, None, 0, F)
    for rot, tr in MOVES:
        for c in range(len(cams)):
            bumped = bumped_camera(cams[c], rot, tr, seed=c)
            moved = kp.copy()
            moved[c, 50:] = bump_detections(cams[c], bumped, kp[c, 50:], joints[50:])
            tally.add(f"Pose2Sim, {rot} deg {tr:g} mm", detect_drift(cams, moved), c, 50, F)
    print(f"\nPose2Sim balancing trial ({time.perf_counter() - t0:.0f} s)")
    print("\n".join(tally.rows))
    print(f"false alarms: {tally.false} in {tally.checked} camera-frames = {tally.rate():.1f} per 10,000")


def naive_pnp(cameras, kp, c):
    others = [i for i in range(len(cameras)) if i != c]
    conf = kp[..., 2] >= 0.3
    pts = np.where(conf[others][..., None], kp[others, ..., :2], np.nan).reshape(len(others), -1, 2)
    X = triangulate_cameras([cameras[i] for i in others], pts, np.where(conf[others], kp[others, ..., 2], 0.0).reshape(len(others), -1))
    uv = np.where(conf[c][..., None], kp[c, ..., :2], np.nan).reshape(-1, 2)
    ok = np.isfinite(X).all(1) & np.isfinite(uv).all(1)
    cam = cameras[c]
    _, rv, tv = cv2.solvePnP(X[ok], uv[ok], cam.K, cam.dist, cv2.Rodrigues(cam.R)[0], cam.t.reshape(3, 1).copy(),
                             True, cv2.SOLVEPNP_ITERATIVE)
    return replace(cam, R=cv2.Rodrigues(rv)[0], t=tv.ravel())


def refinement(frames):
    ds = synthesize_people(seed=7, n_users=max(1, round(frames / 100)))
    true = {cam.name: cam for cam in ds.cameras}
    moved, bumped = bump_camera(ds, "cam3", 2.0, 50.0, from_frame=0, seed=11)
    true["cam3"] = bumped
    err = lambda cam: (rotation_angle_deg(cam.R, true[cam.name].R), np.linalg.norm(cam.center - true[cam.name].center))  # noqa: E731
    c = ds.names.index("cam3")
    print(f"\nrefinement: cam3 bumped 2 deg / 50 mm, {moved.keypoints.shape[1]} frames")
    print(f"{'':<36}{'deg':>8}{'mm':>8}")
    print(f"{'given calibration':<36}{err(ds.cameras[c])[0]:8.3f}{err(ds.cameras[c])[1]:8.1f}")
    t0 = time.perf_counter()
    pnp = naive_pnp(ds.cameras, moved.keypoints, c)
    print(f"{'naive: PnP against the others DLT':<36}{err(pnp)[0]:8.3f}{err(pnp)[1]:8.1f}   ({time.perf_counter() - t0:.1f} s)")
    t0 = time.perf_counter()
    res = refine_extrinsics(ds.cameras, moved.keypoints, ["cam3"], bones=OPENPOSE18.bones)
    r, m = err(res.cameras[c])
    print(f"{'bundle adjustment, cam3 only':<36}{r:8.3f}{m:8.1f}   ({time.perf_counter() - t0:.0f} s, RMS "
          f"{res.rms_px[0]:.2f} -> {res.rms_px[1]:.2f} px; {res.message})")
    print(f"  ratio naive / BA: rotation {err(pnp)[0] / r:.1f}x, translation {err(pnp)[1] / m:.1f}x")
    free = ds.names[2:]
    t0 = time.perf_counter()
    res = refine_extrinsics(ds.cameras, moved.keypoints, free, bones=OPENPOSE18.bones, max_frames=300)
    print(f"bundle adjustment of {', '.join(free)} (cam1, cam2 fixed), 300 frames "
          f"({time.perf_counter() - t0:.0f} s):")
    for cam in res.cameras:
        if cam.name in free:
            before = err(ds.cameras[ds.names.index(cam.name)]) if cam.name != "cam3" else err(ds.cameras[c])
            print(f"  {cam.name}: {before[0]:.3f} deg {before[1]:.1f} mm -> {err(cam)[0]:.3f} deg {err(cam)[1]:.1f} mm")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--users", type=int, default=4)
    p.add_argument("--refine-frames", type=int, default=1000)
    p.add_argument("--skip-refine", action="store_true")
    p.add_argument("--skip-drift", action="store_true")
    p.add_argument("--skip-real", action="store_true")
    p.add_argument("--reference", choices=("start", "calibration"), default="start",
                   help="what the synthetic clips are compared with (the real one: both are printed)")
    args = p.parse_args()
    if not args.skip_drift:
        if not args.skip_real:
            real()
        synthetic(args.seeds, args.users, args.reference)
    if not args.skip_refine:
        refinement(args.refine_frames)


if __name__ == "__main__":
    main()
