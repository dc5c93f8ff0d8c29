"""Hand-eye on real robots: cellkit's joint fit against OpenCV's seven closed forms, same corners, same intrinsics.

Two real sets, both read as a user would give them to ``cellkit handeye`` (a session folder and a robot-pose
CSV in mm and unit quaternions):

- ``charuco`` (shipped, Apache-2.0): ROS-Industrial industrial_calibration's ``test_set_charuco``, an AVT Mako
  camera watching a ChArUco board on an ABB arm's wrist (eye-to-hand), 16 poses,
  ``sample_data/ros_industrial_handeye`` (PROVENANCE.md there). Run three times: with the set's own calibrated
  pinhole intrinsics (``[factory.mako]``, no distortion: the images are not rectified, k1 of the views is
  about -0.13, and cellkit warns), with those refined in cellkit's fit (``--free-intrinsics``; every method
  then uses the refined ones) and with intrinsics calibrated from the 16 views (what ``cellkit handeye``
  does without factory values).
- ``kuka`` (not shipped: the source states no licence): RWHE-Calib's ``kuka_1`` (Ali et al., Sensors 2019), a
  camera on a KUKA arm's flange looking at a fixed 28 x 17 checkerboard (eye-in-hand), 30 poses. Give the
  folder holding ``01.png``..``30.png`` and ``RobotPosesVec.txt`` (row-major 4 x 4 flange -> base, metres)
  with ``--kuka DIR``; it is turned into a session in a temporary folder. Intrinsics: calibrated from the
  hand-eye views themselves, as ``cellkit handeye`` does without close-ups.

Per method, with the robot poses as reported (no corrections):

- X: eye-in-hand camera -> flange, eye-to-hand camera -> base (rotation vector deg, t mm);
- the constant frame's spread: each view's implied board pose, B_i = G_i^-1 X A_i (board -> base eye-in-hand,
  board -> flange eye-to-hand), RMS of its position (mm) and rotation (deg) about their mean;
- chain reprojection RMS (px): every corner through the chain x_cam = X^-1 G_i B x_board, with B refitted
  for each method's X (least squares, X and the robot poses held), so each X is judged by its best chain.

Then the spread between the closed forms, cellkit's 1 sigma, and whether 3 sigma covers the distance from
cellkit's X to the closed form with the lowest chain reprojection ("the best other result"). With the robot
poses as reported, the chain figure is the closed forms' own criterion: a fit that corrects the robot poses
(cellkit's, the published one of kuka_1) pays for that there. So kuka_1 is also set against its published
result in that result's own figures: the mean reprojection with the robot poses corrected, and |X t|.

    python benchmarks/handeye_real.py [--kuka DIR] [--jobs 2]
"""

from __future__ import annotations

import argparse
import multiprocessing
import shutil
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from cellkit.cli.handeye import MIN_VIEW_CORNERS
from cellkit.core.calib.intrinsics import calibrate_intrinsics, estimate_board_poses
from cellkit.core.geometry import matrix_to_rotvec, rotation_angle_deg
from cellkit.core.sensors.handeye import HAND_EYE_METHODS, ROBOT_WORLD_METHODS, opencv_hand_eye
from cellkit.core.sensors.handeye_fit import calibrate_hand_eye
from cellkit.core.sensors.handeye_scores import board_spread, chain_residuals, chain_rms
from cellkit.io.calib.detection import detect_session
from cellkit.io.calib.session import read_session
from cellkit.io.sensors.robot_poses import match_captures, read_robot_poses

ROOT = Path(__file__).resolve().parent.parent
CHARUCO = ROOT / "sample_data" / "ros_industrial_handeye"
METHODS = [*HAND_EYE_METHODS, *ROBOT_WORLD_METHODS]
PUBLISHED = {
    "charuco": "industrial_calibration's own test of this set asserts sqrt(cost per observation) < 1.5 px and PnP-vs-chain "
               "differences < 6 mm, 1.5 deg (its fit: pinhole, robot poses exact); its guess of X: "
               "t = (-19.6, 1278.4, 284.0) mm",
    "kuka": "calibration-rs (vision-calibration docs, same 30 images): fx 2057.8, fy 2058.4, cx 962.1, cy 609.9, "
            "reprojection 0.1346 px (mean, with robot-pose corrections up to 0.17 deg / 1.5 mm), |t| 280.6 mm",
}
# the published figures cellkit's own are set against: mean reprojection (px, robot poses corrected), |X t| (mm)
PUBLISHED_FIGURES = {"kuka": {"mean_px": 0.1346, "t_norm_mm": 280.6}}


