"""The seed's particle-swarm baseline on the synthetic cell."""

import numpy as np
import pytest

from cellkit.core.errors import CalibrationError
from cellkit.core.geometry import project_points, rotation_angle_deg, rotvec_to_matrix
from cellkit.core.calib.pso import pso_refine
from cellkit.core.synth.cell import synthesize_cell, true_observations, truth_in_reference_frame


@pytest.fixture(scope="module")
def cell():
    """Synthetic cell, noisy corners, true intrinsics and board poses, camera poses ~1 deg / 25 mm off."""
    synth = synthesize_cell(seed=4, n_sets=40, n_closeups=0)
    obs = true_observations(synth)
    rng = np.random.default_rng(0)
    corners = obs.corners + rng.normal(0, 0.2, obs.corners.shape)
    truth = truth_in_reference_frame(synth.cameras, 0)
    ref = synth.cameras[0]
    R_true = np.stack([c.R for c in truth])
    t_true = np.stack([c.t for c in truth])
    # Board -> reference-camera poses of the truth: the "initial estimate" PSO holds fixed.
    board_R = np.stack([ref.R @ s.R for s in synth.sets])
    board_t = np.stack([ref.R @ s.t + ref.t for s in synth.sets])
    R0 = np.array([rotvec_to_matrix(rng.normal(0, 0.012, 3)) @ R for R in R_true])
    t0 = t_true + rng.normal(0, 15, t_true.shape)
    R0[0], t0[0] = np.eye(3), 0.0
    K = np.stack([c.K for c in synth.cameras])
    dist = np.stack([c.dist for c in synth.cameras])
    return dict(board=synth.board, corners=corners, K=K, dist=dist, R0=R0, t0=t0, R_true=R_true, t_true=t_true,
                board_R=board_R, board_t=board_t)


def refine(c, **kwargs):
    return pso_refine(c["corners"], c["board"], c["K"], c["dist"], c["R0"], c["t0"], c["board_R"], c["board_t"],
                      **kwargs)


def test_pso_lowers_the_reprojection_error_and_moves_towards_truth(cell):
    result = refine(cell)
    assert result.mse_px2 < 0.5 * result.initial_mse_px2
    assert np.all(np.diff(result.mse_history) <= 0)
    assert len(result.mse_history) == 101
    start_error = rotation_angle_deg(cell["R0"], cell["R_true"]).mean()
    assert rotation_angle_deg(result.R, cell["R_true"]).mean() < start_error
    np.testing.assert_array_equal(result.R[0], np.eye(3))
    np.testing.assert_array_equal(result.t[0], np.zeros(3))


def test_final_mse_is_eq_4_11_at_the_result(cell):
    result = refine(cell, n_iterations=10)
    sq = []
    for c in range(len(cell["K"])):
        for s in range(cell["corners"].shape[1]):
            if np.isfinite(cell["corners"][c, s]).all():
                world = cell["board"].object_points() @ cell["board_R"][s].T + cell["board_t"][s]
                uv = project_points(world, cell["K"][c], cell["dist"][c], result.R[c], result.t[c])
                sq.append(np.sum((uv - cell["corners"][c, s]) ** 2, axis=1))
    assert result.mse_px2 == pytest.approx(np.mean(np.concatenate(sq)), rel=1e-9)
    np.testing.assert_allclose(np.nansum(result.residuals**2) / np.isfinite(result.residuals[..., 0]).sum(),
                               result.mse_px2, rtol=1e-9)


def test_pso_is_deterministic_for_a_seed(cell):
    a, b = refine(cell, n_iterations=15, seed=3), refine(cell, n_iterations=15, seed=3)
    np.testing.assert_array_equal(a.R, b.R)
    np.testing.assert_array_equal(a.mse_history, b.mse_history)
    other = refine(cell, n_iterations=15, seed=4)
    assert not np.array_equal(a.mse_history, other.mse_history)


def test_search_box_bounds_the_offsets(cell):
    result = refine(cell, n_iterations=20, box_rad=0.001, box_mm=2.0)
    offsets = rotation_angle_deg(result.R, cell["R0"])
    assert offsets.max() <= np.degrees(0.001 * np.sqrt(3)) + 1e-9
    assert np.abs(result.t - cell["t0"]).max() <= 2.0 + 1e-9


def test_nan_intrinsics_are_refused(cell):
    K = cell["K"].copy()
    K[1, 0, 0] = np.nan
    with pytest.raises(CalibrationError, match="K contains NaN"):
        refine({**cell, "K": K})
