"""Point-sensor rows in the bundle adjustment's problem: analytic derivatives against central differences, and
the Schur-complement step with them against the dense Gauss-Newton step."""

from __future__ import annotations

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.adjustment.jacobian import SparseProblem
from cellkit.core.calib.adjustment.sensor_residuals import SensorRows
from rigs import jacobian_mismatch

BOARD = Board(5, 4, 40.0)


def _problem(rng):
    # 2 cameras (camera 1 carries the sensor and has a free pose), 3 boards, every corner seen by both
    n_pts, n_board = BOARD.n_corners, 3
    cam_i = np.repeat(np.arange(2), n_board * n_pts)
    board_i = np.tile(np.repeat(np.arange(n_board), n_pts), 2)
    points = np.tile(BOARD.object_points(), (2 * n_board, 1))
    intr = np.array([[640.0, 642.0, 320.0, 240.0, -0.05, 0.02, 0.001, -0.001, 0.0]] * 2)
    cam_pose = np.array([[0, 0, 0, 0, 0, 0], [0.02, -0.3, 0.01, 300.0, 5.0, 40.0]])
    board_pose = np.column_stack([rng.normal(size=(n_board, 3)) * 0.3, rng.normal(size=(n_board, 3)) * 50 + [0, 0, 1200]])
    n = 30
    normal = rng.normal(size=(n, 3))
    rows = SensorRows(np.zeros(n, int), np.ones(n, int), rng.integers(0, n_board, n),
                      rng.normal(size=(n, 3)) * 100 + [0, 0, 1200], normal / np.linalg.norm(normal, axis=1, keepdims=True),
                      rng.normal(size=n), np.array([[0.01, -0.02, 0.005, -59.0, 0.3, 0.2, 0.004, 0.1]]),
                      np.ones((1, 8), bool), np.where(np.arange(n) % 2 == 0, 2.5, 0.0))
    intr_free = np.zeros(intr.shape, bool)
    intr_free[:, :8] = True
    pose_free = np.array([[False] * 6, [True] * 6])
    return SparseProblem(points, rng.normal(size=(len(points), 2)) * 2 + [320, 240], (cam_i, cam_i, board_i), intr,
                         cam_pose, board_pose, intr_free, pose_free, sensors=rows)


def test_sensor_rows_derivatives_and_schur_step():
    problem = _problem(np.random.default_rng(4))
    x = problem.pack()
    assert problem.n_global == 16 + 6 + 8 and problem.n_residuals == 2 * len(problem.uv) + 30
    assert jacobian_mismatch(problem, x) < 1e-5
    step = problem.blocks.solve(problem.normal_equations(x, np.ones(len(problem.obs_weight))), 0.0)
    dense = np.linalg.lstsq(problem.jacobian(x).toarray(), -problem.residuals(x), rcond=None)[0]
    np.testing.assert_allclose(step, dense, rtol=1e-6, atol=1e-6 * np.abs(dense).max())
    # a subset keeps corners and sensor rows apart
    keep = np.ones(len(problem.obs_weight), bool)
    keep[-5:] = False
    keep[:3] = False
    part = problem.subset(keep, x)
    assert len(part.uv) == len(problem.uv) - 3 and len(part.sensors) == 25
    np.testing.assert_allclose(part.residuals(part.pack()), problem.residuals(x).reshape(-1, 2)[keep].ravel())
