"""Is cellkit's hand-eye fit the maximum-likelihood estimate, and how often does the per-dataset best OpenCV method beat it?

On many seeds of synthetic truth (`cellkit.core.synth.handeye`), per dataset:

- the fit's cost at the truth (X, B, the true robot corrections and view pose errors) against its cost at
  the estimate: under the right noise model the gap is chi-square with p (the number of unknowns)
  degrees of freedom over 2, mean p / 2; a negative gap means the solver stopped short of the minimum;
- the cost decrease one more Gauss-Newton step would bring (~0 when the solver converged);
- the errors of X normalised by the fit's own 1-sigma (rotation about the camera axes, translation):
  mean z^2 ~ 1 when the uncertainty is honest;
- the errors of cellkit and of each OpenCV method, and on what share of datasets cellkit is no worse than
  the best of OpenCV's five `calibrateHandEye` methods there, and than the best of all seven (an oracle: the
  method is picked with the truth, per dataset and separately for rotation and translation).

Kinds: ``opencv`` (OpenCV's test noise, 10 poses, as benchmarks/handeye.py), ``corners`` (15 poses, the
corners projected with 0.02 px Gaussian noise per axis, what render + detect gives here, robot 0.001 rad /
1 mm; fast, so many seeds), ``rendered`` (15 poses rendered and detected; slow).

    python benchmarks/handeye_ml.py [--seeds 40] [--kinds opencv corners]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cellkit.core.calib.intrinsics import estimate_board_poses
from cellkit.core.geometry import matrix_to_rotvec
from cellkit.core.sensors.handeye import HAND_EYE_METHODS, ROBOT_WORLD_METHODS, opencv_hand_eye, pose_errors
from cellkit.core.sensors.handeye_fit import calibrate_hand_eye
from cellkit.core.sensors.handeye_problem import HandEyeProblem
from cellkit.core.synth.handeye import render_hand_eye_views, synthesize_hand_eye

FIVE = list(HAND_EYE_METHODS)
SEVEN = [*HAND_EYE_METHODS, *ROBOT_WORLD_METHODS]
ROBOT_SIGMA = (0.001, 1.0)


def dataset(kind: str, mode: str, seed: int):
    if kind == "opencv":
        s = synthesize_hand_eye(mode, 10, seed=seed, camera_noise=(0.002, 5.0), pixel_noise_px=0.05)
        return s, s.views, (0.002, 5.0)
    if kind == "corners":
        s = synthesize_hand_eye(mode, 15, seed=1000 + seed, pixel_noise_px=0.02)
        return s, s.views, None
    s = synthesize_hand_eye(mode, 15, seed=100 + seed)
    return s, render_hand_eye_views(s, seed), None


def cost_gap(s, views, fit, view_sigma) -> tuple[float, int]:
    """(cost at the truth - cost at the estimate, number of unknowns) of the fit's own objective."""
    problem = HandEyeProblem(views, s.board.object_points(), s.camera.K, s.camera.dist, s.camera.model, s.robot_R,
                             s.robot_t, s.mode, (fit.R, fit.t), (fit.board_R, fit.board_t), fit.view_sigma_px,
                             ROBOT_SIGMA, view_sigma, False)
    estimate = np.concatenate([np.zeros(3), fit.t, np.zeros(3), fit.board_t, fit.corrections.ravel()])
    delta_r = matrix_to_rotvec(np.einsum("nji,njk->nik", s.robot_R, s.true_robot_R))
    delta_t = np.einsum("nji,nj->ni", s.robot_R, s.true_robot_t - s.robot_t)
    local = [delta_r, delta_t]
    if view_sigma is not None:
        local += [matrix_to_rotvec(s.view_R @ np.transpose(s.cam_R, (0, 2, 1))), s.view_t - s.cam_t]
    truth = np.concatenate([matrix_to_rotvec(fit.R.T @ s.X_R), s.X_t, matrix_to_rotvec(fit.board_R.T @ s.board_R),
                            s.board_t, np.concatenate(local, axis=1).ravel()])
    return problem.cost(truth) - problem.cost(estimate), len(truth)


