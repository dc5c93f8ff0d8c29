"""Global refinement on the synthetic six-camera cell: cellkit BA vs the seed's PSO vs OpenCV 5.

    python benchmarks/calibrate.py [--sets 600] [--noise 0.2] [--seed 0] [--no-pso]

All methods get the same noisy detections (Gaussian noise plus a few gross outlier corners), the same
factory-like intrinsic guesses (focal lengths and principal points within 1 %, zero distortion) and,
for BA and PSO, the same chained initial rig (`cellkit.core.calib.pairs.initial_rig`). OpenCV's
``cv2.calibrateMultiview`` gets the pattern in metres, centred on the board, and -1 for unseen views.
Errors are against the synthetic truth expressed in the reference camera's frame: rotation angle
(deg), camera-centre position (mm) and focal length (%). Close-ups are left out so that every method
sees the same data; the "BA + close-ups" row shows what the per-camera close-ups add.
"""

from __future__ import annotations

import argparse
import multiprocessing
import time

import cv2
import numpy as np

from cellkit.core.calib.adjustment.bundle import bundle_adjust
from cellkit.core.calib.adjustment.problem import BundleProblem
from cellkit.core.geometry import camera_center, rotation_angle_deg
from cellkit.core.calib.intrinsics import IntrinsicsResult, estimate_board_poses
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.pairs import initial_rig
from cellkit.core.calib.pso import pso_refine
from cellkit.core.synth.cell import synthesize_cell, true_observations, truth_in_reference_frame


