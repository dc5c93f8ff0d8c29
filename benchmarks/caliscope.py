"""caliscope's session calibrated by cellkit vs caliscope's own calibration, side by side on the same detections.

Imports sample_data/caliscope_4cam into a temporary session (`cellkit.io.calib.caliscope.import_caliscope`),
detects the ChArUco board with cellkit's cascade, calibrates the rig (bundle adjustment, caliscope's
intrinsics only as the starting guess) on the sets `cellkit calibrate` keeps, on those the 10 px
`redundant` rule would keep applied to every set (as it was before it was limited to continuous video),
and on every set (each variant once: variants that keep the same sets are calibrated once), and prints per
camera

* the camera pose relative to cam_0 in both calibrations and their difference (rotation deg, position mm);
* board rigidity (`cellkit.core.calib.evaluation.rigidity`) of all on the same corners of every set: cellkit's detections (every
  camera) and plain OpenCV CharucoDetector corners (what caliscope's 0.62 mm rests on; no cam_1);
* a train / test split (``--seed``, 30 % held out): cellkit calibrated on the train sets, both scored on the
  held-out sets.

    python benchmarks/caliscope.py [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellkit.core.calib.detection.charuco import charuco_board  # noqa: E402
from cellkit.core.calib.evaluation.holdout import score_held_out, split_sets, subset  # noqa: E402
from cellkit.core.calib.pipeline import calibrate_rig  # noqa: E402
from cellkit.core.calib.evaluation.rigidity import board_rigidity  # noqa: E402
from cellkit.core.calib.sync import MIN_DISTINCT_CORNERS, distinct_sets  # noqa: E402
from cellkit.core.geometry import camera_center, rotation_angle_deg  # noqa: E402
from cellkit.io.calib.caliscope import import_caliscope, read_camera_array  # noqa: E402
from cellkit.io.calib.detection import build_observations, detect_session  # noqa: E402
from cellkit.io.calib.session import read_session  # noqa: E402
from cellkit.io.images import load_gray  # noqa: E402

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data" / "caliscope_4cam"


def plain_corners(session, detections, shape) -> np.ndarray:
    detector = cv2.aruco.CharucoDetector(charuco_board(session.board))
    out = np.full(shape, np.nan)
    for c, cam in enumerate(session.cameras):
        for s, i in enumerate(detections.sets[:, c]):
            if i < 0:
                continue
            gray = load_gray(session.frames[cam][i])
            corners, ids, _, _ = detector.detectBoard(255 - gray if session.board.inverted else gray)
            if ids is not None and len(ids) >= 4:
                out[c, s, ids.ravel()] = corners.reshape(-1, 2)
    return out


def relative(cams, ref=0):
    """Pose of every camera relative to camera ``ref``: (R_rel (C, 3, 3), centre in ref's frame (C, 3) mm)."""
    R0, t0 = cams[ref].R, cams[ref].t
    Rs = np.stack([c.R @ R0.T for c in cams])
    centres = np.stack([R0 @ camera_center(c.R, c.t) + t0 for c in cams])
    return Rs, centres


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        import_caliscope(SAMPLE, Path(tmp) / "s")
        session = read_session(Path(tmp) / "s")
        t0 = time.perf_counter()
        detections = detect_session(session, session.board, cache=False)
        t1 = time.perf_counter()
        every = build_observations(detections, keep_all=True)  # what every calibration is scored on
        seen = (np.isfinite(every.corners).all(axis=-1).sum(axis=-1) >= MIN_DISTINCT_CORNERS).any(axis=0)
        masks = {"cellkit": detections.redundant,  # as `cellkit calibrate` sees the session
                 "10 px rule on every set": ~distinct_sets(every.corners, 10.0) & seen & ~detections.moving,
                 "cellkit, every set": np.zeros_like(detections.redundant)}
        variants, drops = {}, {}
        for name, mask in masks.items():
            if not any(np.array_equal(mask, m) for m in drops.values()):  # the same sets: calibrated once
                drops[name] = mask
                variants[name] = build_observations(replace(detections, redundant=mask))
        runs = {}
        for name, obs in variants.items():
            runs[name] = calibrate_rig(obs, session.board, factory=session.factory).calibration.cameras
        t2 = time.perf_counter()
        plain = plain_corners(session, detections, every.corners.shape)
    theirs = read_camera_array(SAMPLE / "camera_array.toml").cameras
    print(f"detection {t1 - t0:.1f} s, {len(runs)} calibrations {t2 - t1:.1f} s; {len(every.set_times_ms)} sets, "
          f"{int(detections.moving.sum())} moving; " + "; ".join(
              f"{name}: {int(mask.sum())} redundant, views per camera (>= 4 corners) "
              + ", ".join(str(int(k)) for k in variants[name].seen.sum(axis=1)) for name, mask in drops.items()))
    Rt, ct = relative(theirs)
    for name, mine in runs.items():
        print(f"\nposes relative to {mine[0].name}: {name} | caliscope | difference")
        Rm, cm = relative(mine)
        for i, cam in enumerate(mine):
            d_rot = float(rotation_angle_deg(Rm[i], Rt[i]))
            print(f"  {cam.name}: centre {np.round(cm[i], 1)} mm | {np.round(ct[i], 1)} mm | rotation {d_rot:.2f} deg, "
                  f"position {np.linalg.norm(cm[i] - ct[i]):.1f} mm; baseline {np.linalg.norm(cm[i]):.0f} vs "
                  f"{np.linalg.norm(ct[i]):.0f} mm; rms {cam.rms_px:.3f} px (caliscope intrinsic {theirs[i].rms_px:.3f})")
    print("\nboard rigidity on every set (mm)  calibration                RMSE   median    bias  pairs  sets")
    for label, corners in (("cellkit corners (all cameras)", every.corners), ("plain OpenCV corners", plain)):
        for name, cams in (*runs.items(), ("caliscope", theirs)):
            r = board_rigidity(corners, session.board, cams).summary()
            print(f"  {label:<31} {name:>24}  {r['rmse_mm']:.3f}  {r['median_mm']:.3f}  {r['bias_mm']:+.3f}  "
                  f"{r['n_pairs']:>5}  {r['n_sets']:>4}")
    train, test = split_sets(every.seen, 0.3, args.seed)
    print(f"\nheld out: {len(test)} of every set (seed {args.seed}); cellkit calibrated on the other {len(train)} "
          "(less each variant's redundant ones)")
    print("  calibration                            rms px  " + "  ".join(f"{n:>6}" for n in every.cameras)
          + "  rigidity RMSE  bias")
    scored = {f"{name} (train sets)": calibrate_rig(subset(obs, train), session.board,
                                                    factory=session.factory).calibration.cameras
              for name, obs in variants.items()}
    for name, cams in (*scored.items(), ("caliscope (all sets)", theirs)):
        s = score_held_out(every.corners[:, test], session.board, cams)
        print(f"  {name:<38} {s.rms_px:.3f}   " + "  ".join(f"{s.per_camera_rms_px[n]:.3f}" for n in every.cameras)
              + f"   {s.rigidity['rmse_mm']:.3f}       {s.rigidity['bias_mm']:+.3f}")


if __name__ == "__main__":
    main()
