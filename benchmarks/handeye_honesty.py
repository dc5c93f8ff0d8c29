"""Is the hand-eye 1 sigma honest when the robot is noisier or quieter than the prior, and is the fit at
least as good as each of OpenCV's closed forms?

A randomised sweep (`cellkit.core.synth.handeye`: random robot poses, corners with 0.02 px Gaussian noise,
the robot's reported poses with the noise of each case), both modes, per seed. For each case it fits with
the default prior (0.001 rad, 1 mm) twice: the prior held (``fit_robot_noise=False``, the behaviour before
2026-12-25) and the robot's noise estimated from the data (variance components, the default). Prints:

- the honesty of the 1 sigma of X: RMS of error / sigma per axis (1 when honest; 0.8-1.25 is the target);
- the RMS error of X (deg / mm) of the fit and of each OpenCV method on the same data, and the share of
  datasets where the fit is no worse than the best single method there;
- the median fitted robot noise against the true one.

    python benchmarks/handeye_honesty.py [--seeds 10] [--poses 15 40]
"""

from __future__ import annotations

import argparse

import numpy as np

from cellkit.core.calib.intrinsics import estimate_board_poses
from cellkit.core.geometry import matrix_to_rotvec
from cellkit.core.sensors.handeye import opencv_hand_eye, pose_errors
from cellkit.core.sensors.handeye_fit import calibrate_hand_eye
from cellkit.core.synth.handeye import synthesize_hand_eye

PRIOR = (0.001, 1.0)
CASES = {"3x noisier": (0.003, 3.0), "as the prior": (0.001, 1.0), "3x quieter": (0.0003, 0.3),
         "rotation noisy, translation quiet": (0.003, 0.3)}


def rms(values) -> float:
    return float(np.sqrt(np.nanmean(np.square(values))))


def z_rms(fit, s) -> tuple[float, float]:
    z_rot = matrix_to_rotvec(fit.R.T @ s.X_R) / np.radians(fit.rotation_std_deg)
    z_t = (s.X_t - fit.t) / fit.translation_std_mm
    return float(np.mean(z_rot**2)), float(np.mean(z_t**2))


def sweep(noise, n_poses: int, seeds: int) -> None:
    rows = {"held": [], "fitted": []}
    errors, fitted_sigma = {}, []
    for mode in ("eye-in-hand", "eye-to-hand"):
        for seed in range(seeds):
            s = synthesize_hand_eye(mode, n_poses, seed=2000 + seed, pixel_noise_px=0.02, robot_noise=noise)
            R, t, _ = estimate_board_poses(s.views, s.board, s.camera.K, s.camera.dist)
            for name, est in opencv_hand_eye(s.robot_R, s.robot_t, R, t, mode).items():
                errors.setdefault(name, []).append((np.nan, np.nan) if est is None else pose_errors(*est, s.X_R, s.X_t))
            for kind in rows:
                fit = calibrate_hand_eye(s.views, s.board, s.camera.K, s.camera.dist, s.robot_R, s.robot_t, mode,
                                         robot_sigma=PRIOR, fit_robot_noise=kind == "fitted")
                rows[kind].append((*z_rms(fit, s), *pose_errors(fit.R, fit.t, s.X_R, s.X_t)))
                if kind == "fitted":
                    fitted_sigma.append(fit.robot_sigma_fitted)
    opencv = {name: np.array(e) for name, e in errors.items()}
    best = np.nanmin(np.stack(list(opencv.values())), axis=0)       # per dataset, the best method there
    print(f"\nrobot noise {noise[0]:g} rad / {noise[1]:g} mm, {n_poses} poses, {len(rows['fitted'])} datasets")
    for kind, values in rows.items():
        v = np.array(values)
        print(f"  prior {kind:<7} 1-sigma honesty (RMS error/sigma) rotation {np.sqrt(v[:, 0].mean()):.2f} "
              f"translation {np.sqrt(v[:, 1].mean()):.2f}; error RMS {rms(v[:, 2]):.4f} deg / {rms(v[:, 3]):.3f} mm; "
              f"no worse than the dataset's best method: rotation {np.mean(v[:, 2] <= best[:, 0]):.2f}, "
              f"translation {np.mean(v[:, 3] <= best[:, 1]):.2f}")
    print("  OpenCV error RMS (deg / mm): " + "  ".join(f"{n} {rms(e[:, 0]):.4f}/{rms(e[:, 1]):.3f}"
                                                        for n, e in opencv.items()))
    f = np.array(fitted_sigma)
    print(f"  fitted robot noise, median (5-95 %): {np.median(f[:, 0]):.2g} rad ({np.percentile(f[:, 0], 5):.2g}-"
          f"{np.percentile(f[:, 0], 95):.2g}), {np.median(f[:, 1]):.2g} mm ({np.percentile(f[:, 1], 5):.2g}-"
          f"{np.percentile(f[:, 1], 95):.2g})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="per mode and case")
    parser.add_argument("--poses", type=int, nargs="+", default=[15, 40])
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    args = parser.parse_args()
    for case in args.cases:
        for n_poses in args.poses:
            sweep(CASES[case], n_poses, args.seeds)


if __name__ == "__main__":
    main()
