"""The drift check and the refinement from people, measured (on demand, not a test).

    python benchmarks/drift.py [--seeds 2] [--first-seed 0] [--users 4] [--moves K ...] [--skip-real]
                               [--refine-frames 1000] [--noise 1 2] [--skip-refine] [--noise-level]

Drift check (`cellkit.core.people.drift.detect_drift`, compared with the clip start; the figures below were
measured before the keypoint cleaning, the verdict that must hold up and the comparison with both references
that `cellkit drift` now runs by default: see benchmarks/drift_noisy.py for those, on noisy keypoints):
* synthetic people cell (6 cameras, 1280 x 720, window 30): ``--users`` x 100 frames per seed, one camera
  bumped at frame 200 by 0.5 deg / 10 mm, 1 deg, 20 mm, 1 deg / 20 mm, 2 deg / 50 mm (random axis and
  direction), and the same clips unmoved;
* Pose2Sim's real balancing trial (4 cameras, 1088 x 1920, 100 frames, Calib_qualisys.toml), windows 30
  and 15: unmoved, and each camera in turn bumped from frame 50 (its detections moved as the bumped camera
  would see the joints triangulated from every camera: the calibration perturbed to stand for a move).
Per case: detection delay (frames from the bump to the frame the move is known), the estimated move, and
false alarms (a camera flagged that did not move) per 10,000 camera-frames checked.

Keypoint noise (``--noise-level``): median reprojection error of the joints triangulated from every view,
as a share of the operator's apparent height, real against synthetic at noise factors ``--noise``.

Refinement (`cellkit.core.people.refinement.refine_extrinsics`, one length per bone and operator): a
camera bumped by 2 deg / 50 mm for the whole clip, restored from ``--refine-frames`` frames at each keypoint
noise factor, against the naive answer (OpenCV's iterative PnP of the bumped camera against the joints
DLT-triangulated by the other cameras); at the first factor also all cameras but two refined, with one
length per bone and with one per bone and operator, and what the unmoved refined cameras do.

Measured (2 shared cores, 2026-12-15). Drift check, before (335a0c0: threshold the keypoint noise) and
after (the window statistic calibrated on the reference: dispersion of consecutive 30-frame blocks pooled
over the cameras, an F test; 0.15% of the diagonal then suffices; leave-out attribution with suspects),
one run each (python benchmarks/drift.py --skip-refine):

    delay (frames)             synthetic seeds 0, 1      Pose2Sim cam_01 / 02 / 03 / 04, window 30
                               before      after         before                    after
      0.5 deg 10 mm            missed, 23  77, 11        missed / 31 / 33 / 32     missed / missed / missed / 32
      1 deg                    16, 27      16, 23        missed / 14 / 20 / 22     missed / 14 / 20 / 22
      20 mm                    120, 100    20, 16        missed on all four        missed on all four
      1 deg 20 mm              18, 16      18, 16        missed / 17 / 19 / 20     missed / 17 / 19 / 20
      2 deg 50 mm              8, 12       8, 11         missed / 10 / 14 / 20     missed / 10 / 14 / 20
      false alarms             0 in 24,800 0 in 24,800   0 in 6,400                0 in 6,400
    after, seeds 2, 3 (--first-seed 2): 0.5 deg 10 mm not-enough-evidence (ambiguous with cam1) / 18,
    1 deg 11 / 8, 20 mm 12 / 17, 1 deg 20 mm 8 / 12, 2 deg 50 mm 9 / 12; 0 false alarms in 24,800 (before
    the ambiguity rule, 1: cam1 flagged for cam3's 0.5 deg 10 mm).
    The synthetic estimates (after): 20 mm as 19.2 / 18.0 mm (0.13 / 0.05 deg), 1 deg as 1.10 / 1.09 deg,
    2 deg 50 mm as 2.09 deg 51.1 mm / 1.96 deg 47.3 mm. On Pose2Sim's 100 frames a 30-frame window never
    has the four reference blocks a calibration needs, so the check stays with the keypoint-noise threshold
    there (12-17 px: a 20 mm move there shifts 3-5 px, within the unmoved wander of 4.6-6.6 px; not
    detectable from this clip). With window 15 the reference calibrates from frame 74 (dispersion 9.3: the
    real detections wander nine times more than frames as independent units say; 1-2 on the synthetic
    cell): 1 deg flagged not-enough-evidence / 9 / 12 / 15, 1 deg 20 mm missed / 10 / 12 / 15, 2 deg 50 mm
    not-enough-evidence / 7 / 8 / 15, 0.5 deg 10 mm missed except cam_04 (21), 20 mm missed; 0 false alarms
    in 6,400 (before the leave-out attribution: 14, neighbours of a moved camera flagged with it).
    Scoring every camera against the larger of its own and the pooled dispersion (not kept) cost the
    synthetic 20 mm its detection (missed / 24) and 1 deg (25 / 32).

Keypoint noise (python benchmarks/drift.py --noise-level --noise 1 1.5 2 3): Pose2Sim cam_01..04 1.30 /
1.06 / 2.20 / 1.11% of the apparent height (4 views); the synthetic cell at factor 1 0.85-1.06% with 6
views, 0.62-0.83% with its first 4 (the fairer comparison: fewer views absorb more of the noise); factor 2:
1.16-1.56% (4 views), factor 3: 1.45-2.02%. The tests' keypoints are 1.5-2x cleaner than Pose2Sim's
(3x than its worst camera); factor 2 is the realistic level.

Refinement, cam3 bumped 2 deg 50 mm, 1000 frames, 10 operators (python benchmarks/drift.py --skip-drift
--noise 1 2 3):
    noise factor                         naive PnP         bundle adjustment    naive / BA
      1 (the tests)                      0.052 deg 5.0 mm  0.035 deg 2.4 mm     1.5x, 2.1x   (186 s)
      2 (Pose2Sim's level)               0.148 deg 17.6 mm 0.071 deg 4.2 mm     2.1x, 4.2x   (291 s)
      3 (Pose2Sim's worst camera)        0.294 deg 38.2 mm 0.146 deg 7.4 mm     2.0x, 5.2x   (734 s, 100
                                                                                iterations, not converged)
    cam3..cam6 refined (cam1, cam2 fixed), 300 frames, factor 1:
      one length per bone              cam3 0.052 deg 3.9 mm; unmoved cam4 0.183 deg 0.1 mm, cam5 0.008 deg
                                       0.1 mm, cam6 0.154 deg 5.3 mm (15 s)
      one per bone and operator        cam3 0.048 deg 2.1 mm; unmoved cam4 0.004 deg 0.1 mm, cam5 0.003 deg
                                       0.2 mm, cam6 0.005 deg 0.1 mm (71 s)

Drift check with the window fitting rotation AND translation (residual_field.window_scan(dof=6), ridge
0.01) and the threshold at 0.8 of the keypoint noise (measured before the calibration above, against
335a0c0's numbers): synthetic 20 mm flagged in 27 / 95 frames, but false alarms 1 in 24,800 synthetic and
5 in 6,400 Pose2Sim camera-frames; with the calibrated statistic, 6 dof (not kept) flagged a camera 125
frames before its move and another beside it (2 in 16,800), so detection stays with a rotation.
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
from cellkit.core.people.operator import operator_keypoints, skeleton_size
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


def synthetic(seeds, users, reference="start", moves=None, first_seed=0):
    tally, t0 = Tally(), time.perf_counter()
    found = {}
    for seed in range(first_seed, first_seed + seeds):
        ds = synthesize_people(seed=seed, n_users=users)
        F = ds.keypoints.shape[1]
        tally.add(f"synthetic seed {seed}", detect_drift(ds.cameras, ds.keypoints, reference=reference), None, 0, F)
        for k, (rot, tr) in enumerate(MOVES):
            if moves is not None and k not in moves:
                continue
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


def pose2sim():
    """Pose2Sim's trial: cameras, operator keypoints (C, F, J, 3), schema."""
    folder = read_keypoint_folder(SAMPLE / "pose2sim_trial" / "pose-associated")
    kp = operator_keypoints(folder.people, list(folder.cameras), list(folder.frames), folder.schema, openpose18=False)
    calib = read_pose2sim_toml(SAMPLE / "pose2sim_calibration" / "Calib_qualisys.toml")
    cams = [calib.camera(n) for n in pair_cameras(list(folder.cameras), calib.names).calibration_names]
    return cams, kp, folder.schema