def add_noise(corners: np.ndarray, sigma: float, outlier_fraction: float, rng) -> np.ndarray:
    """Gaussian pixel noise on every corner, plus 3-10 px jumps on a random few."""
    noisy = corners + rng.normal(0.0, sigma, corners.shape)
    seen = np.isfinite(corners).all(axis=-1)
    flat = np.flatnonzero(seen)
    picks = rng.choice(flat, size=int(outlier_fraction * len(flat)), replace=False)
    angle = rng.uniform(0, 2 * np.pi, len(picks))
    jump = rng.uniform(3.0, 10.0, len(picks))[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    view = noisy.reshape(-1, 2)
    view[picks] += jump
    return noisy


def factory_guesses(cameras, rng) -> tuple[np.ndarray, np.ndarray]:
    """Intrinsic guesses like a factory calibration: K entries within 1 %, no distortion."""
    K = np.stack([c.K.copy() for c in cameras])
    K[:, 0, 0] *= 1 + rng.uniform(-0.01, 0.01, len(K))
    K[:, 1, 1] *= 1 + rng.uniform(-0.01, 0.01, len(K))
    K[:, 0, 2] *= 1 + rng.uniform(-0.01, 0.01, len(K))
    K[:, 1, 2] *= 1 + rng.uniform(-0.01, 0.01, len(K))
    return K, np.zeros((len(K), 5))


def calibrate_multiview(corners, board, image_sizes, K, dist):
    """OpenCV 5's multi-view calibration; returns K, dist, R, t (mm) in camera 0's frame.

    CALIB_USE_INTRINSIC_GUESS is OpenCV's better setting here: letting it estimate intrinsics from
    these small distant boards itself (flags 0) gave 14.9 deg worst rotation error vs 1.2 deg at 100 sets.
    """
    n_cam, n_sets = corners.shape[:2]
    pattern = board.object_points()
    pattern = ((pattern - pattern.mean(axis=0)) / 1000.0).astype(np.float32)  # metres, centred
    seen = np.isfinite(corners).all(axis=(-1, -2))
    image_points = [[np.where(seen[c, s], corners[c, s], -1.0).astype(np.float32) for s in range(n_sets)]
                    for c in range(n_cam)]
    flags_intr = np.full(n_cam, cv2.CALIB_FIX_K3, dtype=int)
    _, Ks, dists, Rs, Ts = cv2.calibrateMultiview(
        [pattern] * n_sets, image_points, [tuple(s) for s in image_sizes], seen.astype(np.uint8),
        np.full(n_cam, cv2.CALIB_MODEL_PINHOLE, dtype=np.uint8), [k.copy() for k in K], [d.reshape(1, 5).copy() for d in dist],
        None, None, flags_intr, cv2.CALIB_USE_INTRINSIC_GUESS,
    )
    R = np.stack([cv2.Rodrigues(np.asarray(r, dtype=np.float64))[0] if np.size(r) == 3 else np.asarray(r) for r in Rs])
    t = np.stack([np.asarray(v, dtype=np.float64).ravel() * 1000.0 for v in Ts])
    return np.stack(Ks), np.stack([np.asarray(d).ravel()[:5] for d in dists]), R, t


def _multiview_child(queue, *args):
    queue.put(calibrate_multiview(*args))


def calibrate_multiview_with_timeout(timeout_s: float, *args):
    """`calibrate_multiview` in a child process (it can take tens of minutes); None on timeout."""
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    child = context.Process(target=_multiview_child, args=(queue, *args))
    child.start()
    try:
        return queue.get(timeout=timeout_s)
    except Exception:  # queue.Empty on timeout
        return None
    finally:
        child.kill()
        child.join()


def errors(K, R, t, truth) -> dict:
    """Worst/mean rotation (deg) and position (mm) error over cameras, worst focal error (%)."""
    rot = np.array([rotation_angle_deg(R[c], cam.R) for c, cam in enumerate(truth)])
    pos = np.array([np.linalg.norm(camera_center(R[c], t[c]) - cam.center) for c, cam in enumerate(truth)])
    focal = np.array([[K[c][0, 0] / cam.K[0, 0] - 1, K[c][1, 1] / cam.K[1, 1] - 1] for c, cam in enumerate(truth)])
    return dict(rot_max=rot.max(), rot_mean=rot.mean(), pos_max=pos.max(), pos_mean=pos.mean(),
                focal_max=100 * np.abs(focal).max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", type=int, default=600, help="synchronised sets (default 600)")
    parser.add_argument("--closeups", type=int, default=12, help="close-ups per camera for the BA + close-ups row")
    parser.add_argument("--noise", type=float, default=0.2, help="corner noise sigma, px (default 0.2)")
    parser.add_argument("--outliers", type=float, default=0.002, help="fraction of gross outlier corners")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-pso", action="store_true", help="skip the particle swarm")
    parser.add_argument("--cv-timeout", type=float, default=600.0, help="give up on calibrateMultiview after this, s")
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)
    cell = synthesize_cell(seed=args.seed, n_sets=args.sets, n_closeups=args.closeups)
    truth_obs = true_observations(cell)
    board, names = cell.board, truth_obs.cameras
    corners = add_noise(truth_obs.corners, args.noise, args.outliers, rng)
    closeup_views = {n: add_noise(v, args.noise, 0.0, rng) for n, v in truth_obs.closeups.items()}
    K0, dist0 = factory_guesses(cell.cameras, rng)
    truth = truth_in_reference_frame(cell.cameras, 0)
    seen = np.isfinite(corners).all(axis=(-1, -2))
    print(f"{len(names)} cameras x {args.sets} sets, {seen.mean():.0%} of views visible, "
          f"{int(seen.sum()) * board.n_corners} corners, noise {args.noise} px, {args.outliers:.1%} outlier corners")

    obs = Observations(names, truth_obs.image_sizes, corners, truth_obs.set_times_ms)
    guesses = [IntrinsicsResult(K0[c], dist0[c], np.nan, np.zeros(0), np.zeros(0, bool), np.zeros((0, 3, 3)),
                                np.zeros((0, 3)), truth_obs.image_sizes[c]) for c in range(len(names))]
    start = time.perf_counter()
    rig = initial_rig(obs, board, guesses, names[0])
    t_init = time.perf_counter() - start
    rows = {"chained start": (errors(K0, rig.R, rig.t, truth), t_init)}

    start = time.perf_counter()
    ba = bundle_adjust(BundleProblem(corners, board, K0, dist0, rig.R, rig.t, rig.board_R, rig.board_t))
    rows["cellkit BA"] = (errors(ba.K, ba.R, ba.t, truth), time.perf_counter() - start)
    print(f"BA: {ba.n_iterations} iterations, RMS {ba.overall_rms_px:.3f} px "
          f"(noise floor {args.noise * np.sqrt(2):.3f}), {int(ba.outliers.sum())} outliers dropped; {ba.message}")

    closeups = {}
    for c, n in enumerate(names):
        R_v, t_v, _ = estimate_board_poses(closeup_views[n], board, K0[c], dist0[c])
        closeups[c] = (closeup_views[n], R_v, t_v)
    start = time.perf_counter()
    bac = bundle_adjust(BundleProblem(corners, board, K0, dist0, rig.R, rig.t, rig.board_R, rig.board_t,
                                      closeups=closeups))
    rows["cellkit BA + close-ups"] = (errors(bac.K, bac.R, bac.t, truth), time.perf_counter() - start)

    if not args.no_pso:
        start = time.perf_counter()
        pso = pso_refine(corners, board, K0, dist0, rig.R, rig.t, rig.board_R, rig.board_t)
        rows["seed PSO"] = (errors(K0, pso.R, pso.t, truth), time.perf_counter() - start)
        print(f"PSO: MSE {pso.initial_mse_px2:.3f} -> {pso.mse_px2:.3f} px^2")

    start = time.perf_counter()
    cv = calibrate_multiview_with_timeout(args.cv_timeout, corners, board, truth_obs.image_sizes, K0, dist0)
    if cv is None:
        print(f"cv2.calibrateMultiview did not finish within {args.cv_timeout:.0f} s; ratios are left out")
    else:
        rows["cv2.calibrateMultiview"] = (errors(cv[0], cv[2], cv[3], truth), time.perf_counter() - start)

    ref = rows.get("cv2.calibrateMultiview", (None,))[0]
    print(f"\n{'method':24s} {'rot max':>8s} {'rot mean':>8s} {'pos max':>8s} {'pos mean':>8s} {'f err':>7s} "
          f"{'time':>7s}   lower than OpenCV by (rot max, pos max)")
    print(f"{'':24s} {'deg':>8s} {'deg':>8s} {'mm':>8s} {'mm':>8s} {'max %':>7s} {'s':>7s}")
    for name, (e, seconds) in rows.items():
        ratio = "" if ref is None else f"{ref['rot_max'] / e['rot_max']:6.1f}x {ref['pos_max'] / e['pos_max']:6.1f}x"
        print(f"{name:24s} {e['rot_max']:8.4f} {e['rot_mean']:8.4f} {e['pos_max']:8.2f} {e['pos_mean']:8.2f} "
              f"{e['focal_max']:7.3f} {seconds:7.2f}   {ratio}")


if __name__ == "__main__":
    main()
