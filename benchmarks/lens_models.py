"""Accuracy per lens model against truth: cellkit (radtan vs the right model) and plain OpenCV as the peer.

    python benchmarks/lens_models.py [--cameras 4] [--sets 24] [--closeups 12] [--noise 0.2] [--seed 0]

Three synthetic wide-angle rigs (`cellkit.core.synth.cell.wide_angle_cell`): radtan (D455-like, ~90 deg),
rational (strong barrel, ~110 deg) and fisheye (equidistant, ~150 deg), each calibrated from the same
noisy corners (Gaussian, ``--noise`` px) by

- cellkit with ``lens="radtan"`` (what every camera got before lens models) and with the rig's model;
- OpenCV: per camera ``cv2.calibrateCamera`` (``CALIB_RATIONAL_MODEL`` for rational) or
  ``cv2.fisheye.calibrate`` on the close-ups plus the synchronised views, then each camera against the
  reference by ``cv2.stereoCalibrate`` / ``cv2.fisheye.stereoCalibrate`` with the intrinsics fixed, on
  the sets both saw.

Errors against truth in the reference camera's frame: worst camera's rotation (deg), camera-centre
position (mm), focal length (%); also the overall RMS (px) and the lens warnings cellkit raised.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from cellkit.core.calib.evaluation.accuracy import compare_to_truth
from cellkit.core.calib.calibration import Calibration, CameraModel
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.pipeline import calibrate_rig
from cellkit.core.synth.cell import true_observations
from cellkit.core.synth.wide_angle import wide_angle_cell

LENSES = ("radtan", "rational", "fisheye")


def noisy(obs: Observations, sigma: float, rng) -> Observations:
    return Observations(obs.cameras, obs.image_sizes, obs.corners + rng.normal(0, sigma, obs.corners.shape),
                        obs.set_times_ms, {k: v + rng.normal(0, sigma, v.shape) for k, v in obs.closeups.items()})


def opencv_rig(obs: Observations, board, lens: str) -> Calibration:
    """The plain-OpenCV peer: per-camera intrinsics, then a stereo pose of every camera to the first."""
    obj = board.object_points()
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-9)
    intr = []
    for c, name in enumerate(obs.cameras):
        views = np.concatenate([obs.closeups.get(name, np.zeros((0, board.n_corners, 2))), obs.corners[c]])
        views = views[np.isfinite(views).all(axis=(1, 2))]
        size = tuple(obs.image_sizes[c])
        if lens == "fisheye":
            flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
            _, K, d, _, _ = cv2.fisheye.calibrate([obj.reshape(-1, 1, 3)] * len(views), [v.reshape(-1, 1, 2) for v in views],
                                                  size, np.zeros((3, 3)), np.zeros((4, 1)), flags=flags, criteria=criteria)
        else:
            flags = cv2.CALIB_RATIONAL_MODEL if lens == "rational" else 0
            _, K, d, _, _ = cv2.calibrateCamera([obj.astype(np.float32)] * len(views), [v.astype(np.float32) for v in views],
                                                size, None, None, flags=flags, criteria=criteria)
        intr.append((K, d.ravel()[: {"radtan": 5, "rational": 8, "fisheye": 4}[lens]]))
    cams = [CameraModel(obs.cameras[0], tuple(obs.image_sizes[0]), intr[0][0], intr[0][1], model=lens)]
    for c in range(1, len(obs.cameras)):
        shared = obs.seen[0] & obs.seen[c]
        a, b = obs.corners[0, shared], obs.corners[c, shared]
        (Ka, da), (Kb, db) = intr[0], intr[c]
        if lens == "fisheye":
            out = cv2.fisheye.stereoCalibrate([obj.reshape(-1, 1, 3)] * len(a), [v.reshape(-1, 1, 2) for v in a],
                                              [v.reshape(-1, 1, 2) for v in b], Ka, da, Kb, db, tuple(obs.image_sizes[0]),
                                              flags=cv2.fisheye.CALIB_FIX_INTRINSIC, criteria=criteria)
        else:
            out = cv2.stereoCalibrate([obj.astype(np.float32)] * len(a), [v.astype(np.float32) for v in a],
                                      [v.astype(np.float32) for v in b], Ka, da, Kb, db, tuple(obs.image_sizes[0]),
                                      flags=cv2.CALIB_FIX_INTRINSIC | (cv2.CALIB_RATIONAL_MODEL if lens == "rational" else 0),
                                      criteria=criteria)
        R, t = out[5], out[6]
        cams.append(CameraModel(obs.cameras[c], tuple(obs.image_sizes[c]), Kb, db, R, np.asarray(t).ravel(), model=lens))
    return Calibration(board, obs.cameras[0], tuple(cams))


def worst(cal: Calibration, truth) -> tuple[float, float, float]:
    errors = compare_to_truth(cal, list(truth))
    return (max(e.rotation_deg for e in errors), max(e.translation_mm for e in errors), max(e.focal_pct for e in errors))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cameras", type=int, default=4)
    parser.add_argument("--sets", type=int, default=24)
    parser.add_argument("--closeups", type=int, default=12)
    parser.add_argument("--noise", type=float, default=0.2, help="corner noise sigma, px")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"{args.cameras} cameras, {args.sets} shared sets, {args.closeups} close-ups each, noise {args.noise} px")
    print(f"{'rig':9s} {'method':18s} {'rot deg':>8s} {'pos mm':>8s} {'focal %':>8s} {'rms px':>7s} {'time s':>7s}  warnings")
    for lens in LENSES:
        cell = wide_angle_cell(lens, args.seed, args.sets, args.closeups, args.cameras)
        obs = noisy(true_observations(cell), args.noise, np.random.default_rng([args.seed, 9]))
        rows = {}
        for fit in dict.fromkeys(("radtan", lens)):
            start = time.perf_counter()
            try:
                cal = calibrate_rig(obs, cell.board, lens=fit).calibration
            except Exception as exc:  # a benchmark row, not a crash: say what failed
                print(f"{lens:9s} {'cellkit ' + fit:18s} failed: {exc}")
                continue
            kinds = sorted({w["kind"] for w in cal.metrics["warnings"]})
            rows[fit] = worst(cal, cell.cameras)
            print(f"{lens:9s} {'cellkit ' + fit:18s} {rows[fit][0]:8.3f} {rows[fit][1]:8.2f} {rows[fit][2]:8.3f} "
                  f"{cal.metrics['rms_px']:7.3f} {time.perf_counter() - start:7.1f}  {', '.join(kinds) or '-'}")
        start = time.perf_counter()
        try:
            peer = worst(opencv_rig(obs, cell.board, lens), cell.cameras)
            print(f"{lens:9s} {'opencv ' + lens:18s} {peer[0]:8.3f} {peer[1]:8.2f} {peer[2]:8.3f} {'':7s} "
                  f"{time.perf_counter() - start:7.1f}")
            if lens in rows:
                ratio = [a / b if b else float("nan") for a, b in zip(rows[lens], peer)]
                print(f"{'':9s} {'cellkit / opencv':18s} {ratio[0]:8.2f} {ratio[1]:8.2f} {ratio[2]:8.2f}")
        except cv2.error as exc:
            print(f"{lens:9s} {'opencv ' + lens:18s} failed: {exc.err}")


if __name__ == "__main__":
    main()