def real(windows=(30, 15)):
    cams, kp, _ = pose2sim()
    joints = triangulate_clip(cams, kp).joints
    F = kp.shape[1]
    for reference in ("start", "calibration"):
        report = detect_drift(cams, kp, reference=reference)
        flagged = [c.name for c in report.cameras if c.moved]
        print(f"Pose2Sim unmoved, compared with the {reference}: flagged {flagged or 'none'}")
    for window in windows:
        tally, t0 = Tally(), time.perf_counter()
        report = detect_drift(cams, kp, window=window)
        tally.add("Pose2Sim unmoved", report, None, 0, F)
        calibrated = [f"{c.name} {'never' if c.calibrated_from is None else c.calibrated_from} "
                      f"(dispersion {c.dispersion:.1f})" for c in report.cameras]
        for rot, tr in MOVES:
            for c in range(len(cams)):
                bumped = bumped_camera(cams[c], rot, tr, seed=c)
                moved = kp.copy()
                moved[c, 50:] = bump_detections(cams[c], bumped, kp[c, 50:], joints[50:])
                tally.add(f"Pose2Sim, {rot} deg {tr:g} mm", detect_drift(cams, moved, window=window), c, 50, F)
        print(f"\nPose2Sim balancing trial, window {window} ({time.perf_counter() - t0:.0f} s); unmoved, statistic "
              f"calibrated from frame: {', '.join(calibrated)}")
        print("\n".join(tally.rows))
        print(f"false alarms: {tally.false} in {tally.checked} camera-frames = {tally.rate():.1f} per 10,000")


