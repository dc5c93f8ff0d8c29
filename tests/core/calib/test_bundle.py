"""Bundle adjustment against synthetic ground truth: a small ring of cameras around a moving board."""

import dataclasses

import numpy as np
import pytest

from cellkit.core.calib.board import Board
from cellkit.core.calib.adjustment.bundle import bundle_adjust, initial_board_poses
from cellkit.core.calib.adjustment.problem import BundleOptions, BundleProblem
from cellkit.core.errors import CalibrationError
from cellkit.core.geometry import project_points, rotation_angle_deg, rotvec_to_matrix

from rigs import jacobian_mismatch

BOARD = Board(9, 6, 40.0)  # bigger than the seed's 7 x 4 x 25 mm so that a test-sized rig pins every parameter
SIZE = (1280, 720)


def look_at(center, target):
    """World -> camera rotation of a camera at ``center`` looking at ``target`` (y roughly down)."""
    z = target - center
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, -1.0])
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def make_rig(n_cam=4, n_sets=40, n_closeups=10, seed=0):
    """Cameras on a ring at two heights around a table; boards tilted towards them above it.

    Returns a dict of the truth (K, dist, R, t, board_R, board_t board -> world, closeup poses
    board -> camera) and the error-free corners (C, S, P, 2) and close-up corners per camera.
    """
    rng = np.random.default_rng(seed)
    K, dist, R, t = [], [], [], []
    for c in range(n_cam):
        a = 2 * np.pi * c / n_cam
        center = np.array([1500 * np.cos(a), 1500 * np.sin(a), 800.0 + 500 * (c % 2)])
        Rc = look_at(center, np.array([0.0, 0.0, 100.0]))
        K.append(np.array([[640 + 2 * c, 0, 640 + c], [0, 641 + 2 * c, 360 - c], [0, 0, 1.0]]))
        dist.append([-0.05, 0.06, 1e-3, -5e-4, 0.0])
        R.append(Rc)
        t.append(-Rc @ center)
    K, dist, R, t = map(np.array, (K, dist, R, t))
    centre = BOARD.object_points().mean(axis=0)
    board_R, board_t = [], []
    for _ in range(n_sets):
        # Printed side up (board z down), tilted and turned at random.
        tilt = rotvec_to_matrix(np.r_[rng.normal(0, 0.35, 2), rng.uniform(-np.pi, np.pi)])
        board_R.append(tilt @ np.diag([1.0, -1.0, -1.0]))
        board_t.append(np.r_[rng.uniform(-300, 300, 2), rng.uniform(0, 300)] - board_R[-1] @ centre)
    board_R, board_t = np.array(board_R), np.array(board_t)
    corners = np.full((n_cam, n_sets, BOARD.n_corners, 2), np.nan)
    for s in range(n_sets):
        for c in range(n_cam):
            R_bc, t_bc = R[c] @ board_R[s], R[c] @ board_t[s] + t[c]
            if (-R_bc.T @ t_bc)[2] >= 0:  # blank back: the camera must be on the printed (-z) side
                continue
            uv = project_points(BOARD.object_points(), K[c], dist[c], R_bc, t_bc)
            if np.all((uv > 5) & (uv < np.array(SIZE) - 5)):
                corners[c, s] = uv
    closeups = {}
    for c in range(n_cam):
        views, poses_R, poses_t = [], [], []
        while len(views) < n_closeups:
            R_v = rotvec_to_matrix(np.r_[rng.normal(0, 0.9, 2), rng.normal(0, 0.3)])
            t_v = np.r_[rng.uniform(-400, 400), rng.uniform(-250, 250), rng.uniform(350, 600)] - R_v @ centre
            uv = project_points(BOARD.object_points(), K[c], dist[c], R_v, t_v)
            if (-R_v.T @ t_v)[2] < 0 and np.all((uv > 5) & (uv < np.array(SIZE) - 5)):
                views.append(uv), poses_R.append(R_v), poses_t.append(t_v)
        closeups[c] = (np.array(views), np.array(poses_R), np.array(poses_t))
    return dict(K=K, dist=dist, R=R, t=t, board_R=board_R, board_t=board_t, corners=corners, closeups=closeups)


