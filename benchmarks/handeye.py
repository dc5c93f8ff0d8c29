"""Hand-eye: OpenCV's methods against cellkit's joint fit, on synthetic truth, side by side.

Two kinds of dataset, eye-in-hand and eye-to-hand:

- ``opencv``: the noise of OpenCV's own hand-eye test: 10 poses, the board turned 5-45 deg, board -> camera
  poses with 0.002 rad / 5 mm noise, robot poses with 0.001 rad / 1 mm (per axis); the corners are the
  noisy poses' projections (plus 0.05 px). cellkit is told that noise model (``view_sigma``).
- ``rendered``: 15 poses rendered (1280 x 720) and detected: real corner noise; robot 0.001 rad / 1 mm.
  cellkit runs with its defaults.

OpenCV's methods get the board -> camera poses from PnP on the same corners with the same intrinsics.
"robot exact" is cellkit's joint fit with the robot poses held (almost) exact: a reprojection-only fit.
Prints rotation error (deg) / translation error (mm) per method per dataset, then per kind the mean
error of each method and on how many datasets cellkit is no worse than the best OpenCV method there.

Six datasets a kind cannot tell close estimators apart, and the best OpenCV method per dataset is an
oracle (picked with the truth) that beats even the maximum-likelihood fit on about half the datasets by
chance: `benchmarks/handeye_ml.py` measures that, and the fit's optimality, on 80 datasets a kind.

    python benchmarks/handeye.py [--seeds 3] [--kinds opencv rendered]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cellkit.core.sensors.handeye import HAND_EYE_METHODS, ROBOT_WORLD_METHODS, opencv_hand_eye, pose_errors
from cellkit.core.sensors.handeye_fit import calibrate_hand_eye
from cellkit.core.calib.intrinsics import estimate_board_poses
from cellkit.core.synth.handeye import render_hand_eye_views, synthesize_hand_eye

METHODS = [*HAND_EYE_METHODS, *ROBOT_WORLD_METHODS]


def dataset(kind: str, mode: str, seed: int):
    if kind == "opencv":
        s = synthesize_hand_eye(mode, 10, seed=seed, camera_noise=(0.002, 5.0), pixel_noise_px=0.05)
        return s, s.views, {"view_sigma": (0.002, 5.0)}
    s = synthesize_hand_eye(mode, 15, seed=100 + seed)
    return s, render_hand_eye_views(s, seed), {}


def run_one(kind: str, mode: str, seed: int) -> dict:
    s, views, options = dataset(kind, mode, seed)
    R, t, _ = estimate_board_poses(views, s.board, s.camera.K, s.camera.dist)
    ok = np.isfinite(t).all(axis=1)
    errors = {}
    for name, est in opencv_hand_eye(s.robot_R[ok], s.robot_t[ok], R[ok], t[ok], mode).items():
        errors[name] = (np.nan, np.nan) if est is None else pose_errors(*est, s.X_R, s.X_t)
    start = time.perf_counter()
    fit = calibrate_hand_eye(views, s.board, s.camera.K, s.camera.dist, s.robot_R, s.robot_t, mode, **options)
    errors["cellkit"] = pose_errors(fit.R, fit.t, s.X_R, s.X_t)
    exact = calibrate_hand_eye(views, s.board, s.camera.K, s.camera.dist, s.robot_R, s.robot_t, mode,
                               **{**options, "robot_sigma": (1e-5, 1e-2)})
    errors["robot exact"] = pose_errors(exact.R, exact.t, s.X_R, s.X_t)
    return {"errors": errors, "seconds": time.perf_counter() - start, "views": int(ok.sum()),
            "std": (float(np.linalg.norm(fit.rotation_std_deg)), float(np.linalg.norm(fit.translation_std_mm)))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--kinds", nargs="+", default=["opencv", "rendered"], choices=["opencv", "rendered"])
    args = parser.parse_args()
    names = [*METHODS, "robot exact", "cellkit"]
    for kind in args.kinds:
        rows = []
        print(f"\n== {kind}: rotation deg / translation mm (nan: the method failed)")
        print(f"{'dataset':>16}  " + "  ".join(f"{n:>13}" for n in names) + "   cellkit 1-sigma   fit s")
        for mode in ("eye-in-hand", "eye-to-hand"):
            for seed in range(args.seeds):
                r = run_one(kind, mode, seed)
                rows.append(r)
                cells = "  ".join(f"{r['errors'][n][0]:6.3f}/{r['errors'][n][1]:6.2f}" for n in names)
                print(f"{mode[:11]} s{seed:<3}  {cells}   {r['std'][0]:.3f}/{r['std'][1]:5.2f}   {r['seconds']:5.1f}")
        err = {n: np.array([r["errors"][n] for r in rows]) for n in names}
        best = np.array([[np.nanmin([r["errors"][n][k] for n in METHODS]) for k in (0, 1)] for r in rows])
        mine = err["cellkit"]
        print("mean      " + "  ".join(f"{n}: {np.nanmean(e[:, 0]):.3f}/{np.nanmean(e[:, 1]):.2f}" for n, e in err.items()))
        print(f"mean of the best OpenCV method per dataset: {best[:, 0].mean():.3f} deg / {best[:, 1].mean():.2f} mm; "
              f"cellkit/best: {mine[:, 0].mean() / best[:, 0].mean():.2f} (rotation), "
              f"{mine[:, 1].mean() / best[:, 1].mean():.2f} (translation)")
        failures = {n: int(np.isnan(e[:, 0]).sum() + (e[:, 0] > 5).sum()) for n, e in err.items() if n in METHODS + ["cellkit"]}
        print(f"cellkit <= best OpenCV: rotation on {int((mine[:, 0] <= best[:, 0]).sum())}/{len(rows)}, "
              f"translation on {int((mine[:, 1] <= best[:, 1]).sum())}/{len(rows)} datasets; "
              f"failures (NaN or > 5 deg): {failures}")


if __name__ == "__main__":
    main()
