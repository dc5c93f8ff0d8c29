"""Bundle-adjustment scale: memory and time of one Levenberg-Marquardt iteration (normal equations, Schur
complement, step) for 6 and 20 cameras, the normal equations assembled in chunks (`CHUNK_ROWS`, what the
solver uses) against all observations at once (``chunk_rows=0``, the old path), in this one process.

The problem is a synthetic ring of cameras around a table with a 7 x 4 board per set, each set seen by
``--seen`` cameras (default: a third of the ring, at least 3). Memory is the tracemalloc peak during the
iteration (numpy reports its buffers to tracemalloc), per observation = peak / observations.

    python benchmarks/scale.py [--sets 600] [--cameras 6 20] [--seen K] [--repeat 2]
"""

from __future__ import annotations

import argparse
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellkit.core.calib.board import Board  # noqa: E402
from cellkit.core.calib.adjustment.jacobian import CHUNK_ROWS, SparseProblem  # noqa: E402
from cellkit.core.geometry import matrix_to_rotvec  # noqa: E402


def ring_problem(n_cam: int, n_sets: int, n_seen: int, seed: int = 0) -> SparseProblem:
    """A SparseProblem shaped like a calibration: reference camera 0 fixed, free intrinsics (k3 fixed)."""
    rng = np.random.default_rng(seed)
    board = Board(7, 4, 25.0)
    obj = board.object_points() - board.object_points().mean(axis=0)
    poses = []
    for c in range(n_cam):
        a = 2 * np.pi * c / n_cam
        centre = np.array([2000 * np.cos(a), 2000 * np.sin(a), 900.0])
        z = -centre / np.linalg.norm(centre)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        poses.append(np.r_[matrix_to_rotvec(R), -R @ centre])
    cam_pose = np.concatenate([np.array(poses), np.zeros((1, 6))])
    board_pose = np.c_[rng.normal(0, 0.3, (n_sets, 3)), rng.uniform(-200, 200, (n_sets, 3))]
    cams = np.array([rng.choice(n_cam, n_seen, replace=False) for _ in range(n_sets)])  # (S, K)
    cam_i = np.repeat(cams.ravel(), len(obj))
    set_i = np.repeat(np.repeat(np.arange(n_sets), n_seen), len(obj))
    points = np.tile(obj, (n_sets * n_seen, 1))
    intr = np.tile([900.0, 900.0, 640.0, 360.0, -0.05, 0.06, 0.0, 0.0, 0.0], (n_cam, 1))
    intr_free = np.ones((n_cam, 9), dtype=bool)
    intr_free[:, 8] = False
    pose_free = np.ones((n_cam + 1, 6), dtype=bool)
    pose_free[[0, n_cam]] = False
    problem = SparseProblem(points, np.zeros((len(points), 2)), (cam_i, cam_i, set_i), intr, cam_pose, board_pose,
                            intr_free, pose_free)
    problem.uv = problem.project(problem.pack()) + rng.normal(0, 0.3, (len(points), 2))
    return problem


def iteration(problem: SparseProblem, x: np.ndarray, chunk_rows: int) -> np.ndarray:
    parts = problem.normal_equations(x, np.ones(len(problem.uv)), chunk_rows=chunk_rows)
    return problem.blocks.solve(parts, 1e-3)


def measure(problem, chunk_rows, repeat):
    x = problem.pack()
    iteration(problem, x, chunk_rows)  # warm-up
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        step = iteration(problem, x, chunk_rows)
        times.append(time.perf_counter() - start)
    tracemalloc.start()
    iteration(problem, x, chunk_rows)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return min(times), peak, step


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", type=int, default=600)
    parser.add_argument("--cameras", type=int, nargs="+", default=[6, 20])
    parser.add_argument("--seen", type=int, default=None, help="cameras seeing each set (default max(3, C // 3))")
    parser.add_argument("--repeat", type=int, default=2)
    args = parser.parse_args()
    print(f"{'cameras':>7} {'sets':>5} {'observations':>12} {'path':>14} {'s / iteration':>13} "
          f"{'peak MB':>8} {'bytes / obs':>11}")
    for n_cam in args.cameras:
        seen = args.seen or max(3, n_cam // 3)
        problem = ring_problem(n_cam, args.sets, min(seen, n_cam))
        n_obs = len(problem.uv)
        results = {}
        for label, chunk in (("all at once", 0), (f"chunks {CHUNK_ROWS}", CHUNK_ROWS)):
            t, peak, step = measure(problem, chunk, args.repeat)
            results[label] = (t, peak, step)
            print(f"{n_cam:>7} {args.sets:>5} {n_obs:>12} {label:>14} {t:>13.3f} {peak / 1e6:>8.1f} {peak / n_obs:>11.0f}")
        (t0, p0, s0), (t1, p1, s1) = results.values()
        same = np.max(np.abs(s0 - s1)) / max(np.max(np.abs(s0)), 1e-300)
        print(f"{'':>7} chunked / all at once: time {t1 / t0:.2f}x, peak memory {p1 / p0:.2f}x, "
              f"step relative difference {same:.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
