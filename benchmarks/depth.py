"""Depth-to-colour extrinsics of a D455-like RGB-D camera: cellkit's fit against plain baselines, on synthetic truth.

Per seed, one RGB-D camera (colour 1280 x 720, depth 848 x 480 by default), the board (7 x 4, 60 mm squares,
30 mm margin) in ``--views`` poses 0.8-2.0 m away, D455-like depth (1 mm at 1 m growing with distance squared,
holes at edges and on dark squares, a 0.3-0.8 % depth scale error), device extrinsics 0.6 deg / 4 mm off.
Board poses in the colour camera: ``--poses true`` (a perfect colour calibration) or ``pnp`` (default: the
colour image rendered and detected, PnP with the true intrinsics: real corner noise). Every method labels the
same depth images (seeded from the device extrinsics) and is scored against the truth:

- ``truth``: the true extrinsics and scale (ATOM's errors there are the floor: depth noise and pixel size);
- ``nominal``: the device's extrinsics (what a user has without calibration);
- ``plane ICP``: point-to-plane registration of the board-plane points to the colour boards' planes, pose only;
- ``plane + scale``: the same with the depth scale free (cellkit's fit without the longitudinal residuals);
- ``cellkit``: orthogonal + longitudinal residuals, pose and depth scale (`fit_depth_extrinsics`);
- ``cellkit fixed scale``: the same with the scale held at 1.

Prints rotation error (deg), translation error (mm), depth-scale error and ATOM's orthogonal / longitudinal
(mm) and depth-to-colour (px) RMS per method per seed, then the means.

    python benchmarks/depth.py [--seeds 3] [--views 10] [--poses pnp|true] [--depth-size 848 480]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from cellkit.core.calib.adjustment.bundle import bundle_adjust
from cellkit.core.calib.adjustment.problem import BundleOptions, BundleProblem
from cellkit.core.sensors.depth_fit import depth_errors, fit_depth_extrinsics
from cellkit.core.sensors.depth_joint import depth_point_sensor
from cellkit.core.sensors.depth_label import label_board
from cellkit.core.calib.detection.detect import detect_corners
from cellkit.core.calib.pose import solve_board_pose
from cellkit.core.geometry import compose, rotation_angle_deg, rotvec_to_matrix
from cellkit.core.synth.depth import render_depth, synthesize_rgbd
from cellkit.core.synth.render import render_view



def colour_poses(scene, mode: str, seed: int):
    """Board -> colour poses (the truth, or PnP on the detected corners of the rendered colour images) and the
    detected corners (V, P, 2) (None with the true poses)."""
    if mode == "true":
        return scene.board_R, scene.board_t, None
    Rs, ts, corners = [], [], []
    for v in range(len(scene.board_R)):
        image = render_view(scene.colour, scene.board, scene.board_R[v], scene.board_t[v],
                            rng=np.random.default_rng([seed, v]), margin_mm=scene.margin_mm,
                            background=np.full(scene.colour.image_size[::-1], 90.0, np.float32))
        detection = detect_corners(image, scene.board)
        if detection.corners is None:
            raise RuntimeError(f"seed {seed} view {v}: the board was not detected in the rendered colour image")
        rvec, tvec = solve_board_pose(scene.board.object_points(), detection.corners, scene.colour.K, scene.colour.dist)
        Rs.append(rotvec_to_matrix(rvec.ravel()))
        ts.append(tvec.ravel())
        corners.append(detection.corners)
    return np.array(Rs), np.array(ts), np.array(corners)


def bundle_fit(scene, corners, labels, board_R, board_t, start, sensor_pass: str, edge_offset: bool = True):
    """The depth camera from the bundle adjustment of the colour corners (intrinsics held at the truth, as the
    PnP poses are) with the depth rows, started from the second stage's extrinsics."""
    R, t, scale = start
    sensor = depth_point_sensor(0, labels, range(len(labels)), board_R, board_t, scene.board, scene.margin_mm,
                                dataclasses.replace(scene.nominal, R=R, t=t), scale, scene.errors.noise,
                                edge_offset=edge_offset)
    problem = BundleProblem(corners[None], scene.board, scene.colour.K[None], scene.colour.dist[None],
                            np.eye(3)[None], np.zeros((1, 3)), board_R, board_t, held=True, sensors=[sensor])
    result = bundle_adjust(problem, BundleOptions(sensor_pass=sensor_pass))
    fit = result.sensors[0]
    return fit.R, fit.t, fit.scale