def centres(R, t):
    return -np.einsum("cji,cj->ci", R, t)


def in_reference_frame(rig, reference=0):
    """True camera poses re-expressed in camera ``reference``'s frame."""
    R_ref, t_ref = rig["R"][reference], rig["t"][reference]
    R = rig["R"] @ R_ref.T
    return R, rig["t"] - np.einsum("cij,j->ci", R, t_ref)


def perturbed_start(rig, noise_px, seed=1, outlier_fraction=0.0):
    """Noisy detections and a start 1 % off in K, ~0.6 deg and 20 mm off in pose, zero distortion."""
    rng = np.random.default_rng(seed)
    corners = rig["corners"] + rng.normal(0, noise_px, rig["corners"].shape)
    seen = np.flatnonzero(np.isfinite(corners[..., 0]))
    bad = rng.choice(seen, int(outlier_fraction * len(seen)), replace=False)
    corners.reshape(-1, 2)[bad] += rng.choice([-1.0, 1.0], (len(bad), 2)) * rng.uniform(5, 15, (len(bad), 2))
    n_cam = len(rig["K"])
    K0 = rig["K"] * np.array([[1.01, 1, 1.003], [1, 0.99, 0.997], [1, 1, 1]])
    dist0 = np.zeros((n_cam, 5))
    R0 = np.array([rotvec_to_matrix(rng.normal(0, 0.01, 3)) @ R for R in rig["R"]])
    t0 = rig["t"] + rng.normal(0, 20, (n_cam, 3))
    closeups = {c: (v + rng.normal(0, noise_px, v.shape), R, t) for c, (v, R, t) in rig["closeups"].items()}
    board_R0, board_t0 = initial_board_poses(corners, BOARD, K0, dist0, R0, t0)
    return dict(corners=corners, K0=K0, dist0=dist0, R0=R0, t0=t0, board_R0=board_R0, board_t0=board_t0,
                closeups=closeups, outliers=bad)


OPTIONS = {f.name for f in dataclasses.fields(BundleOptions)}


def adjust(start, **kwargs):
    """The bundle adjustment of ``start``; keyword arguments go to the problem or to the options by name."""
    s = start
    blocks = {"closeups": s["closeups"], **{k: v for k, v in kwargs.items() if k not in OPTIONS}}
    problem = BundleProblem(s["corners"], BOARD, s["K0"], s["dist0"], s["R0"], s["t0"], s["board_R0"], s["board_t0"],
                            **blocks)
    return bundle_adjust(problem, BundleOptions(**{k: v for k, v in kwargs.items() if k in OPTIONS}))


@pytest.fixture(scope="module")
def rig():
    return make_rig(n_cam=4, n_sets=60, n_closeups=40)


def test_recovers_truth_from_perturbed_start(rig):
    result = adjust(perturbed_start(rig, 0.2))
    R_true, t_true = in_reference_frame(rig)
    # 0.2 px noise on 54-corner views leaves ~0.4 px uncertainty in the principal point, which is
    # ~0.04 deg of camera rotation: 0.1 deg is the honest bound with free intrinsics.
    assert rotation_angle_deg(result.R, R_true).max() < 0.1
    assert np.linalg.norm(centres(result.R, result.t) - centres(R_true, t_true), axis=1).max() < 3.0
    focal = result.K[:, [0, 1], [0, 1]] / rig["K"][:, [0, 1], [0, 1]] - 1
    assert np.abs(focal).max() < 1e-3
    floor = 0.2 * np.sqrt(2)
    assert np.all(np.abs(result.rms_px / floor - 1) < 0.1)
    assert result.success


def test_known_intrinsics_pin_extrinsics_tightly(rig):
    start = {**perturbed_start(rig, 0.2), "K0": rig["K"], "dist0": rig["dist"]}
    result = adjust(start, held=True)
    R_true, t_true = in_reference_frame(rig)
    assert rotation_angle_deg(result.R, R_true).max() < 0.05
    assert np.linalg.norm(centres(result.R, result.t) - centres(R_true, t_true), axis=1).max() < 1.0
    np.testing.assert_array_equal(result.K, rig["K"])
    np.testing.assert_array_equal(result.dist, rig["dist"])