def run_one(kind: str, mode: str, seed: int) -> dict | None:
    s, views, view_sigma = dataset(kind, mode, seed)
    R, t, _ = estimate_board_poses(views, s.board, s.camera.K, s.camera.dist)
    if not np.isfinite(t).all():
        return None  # a view without the board: the truth's cost would need the same views dropped
    errors = {name: (np.nan, np.nan) if est is None else pose_errors(*est, s.X_R, s.X_t)
              for name, est in opencv_hand_eye(s.robot_R, s.robot_t, R, t, mode).items()}
    start = time.perf_counter()
    fit = calibrate_hand_eye(views, s.board, s.camera.K, s.camera.dist, s.robot_R, s.robot_t, mode,
                             robot_sigma=ROBOT_SIGMA, view_sigma=view_sigma)
    seconds = time.perf_counter() - start
    errors["cellkit"] = pose_errors(fit.R, fit.t, s.X_R, s.X_t)
    z = np.concatenate([matrix_to_rotvec(fit.R.T @ s.X_R) / np.radians(fit.rotation_std_deg),
                        (s.X_t - fit.t) / fit.translation_std_mm])
    gap, p = cost_gap(s, views, fit, view_sigma)
    return {"errors": errors, "z2": z**2, "gap": gap, "p": p, "decrease": fit.remaining_decrease, "seconds": seconds}


def summarise(kind: str, rows: list[dict]) -> None:
    names = [*SEVEN, "cellkit"]
    err = {n: np.array([r["errors"][n] for r in rows]) for n in names}
    mine = err["cellkit"]
    gaps = np.array([r["gap"] for r in rows])
    p = rows[0]["p"]
    z2 = np.array([r["z2"] for r in rows])
    print(f"\n== {kind}: {len(rows)} datasets (eye-in-hand and eye-to-hand)")
    print("RMS error (deg / mm): " + "  ".join(f"{n} {np.sqrt(np.nanmean(e[:, 0] ** 2)):.4f}/"
                                                f"{np.sqrt(np.nanmean(e[:, 1] ** 2)):.3f}" for n, e in err.items()))
    print("cellkit no worse than the method, share of datasets (rotation, translation): " + "  ".join(
        f"{n} {np.mean(mine[:, 0] <= e[:, 0]):.2f},{np.mean(mine[:, 1] <= e[:, 1]):.2f}"
        for n, e in err.items() if n != "cellkit"))
    for label, group in (("five calibrateHandEye methods", FIVE), ("all seven", SEVEN)):
        best = np.stack([np.nanmin(np.stack([err[n][:, k] for n in group]), axis=0) for k in (0, 1)], axis=1)
        print(f"oracle best of the {label}: RMS {np.sqrt(np.mean(best[:, 0] ** 2)):.4f} deg / "
              f"{np.sqrt(np.mean(best[:, 1] ** 2)):.3f} mm; cellkit no worse on rotation "
              f"{np.mean(mine[:, 0] <= best[:, 0]):.2f}, translation {np.mean(mine[:, 1] <= best[:, 1]):.2f}, "
              f"both {np.mean((mine[:, 0] <= best[:, 0]) & (mine[:, 1] <= best[:, 1])):.2f} of datasets")
    print(f"cost(truth) - cost(estimate): mean {gaps.mean():.1f} (chi-square/2 of {p} unknowns: {p / 2:.0f} "
          f"+- {np.sqrt(p / 2) / np.sqrt(len(gaps)):.1f}), min {gaps.min():.1f} (negative: solver short of the minimum); "
          f"largest decrease one more step predicts {max(r['decrease'] for r in rows):.1g}")
    print(f"normalised errors, mean z^2 (1 if the 1-sigma is honest): rotation {z2[:, :3].mean():.2f}, "
          f"translation {z2[:, 3:].mean():.2f}; fit {np.mean([r['seconds'] for r in rows]):.2f} s each")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=40, help="per mode")
    parser.add_argument("--kinds", nargs="+", default=["opencv", "corners"], choices=["opencv", "corners", "rendered"])
    args = parser.parse_args()
    for kind in args.kinds:
        rows = [r for mode in ("eye-in-hand", "eye-to-hand") for seed in range(args.seeds)
                if (r := run_one(kind, mode, seed)) is not None]
        summarise(kind, rows)


if __name__ == "__main__":
    main()