def _reprojection_share(cameras, kp, schema=None):
    """Per camera: median reprojection error of the joints triangulated from every camera (px) and its share
    of the operator's apparent height (%)."""
    X = triangulate_clip(cameras, kp).joints
    out = []
    for c, cam in enumerate(cameras):
        ok = (kp[c, ..., 2] >= 0.3) & np.isfinite(X).all(-1)
        proj = cam.project(np.where(ok[..., None], X, 0.0).reshape(-1, 3)).reshape(X.shape[:2] + (2,))
        err = float(np.median(np.linalg.norm(kp[c, ..., :2] - proj, axis=-1)[ok]))
        height = np.array([skeleton_size(kp[c, f][None], schema=schema)[0] for f in range(kp.shape[1])])
        out.append((cam.name, err, 100 * err / float(np.median(height[height > 0]))))
    return out


def noise_level(scales):
    """How noisy the synthetic keypoints are against Pose2Sim's real ones (reprojection from every view, as a
    share of the apparent height; Pose2Sim's 4 views leave a larger share of the noise than the cell's 6)."""
    cams, kp, schema = pose2sim()
    rows = [("Pose2Sim (4 views)", _reprojection_share(cams, kp, schema))]
    for scale in scales:
        ds = synthesize_people(seed=7, n_users=4, noise_scale=scale)
        rows.append((f"synthetic x{scale:g} (6 views)", _reprojection_share(ds.cameras, ds.keypoints)))
        rows.append((f"synthetic x{scale:g}, 4 views", _reprojection_share(ds.cameras[:4], ds.keypoints[:4])))
    print("\nkeypoint noise: median reprojection error px (share of the operator's apparent height)")
    for label, cells in rows:
        print(f"  {label:<26}" + "  ".join(f"{n} {e:.1f} ({s:.2f}%)" for n, e, s in cells))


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