def run_seed(seed: int, n_views: int, poses: str, depth_size: tuple[int, int]) -> dict:
    scene = synthesize_rgbd(seed, n_views, depth_size=depth_size)
    board_R, board_t, corners = colour_poses(scene, poses, seed)
    labels = [label_board(render_depth(scene, v), scene.nominal, scene.board, scene.margin_mm,
                          *compose(scene.nominal.R, scene.nominal.t, board_R[v], board_t[v]), scene.errors.noise)
              for v in range(n_views)]
    fit = lambda **kw: fit_depth_extrinsics(labels, board_R, board_t, scene.board, scene.margin_mm, scene.nominal,  # noqa: E731
                                            scene.errors.noise, **kw)[:3]
    solutions = {"truth": (scene.depth.R, scene.depth.t, scene.errors.scale), "nominal": (scene.nominal.R, scene.nominal.t, 1.0), "plane ICP": fit(fit_scale=False, longitudinal=False),
                 "plane + scale": fit(longitudinal=False),
                 "cellkit": fit(), "cellkit fixed scale": fit(fit_scale=False)}
    if corners is not None:
        for name, how, offset in (("BA joint, half px edge", "joint", False), ("BA second stage", "second_stage", True),
                                  ("BA joint", "joint", True)):
            solutions[name] = bundle_fit(scene, corners, labels, board_R, board_t, solutions["cellkit"], how, offset)
    rows = {}
    for name, (R, t, scale) in solutions.items():
        e = depth_errors(labels, board_R, board_t, scene.board, scene.margin_mm, scene.colour, R, t, scale)
        rows[name] = (float(rotation_angle_deg(R, scene.depth.R)), float(np.linalg.norm(t - scene.depth.t)),
                      scale - scene.errors.scale, e.orthogonal_mm, e.longitudinal_mm, e.depth_to_colour_px)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--views", type=int, default=10)
    parser.add_argument("--poses", choices=("pnp", "true"), default="pnp")
    parser.add_argument("--depth-size", type=int, nargs=2, default=(848, 480))
    args = parser.parse_args()
    header = f"{'method':>22}  {'rot deg':>8}  {'t mm':>6}  {'scale err':>9}  {'orth mm':>7}  {'long mm':>7}  {'d2c px':>6}"
    total = {}
    for seed in range(args.seeds):
        start = time.perf_counter()
        rows = run_seed(seed, args.views, args.poses, tuple(args.depth_size))
        print(f"\nseed {seed} ({args.views} views, colour poses {args.poses}, {time.perf_counter() - start:.1f} s)\n{header}")
        for name, r in rows.items():
            total.setdefault(name, []).append(r)
            print(f"{name:>22}  {r[0]:8.3f}  {r[1]:6.2f}  {r[2]:+9.5f}  {r[3]:7.2f}  {r[4]:7.2f}  {r[5]:6.2f}")
    print(f"\nmean over {args.seeds} seeds (|scale err|)\n{header}")
    for name, rs in total.items():
        r = np.abs(np.array(rs)).mean(axis=0)
        print(f"{name:>22}  {r[0]:8.3f}  {r[1]:6.2f}  {r[2]:9.5f}  {r[3]:7.2f}  {r[4]:7.2f}  {r[5]:6.2f}")


if __name__ == "__main__":
    main()