def test_gross_outlier_corners_are_dropped(rig):
    start = perturbed_start(rig, 0.2, outlier_fraction=0.01)
    result = adjust(start)
    flagged = np.flatnonzero(result.outliers.ravel())
    assert set(start["outliers"]) <= set(flagged)
    assert len(flagged) < 1.2 * len(start["outliers"]) + 5
    R_true, _ = in_reference_frame(rig)
    assert rotation_angle_deg(result.R, R_true).max() < 0.1
    # Residuals are reported for every observation, outliers included, and NaN where unseen.
    assert np.isnan(result.residuals).any() == np.isnan(rig["corners"]).any()
    assert np.all(np.linalg.norm(result.residuals.reshape(-1, 2)[start["outliers"]], axis=1) > 3.0)


def test_zero_noise_is_exact_and_reference_stays_identity(rig):
    small = make_rig(n_cam=3, n_sets=12, n_closeups=0, seed=3)
    start = {**perturbed_start(small, 0.0), "closeups": None}
    calls = []
    result = adjust(start, reference=1, progress=lambda stage, iteration, cost: calls.append((stage, iteration, cost)))
    assert {stage for stage, _, _ in calls} == {"robust", "final"} and calls[-1][2] == pytest.approx(result.cost)
    np.testing.assert_array_equal(result.R[1], np.eye(3))
    np.testing.assert_array_equal(result.t[1], np.zeros(3))
    R_true, t_true = in_reference_frame(small, reference=1)
    np.testing.assert_allclose(result.R, R_true, atol=1e-9)
    np.testing.assert_allclose(result.t, t_true, atol=1e-6)
    np.testing.assert_allclose(result.K, small["K"], rtol=1e-9)
    assert result.overall_rms_px < 1e-6


def test_fix_intrinsics_per_camera(rig):
    start = perturbed_start(rig, 0.2)
    fixed = np.array([False, True, False, False])
    result = adjust(start, held=fixed)
    np.testing.assert_array_equal(result.K[1], start["K0"][1])
    np.testing.assert_array_equal(result.dist[1], start["dist0"][1])
    assert not np.allclose(result.K[0], start["K0"][0])


@pytest.mark.parametrize("simpler", [{}, {"square_pixels": [True, False, True], "centred": [False, False, True]}],
                         ids=["free", "square pixels and a held principal point"])
def test_analytic_jacobian_matches_finite_differences(simpler):
    from cellkit.core.calib.adjustment import bundle as bundle_module

    small = make_rig(n_cam=3, n_sets=4, n_closeups=2, seed=5)
    start = perturbed_start(small, 0.3)
    captured = {}

    def capture(problem, x0, **kwargs):
        captured["problem"], captured["x"] = problem, x0
        raise StopIteration

    original = bundle_module.solve_levenberg_marquardt
    bundle_module.solve_levenberg_marquardt = capture
    try:
        with pytest.raises(StopIteration):
            adjust(start, fit_k3=True, **simpler)
    finally:
        bundle_module.solve_levenberg_marquardt = original
    problem, x = captured["problem"], captured["x"]
    assert jacobian_mismatch(problem, x) < 1e-5
    if simpler:  # fy is fx (one column), the held principal point has none
        intr, _, _ = problem.unpack(x)
        assert intr[0, 0] == intr[0, 1] and intr[2, 0] == intr[2, 1] and intr[1, 0] != intr[1, 1]
        assert problem.intr_col[0, 1] == problem.intr_col[0, 0] and (problem.intr_col[2, 2:4] == -1).all()
    analytic = problem.jacobian(x).toarray()
    # The Schur-complement step equals the dense Gauss-Newton step.
    weights = np.ones(len(problem.uv))
    step = problem.blocks.solve(problem.normal_equations(x, weights), 0.0)
    dense = np.linalg.lstsq(analytic, -problem.residuals(x), rcond=None)[0]
    np.testing.assert_allclose(step, dense, rtol=1e-6, atol=1e-6 * np.abs(dense).max())