def refinement(frames, noise_scales):
    for k, noise in enumerate(noise_scales):
        ds = synthesize_people(seed=7, n_users=max(1, round(frames / 100)), noise_scale=noise)
        true = {cam.name: cam for cam in ds.cameras}
        moved, bumped = bump_camera(ds, "cam3", 2.0, 50.0, from_frame=0, seed=11)
        true["cam3"] = bumped
        err = lambda cam: (rotation_angle_deg(cam.R, true[cam.name].R), np.linalg.norm(cam.center - true[cam.name].center))  # noqa: E731
        c = ds.names.index("cam3")
        print(f"\nrefinement: cam3 bumped 2 deg / 50 mm, {moved.keypoints.shape[1]} frames, keypoint noise x{noise:g}")
        print(f"{'':<36}{'deg':>8}{'mm':>8}")
        print(f"{'given calibration':<36}{err(ds.cameras[c])[0]:8.3f}{err(ds.cameras[c])[1]:8.1f}")
        t0 = time.perf_counter()
        pnp = naive_pnp(ds.cameras, moved.keypoints, c)
        print(f"{'naive: PnP against the others DLT':<36}{err(pnp)[0]:8.3f}{err(pnp)[1]:8.1f}   ({time.perf_counter() - t0:.1f} s)")
        t0 = time.perf_counter()
        res = refine_extrinsics(ds.cameras, moved.keypoints, ["cam3"], bones=OPENPOSE18.bones, operators=ds.users)
        r, m = err(res.cameras[c])
        print(f"{'bundle adjustment, cam3 only':<36}{r:8.3f}{m:8.1f}   ({time.perf_counter() - t0:.0f} s, RMS "
              f"{res.rms_px[0]:.2f} -> {res.rms_px[1]:.2f} px; {res.message})")
        print(f"  ratio naive / BA: rotation {err(pnp)[0] / r:.1f}x, translation {err(pnp)[1] / m:.1f}x")
        if k:
            continue
        free = ds.names[2:]
        for label, operators in (("one length per bone", None), ("one length per bone and operator", ds.users)):
            t0 = time.perf_counter()
            res = refine_extrinsics(ds.cameras, moved.keypoints, free, bones=OPENPOSE18.bones, operators=operators,
                                    max_frames=300)
            print(f"bundle adjustment of {', '.join(free)} (cam1, cam2 fixed), 300 frames, {len(set(ds.users))} "
                  f"operators, {label} ({time.perf_counter() - t0:.0f} s):")
            for cam in res.cameras:
                if cam.name in free:
                    before = err(ds.cameras[ds.names.index(cam.name)])
                    print(f"  {cam.name}: {before[0]:.3f} deg {before[1]:.1f} mm -> {err(cam)[0]:.3f} deg "
                          f"{err(cam)[1]:.1f} mm")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--users", type=int, default=4)
    p.add_argument("--refine-frames", type=int, default=1000)
    p.add_argument("--skip-refine", action="store_true")
    p.add_argument("--noise", type=float, nargs="+", default=[1.0, 2.0],
                   help="keypoint noise factors of the refinement's synthetic cell (1: as the tests; see --noise-level)")
    p.add_argument("--noise-level", action="store_true", help="only compare the synthetic and real keypoint noise")
    p.add_argument("--skip-drift", action="store_true")
    p.add_argument("--skip-real", action="store_true")
    p.add_argument("--reference", choices=("start", "calibration"), default="start",
                   help="what the synthetic clips are compared with (the real one: both are printed)")
    p.add_argument("--moves", type=int, nargs="*", help="indices into MOVES of the synthetic moves to run (all)")
    args = p.parse_args()
    if args.noise_level:
        noise_level(args.noise)
        return
    if not args.skip_drift:
        if not args.skip_real:
            real()
        synthetic(args.seeds, args.users, args.reference, args.moves, args.first_seed)
    if not args.skip_refine:
        refinement(args.refine_frames, args.noise)


if __name__ == "__main__":
    main()
