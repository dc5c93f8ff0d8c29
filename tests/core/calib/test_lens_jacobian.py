"""The bundle adjustment's analytic Jacobian for every lens model, against finite differences."""

import numpy as np
import pytest

from cellkit.core.calib.adjustment.jacobian import SparseProblem, intrinsics_vector, intrinsics_width

from rigs import jacobian_mismatch

# Wide-angle coefficients of each model (as in tests/core/test_lens.py).
MODELS = {
    "radtan": np.array([-0.11, 0.024, 8e-4, -5e-4, 0.003]),
    "rational": np.array([0.52, 0.081, -2e-4, 1e-4, 0.0013, 0.87, 0.19, 0.012]),
    "fisheye": np.array([0.021, -0.0043, 0.0011, -0.00021]),
}

MIXED = ("fisheye", "rational", "radtan")


@pytest.mark.parametrize("models", [("rational", "rational"), ("fisheye", "fisheye"), MIXED],
                         ids=["rational", "fisheye", "mixed"])  # radtan alone: tests/core/calib/test_bundle.py
def test_analytic_jacobian_matches_finite_differences(models):
    rng = np.random.default_rng(7)
    n_cam, n_board, n_pts = len(models), 3, 12
    K = np.stack([np.array([[540.0 + 20 * c, 0.0, 640.0 + c], [0.0, 541.0 + 20 * c, 360.0 - c], [0.0, 0.0, 1.0]])
                  for c in range(n_cam)])
    intr = intrinsics_vector(K, [MODELS[m] * rng.uniform(0.8, 1.2) for m in models], intrinsics_width(models))
    cam_pose = np.concatenate([np.zeros((1, 6)), np.c_[rng.normal(0, 0.2, (n_cam - 1, 3)), rng.normal(0, 60, (n_cam - 1, 3))]])
    board_pose = np.c_[rng.normal(0, 0.3, (n_board, 3)), rng.uniform(-500, 500, (n_board, 2)), rng.uniform(500, 700, n_board)]
    grid = np.stack(np.meshgrid(np.arange(4), np.arange(3)), -1).reshape(-1, 2) * 60.0 - 90.0
    cam_i, board_i, pt_i = (a.ravel() for a in np.meshgrid(np.arange(n_cam), np.arange(n_board), np.arange(n_pts), indexing="ij"))
    points = np.c_[grid[pt_i], np.zeros(len(pt_i))]
    intr_free = np.zeros(intr.shape, bool)
    for c, m in enumerate(models):
        intr_free[c, : 4 + len(MODELS[m])] = True
    pose_free = np.ones(cam_pose.shape, bool)
    pose_free[0] = False
    problem = SparseProblem(points, np.zeros((len(points), 2)), (cam_i, cam_i, board_i), intr, cam_pose, board_pose,
                            intr_free, pose_free, models=models)
    problem.uv = problem.project(problem.pack()) + rng.normal(0, 0.5, (len(points), 2))
    x = problem.pack()
    assert jacobian_mismatch(problem, x) < 1e-5
    analytic = problem.jacobian(x).toarray()
    # The Schur-complement step of the wider (rational: 4 + 8 intrinsics) blocks is the dense damped
    # Gauss-Newton step. Damped: the six rational radial terms are nearly degenerate (cond(J) ~ 1e8), so
    # the undamped normal equations are singular in double precision, for any solver.
    lam = 1e-3
    step = problem.blocks.solve(problem.normal_equations(x, np.ones(len(points))), lam)
    H = analytic.T @ analytic
    H[np.diag_indices_from(H)] *= 1.0 + lam
    dense = np.linalg.solve(H, -analytic.T @ problem.residuals(x))
    np.testing.assert_allclose(step, dense, rtol=1e-6, atol=1e-6 * np.abs(dense).max())