def kuka_session(source: Path, into: Path) -> tuple[Path, Path]:
    """RWHE-Calib's kuka_1 folder as a cellkit session (images copied, poses to mm and quaternions)."""
    from scipy.spatial.transform import Rotation

    session = into / "kuka_1"
    (session / "kuka").mkdir(parents=True)
    T = np.loadtxt(source / "RobotPosesVec.txt").reshape(-1, 4, 4)
    lines = ["file,x,y,z,qx,qy,qz,qw"]
    for i, pose in enumerate(T):
        name = f"{i + 1:02d}.png"
        shutil.copy(source / name, session / "kuka" / name)
        q = Rotation.from_matrix(pose[:3, :3]).as_quat()
        lines.append(",".join([name, *(f"{v:.6f}" for v in pose[:3, 3] * 1000.0), *(f"{v:.9f}" for v in q)]))
    (session / "robot_poses.csv").write_text("\n".join(lines) + "\n")
    (session / "cellkit.toml").write_text("[board]\ncols = 28\nrows = 17\nsquare_mm = 20.0\n\n"
                                          "[rig]\ncameras = [\"kuka\"]\n")
    return session, session / "robot_poses.csv"


def load(session_dir: Path, poses_csv: Path, camera: str, jobs: int, intrinsics: str):
    """Corners, robot poses and intrinsics: ``given`` (the session's ``[factory]`` values, as ``cellkit handeye``
    takes them) or ``views`` (calibrated from the hand-eye views, as it does without them)."""
    session = read_session(session_dir)
    board = session.board
    poses = read_robot_poses(poses_csv)
    frames = session.frames[camera]
    index = match_captures(poses, frames, session.sync_tolerance_ms)
    # forkserver: a child forked after OpenCV's thread pool ran (the previous set's fits) can hang in it
    with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("forkserver")) as pool:
        detections = detect_session(session, board, executor=pool, cache=False)
    views = np.full((len(frames), board.n_corners, 2), np.nan)
    for i, det in enumerate(detections.detections[camera]):
        if det is not None and det.found:
            views[i] = det.corners
    use = (index >= 0) & (np.isfinite(views).all(axis=2).sum(axis=1) >= MIN_VIEW_CORNERS)
    views, R, t = views[use], poses.R[index[use]], poses.t[index[use]]
    if intrinsics == "given":
        K, dist = session.factory[camera]
        where = "the set's own (given)"
    else:
        fit = calibrate_intrinsics(views, board, detections.image_sizes[camera])
        K, dist = fit.K, fit.dist
        where = f"calibrated from the {fit.n_used} views (RMS {fit.rms_px:.3f} px, k1 {fit.dist[0]:+.3f})"
    return board, views, R, t, K, dist, where


def difference(R_a, t_a, R_b, t_b) -> tuple[np.ndarray, np.ndarray]:
    """(rotation of b relative to a about a's camera axes, rad (3,); t_b - t_a, mm (3,))."""
    return matrix_to_rotvec(R_a.T @ R_b), t_b - t_a


def run(name: str, mode: str, session_dir: Path, poses_csv: Path, camera: str, jobs: int,
        intrinsics: str = "views") -> dict:
    """One set scored; ``intrinsics``: ``given``, ``views`` (see `load`) or ``free``: the given ones refined in
    cellkit's fit (``--free-intrinsics``), then used by every method."""
    board, views, robot_R, robot_t, K, dist, where = load(session_dir, poses_csv, camera, jobs,
                                                          "given" if intrinsics == "free" else intrinsics)
    cam_R, cam_t, _ = estimate_board_poses(views, board, K, dist)
    ok = np.isfinite(cam_t).all(axis=1)
    views, robot_R, robot_t = views[ok], robot_R[ok], robot_t[ok]
    fit = calibrate_hand_eye(views, board, K, dist, robot_R, robot_t, mode, free_intrinsics=intrinsics == "free")
    if intrinsics == "free":
        K, dist = fit.K, fit.dist
        where = f"the given ones refined in cellkit's fit (--free-intrinsics: fx {K[0, 0]:.1f}, k1 {dist[0]:+.3f})"
    cam_R, cam_t, _ = estimate_board_poses(views, board, K, dist)
    obj = board.object_points()
    estimates = {**opencv_hand_eye(robot_R, robot_t, cam_R, cam_t, mode), "cellkit": (fit.R, fit.t)}
    rows = {}
    for method, est in estimates.items():
        if est is None:
            rows[method] = None
            continue
        rms, _ = chain_rms(*est, robot_R, robot_t, cam_R, cam_t, views, obj, K, dist, mode)
        rows[method] = {"X": est, "spread": board_spread(*est, robot_R, robot_t, cam_R, cam_t, mode), "chain_px": rms}
    own = chain_residuals(fit.R, fit.t, fit.board_R, fit.board_t, robot_R, robot_t, views, obj, K, dist, mode)
    return {"name": name, "mode": mode, "n": len(views), "where": where, "rows": rows, "fit": fit,
            "own_chain_px": float(np.sqrt(np.mean(np.sum(own**2, axis=1))))}