@pytest.mark.parametrize("name", ["K0", "dist0", "R0", "t0"])
def test_nan_initial_values_are_refused(rig, name):
    start = perturbed_start(rig, 0.2)
    bad = start[name].copy()
    bad[2].flat[0] = np.nan
    with pytest.raises(CalibrationError, match=rf"{name} contains NaN or inf \(entries \[2\]\)"):
        adjust({**start, name: bad})


def test_seen_set_without_board_pose_is_refused(rig):
    start = perturbed_start(rig, 0.2)
    board_t0 = start["board_t0"].copy()
    board_t0[5] = np.nan
    with pytest.raises(CalibrationError, match=r"seen sets \[5\]"):
        adjust({**start, "board_t0": board_t0})


def test_initial_board_poses_are_exact_without_noise():
    small = make_rig(n_cam=3, n_sets=10, n_closeups=0, seed=2)
    board_R, board_t = initial_board_poses(small["corners"], BOARD, small["K"], small["dist"], small["R"], small["t"])
    seen = np.isfinite(small["corners"]).all(axis=(0, 2, 3)) | np.isfinite(small["corners"][..., 0]).any(axis=(0, 2))
    np.testing.assert_allclose(board_R[seen], small["board_R"][seen], atol=1e-8)
    np.testing.assert_allclose(board_t[seen], small["board_t"][seen], atol=1e-5)
    assert np.isnan(board_R[~seen]).all()


def test_unusable_views_are_left_out_and_blind_cameras_refused(rig):
    start = perturbed_start(rig, 0.2)
    views, R_v, t_v = start["closeups"][0]
    R_v = R_v.copy()
    R_v[0] = np.nan  # a close-up without a pose estimate
    corners = start["corners"].copy()
    s = int(np.flatnonzero(np.isfinite(corners[1, :, 0, 0]))[0])
    corners[1, s, 3:] = np.nan  # a view with only 3 corners left
    result = adjust({**start, "corners": corners, "closeups": {**start["closeups"], 0: (views, R_v, t_v)}})
    assert np.isnan(result.closeup_residuals[0][0]).all() and np.isfinite(result.closeup_residuals[0][1]).all()
    assert np.isnan(result.residuals[1, s]).all()
    blind = corners.copy()
    blind[2] = np.nan
    with pytest.raises(CalibrationError, match=r"camera\(s\) \[2\] saw no board"):
        adjust({**start, "corners": blind, "closeups": None})


def test_normal_equations_in_chunks_are_the_same_and_their_memory_does_not_grow(rig):
    import tracemalloc

    from cellkit.core.calib.adjustment.jacobian import SparseProblem
    from cellkit.core.geometry import matrix_to_rotvec

    # rig's 4 cameras and 60 sets x 54 corners: ~12 000 observations, in chunks of 1024
    c_i, s_i, p_i = np.nonzero(np.isfinite(rig["corners"]).all(axis=-1))
    board_R, board_t = rig["board_R"], rig["board_t"]
    n_cam = len(rig["K"])
    intr = np.stack([rig["K"][:, 0, 0], rig["K"][:, 1, 1], rig["K"][:, 0, 2], rig["K"][:, 1, 2], *rig["dist"].T], axis=1)
    free = np.ones((n_cam, 9), dtype=bool)
    pose_free = np.ones((n_cam, 6), dtype=bool)
    pose_free[0] = False
    problem = SparseProblem(BOARD.object_points()[p_i], rig["corners"][c_i, s_i, p_i] + 0.3,
                            (c_i, c_i, s_i), intr, np.c_[matrix_to_rotvec(rig["R"]), rig["t"]],
                            np.c_[matrix_to_rotvec(board_R), board_t], free, pose_free)
    chunk = 1024
    assert len(problem.uv) > 5 * chunk
    x, w = problem.pack(), np.linspace(0.5, 2.0, len(problem.uv))
    tracemalloc.start()
    chunked = problem.normal_equations(x, w, chunk_rows=chunk)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    whole = problem.normal_equations(x, w, chunk_rows=0)
    for a, b in zip(chunked, whole):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12 * np.abs(b).max())
    # all at once the temporaries took ~2.8 KB per observation; in chunks they are one chunk's
    assert peak / len(problem.uv) < 1200, peak / len(problem.uv)