def report(res: dict) -> None:
    fit, rows = res["fit"], res["rows"]
    frame = "board -> base" if res["mode"] == "eye-in-hand" else "board -> flange"
    print(f"\n== {res['name']} ({res['mode']}, {res['n']} views; intrinsics {res['where']})")
    print(f"{'method':<11} {'X rotvec deg':>26} {'X t mm':>28} {'spread mm':>10} {'deg':>7} {'chain px':>9}")
    for method in [*METHODS, "cellkit"]:
        row = rows.get(method)
        if row is None:
            print(f"{method:<11} failed (NaN or not a rotation)")
            continue
        rv = np.degrees(matrix_to_rotvec(row["X"][0]))
        t = row["X"][1]
        print(f"{method:<11} {rv[0]:8.3f} {rv[1]:8.3f} {rv[2]:8.3f}  {t[0]:9.2f} {t[1]:9.2f} {t[2]:9.2f} "
              f"{row['spread'][0]:10.2f} {row['spread'][1]:7.3f} {row['chain_px']:9.3f}")
    closed = {m: r for m, r in rows.items() if m != "cellkit" and r is not None}
    names = list(closed)
    rot = max(rotation_angle_deg(closed[a]["X"][0], closed[b]["X"][0]) for a in names for b in names)
    trans = max(np.linalg.norm(closed[a]["X"][1] - closed[b]["X"][1]) for a in names for b in names)
    print(f"spread between the {len(names)} closed forms: {float(rot):.3f} deg, {trans:.2f} mm (largest pair)")
    best_chain = min(names, key=lambda m: closed[m]["chain_px"])
    best_pos = min(names, key=lambda m: closed[m]["spread"][0])
    ck = rows["cellkit"]
    print(f"{frame} spread: cellkit {ck['spread'][0]:.2f} mm / {ck['spread'][1]:.3f} deg, best closed form "
          f"{best_pos} {closed[best_pos]['spread'][0]:.2f} mm (ratio {ck['spread'][0] / closed[best_pos]['spread'][0]:.3f})")
    print(f"chain reprojection: cellkit {ck['chain_px']:.3f} px, best closed form {best_chain} "
          f"{closed[best_chain]['chain_px']:.3f} px (ratio {ck['chain_px'] / closed[best_chain]['chain_px']:.3f}); "
          f"at cellkit's own board pose {res['own_chain_px']:.3f} px")
    s_rot, s_t = np.radians(fit.rotation_std_deg), fit.translation_std_mm
    d_rot, d_t = difference(fit.R, fit.t, *closed[best_chain]["X"])
    print(f"cellkit 1 sigma: rotation {np.degrees(s_rot).round(3)} deg, translation {s_t.round(2)} mm; "
          f"robot noise fitted {fit.robot_sigma_fitted[0]:.2g} rad / {fit.robot_sigma_fitted[1]:.2g} mm per axis; "
          f"corner noise {fit.corner_sigma_px:.3f} px")
    covered = bool(np.all(np.abs(d_rot) <= 3 * s_rot) and np.all(np.abs(d_t) <= 3 * s_t))
    print(f"distance to {best_chain}: rotation {np.degrees(d_rot).round(3)} deg ({np.degrees(np.linalg.norm(d_rot)):.3f}), "
          f"translation {d_t.round(2)} mm ({np.linalg.norm(d_t):.2f}); per axis in sigmas "
          f"{np.abs(d_rot / s_rot).round(2)} / {np.abs(d_t / s_t).round(2)}: 3 sigma covers it: {covered}")
    print(f"published: {PUBLISHED[res['name']]}")
    if res["name"] in PUBLISHED_FIGURES:
        against_published(fit, PUBLISHED_FIGURES[res["name"]])


def against_published(fit, published: dict) -> None:
    """cellkit's fit set against a published result in the figures it gives: the mean reprojection with the
    robot poses corrected (both fits correct them) and |X t|, with cellkit's 1 sigma of |X t| from its
    covariance (along t)."""
    ratio = fit.mean_px / published["mean_px"]
    norm = float(np.linalg.norm(fit.t))
    along = fit.t / norm
    sigma = float(np.sqrt(along @ fit.X_cov[3:, 3:] @ along))
    off = norm - published["t_norm_mm"]
    print(f"against the published result: reprojection (robot poses corrected, mean) cellkit {fit.mean_px:.4f} px, "
          f"published {published['mean_px']:.4f} px (ratio {ratio:.3f}); |X t| cellkit {norm:.2f} mm, published "
          f"{published['t_norm_mm']:.1f} mm: {off:+.2f} mm = {abs(off) / sigma:.2f} sigma (1 sigma {sigma:.2f} mm): "
          f"3 sigma covers it: {abs(off) <= 3 * sigma}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--kuka", type=Path, help="RWHE-Calib's Datasets/kuka_1 folder (not shipped)")
    parser.add_argument("--jobs", type=int, default=2, help="detection worker processes")
    args = parser.parse_args()
    for intrinsics in ("given", "free", "views"):
        report(run("charuco", "eye-to-hand", CHARUCO, CHARUCO / "robot_poses.csv", "mako", args.jobs, intrinsics))
    if args.kuka is None:
        print("\n(kuka_1 skipped: pass --kuka DIR, RWHE-Calib's Datasets/kuka_1; it is not shipped)")
        return
    with tempfile.TemporaryDirectory() as tmp:
        session, poses = kuka_session(args.kuka, Path(tmp))
        report(run("kuka", "eye-in-hand", session, poses, "kuka", args.jobs, "views"))


if __name__ == "__main__":
    main()
