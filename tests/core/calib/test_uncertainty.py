"""Covariance-based standard deviations, degenerate-view warnings and non-convergence, against truth."""

import dataclasses

import numpy as np
import pytest

from cellkit.core.calib.adjustment import bundle as bundle_module
from cellkit.core.calib.adjustment.bundle import bundle_adjust
from cellkit.core.calib.adjustment.problem import BundleOptions, BundleProblem
from cellkit.core.calib.adjustment.jacobian import SparseProblem, intrinsics_vector
from cellkit.core.calib.adjustment.solver import solve_levenberg_marquardt
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.pipeline import calibrate_rig
from cellkit.core.calib.report import format_report
from cellkit.core.calib.adjustment.uncertainty import TILT_SPREAD_MIN_DEG, tilt_spread_deg
from cellkit.core.errors import CalibrationError
from cellkit.core.geometry import matrix_to_rotvec, rotvec_to_matrix
from rigs import (BOARD, DIST, board_poses_facing, closeup_views, intrinsic_matrix, ring_cameras,
                  side_by_side_rig, synthetic_rig)

NOISE = 0.3


def _with_closeups(rig, closeups):
    o = rig.observations
    return Observations(o.cameras, o.image_sizes, o.corners, o.set_times_ms, closeups)


def parallel_rig(tilt_deg, n_sets=16, n_closeups=8, seed=0):
    """Two cameras side by side looking the same way; every board within ``tilt_deg`` of facing them."""
    return side_by_side_rig(lambda i: intrinsic_matrix(900.0 + 3 * i), tilt_deg, n_sets, n_closeups, seed)


def test_reported_std_matches_the_spread_over_noisy_trials():
    rng = np.random.default_rng(3)
    cams = ring_cameras(3)
    board_R, board_t = board_poses_facing(BOARD, 30, rng)
    exact = synthetic_rig(BOARD, cams, board_R, board_t, 0.0, rng).observations.corners
    closeups = {c: closeup_views(BOARD, cam.K, cam.dist, 10, 0.0, rng) for c, cam in enumerate(cams)}
    K = np.stack([c.K for c in cams])
    dist = np.stack([c.dist for c in cams])
    R = np.stack([c.R for c in cams])
    t = np.stack([c.t for c in cams])
    fx, trans, std_fx, std_t = [], [], [], []
    for trial in range(20):
        noise = np.random.default_rng(100 + trial)
        corners = exact + noise.normal(0, NOISE, exact.shape)
        noisy = {c: (v + noise.normal(0, NOISE, v.shape), Rv, tv) for c, (v, Rv, tv) in closeups.items()}
        result = bundle_adjust(BundleProblem(corners, BOARD, K, dist, R, t, board_R, board_t, closeups=noisy))
        assert result.success
        fx.append(result.K[1, 0, 0])
        trans.append(result.t[1])
        std_fx.append(result.std[1].fx)
        std_t.append(result.std[1].translation_mm)
        assert result.std[0].translation_mm == (0.0, 0.0, 0.0)  # the reference camera is the gauge
        assert np.isnan(result.std[0].dist[4])  # k3 held at 0
    # 20 trials estimate a std to ~16 %: a factor 1.5 either way is a real disagreement
    ratio_fx = np.mean(std_fx) / np.std(fx, ddof=1)
    ratio_t = np.mean(std_t, axis=0) / np.std(trans, axis=0, ddof=1)
    assert 1 / 1.5 < ratio_fx < 1.5, ratio_fx
    assert np.all((1 / 1.5 < ratio_t) & (ratio_t < 1.5)), ratio_t
    assert result.sigma_px == pytest.approx(NOISE, rel=0.1)


def test_fronto_parallel_views_warn_and_their_std_covers_the_error():
    cams, obs = parallel_rig(tilt_deg=1.0)
    # Along the flat fx-depth valley of near-parallel views LM may crawl to its iteration cap (3 seeds of
    # 5 converge here; this one does): then the error must name the cause per camera instead.
    try:
        run = calibrate_rig(obs, BOARD)
    except CalibrationError as exc:
        assert "did not converge" in str(exc)
        assert all(f"camera {c.name}: its board views span only" in str(exc) for c in cams)
        return
    cal = run.calibration
    kinds = {(w["camera"], w["kind"]) for w in cal.metrics["warnings"]}
    assert kinds >= {(c, k) for c in ("cam1", "cam2") for k in ("focal_std", "tilt_diversity")}
    for cam, truth in zip(cal.cameras, cams):
        assert cam.std.fx / cam.K[0, 0] > 0.05  # the data cannot pin fx: the std says so
        assert abs(cam.K[0, 0] - truth.K[0, 0]) < 3 * cam.std.fx
        assert cal.metrics["tilt_spread_deg"][cam.name] < TILT_SPREAD_MIN_DEG
    report = format_report(cal)
    assert "WARNING: camera cam1: focal length is poorly determined" in report
    assert "WARNING: camera cam2: its board views span only" in report
    assert run.warnings == cal.warnings and len(run.warnings) >= 4


def test_tilted_views_give_no_warning_and_a_small_std():
    cams, obs = parallel_rig(tilt_deg=30.0)
    cal = calibrate_rig(obs, BOARD).calibration
    assert cal.metrics["warnings"] == []
    for cam, truth in zip(cal.cameras, cams):
        assert cam.std.fx / cam.K[0, 0] < 0.005
        assert abs(cam.K[0, 0] - truth.K[0, 0]) < 4 * cam.std.fx
        assert cal.metrics["tilt_spread_deg"][cam.name] > 30.0
    assert "uncertainty (1 sigma" in format_report(cal) and "WARNING" not in format_report(cal)


def test_tilt_spread_of_parallel_and_turned_boards():
    tilt = rotvec_to_matrix(np.array([0.6, 0.0, 0.0]))  # all 34 deg towards the camera, the same way
    turned = [rotvec_to_matrix(np.array([0.0, 0.0, a])) @ tilt for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)]
    assert tilt_spread_deg(np.stack([tilt] * 5)) == pytest.approx(0.0, abs=1e-6)
    assert tilt_spread_deg(np.stack(turned)) == pytest.approx(2 * 34.4, abs=0.5)
    assert np.isnan(tilt_spread_deg(np.full((3, 3, 3), np.nan)))


# ---- non-convergence ----

def _single_camera_problem(fx_start=900.0, problem_class=SparseProblem):
    """One camera (pose fixed) and 6 tilted board poses: a small intrinsics fit with known truth."""
    rng = np.random.default_rng(5)
    K = intrinsic_matrix(900.0)
    obj = BOARD.object_points()
    poses = np.array([np.r_[rng.normal(0, 0.4, 2), rng.normal(0, 0.2), rng.uniform(-50, 50, 2), 600.0]
                      for _ in range(6)])
    index = (np.zeros(6 * len(obj), int), np.zeros(6 * len(obj), int), np.repeat(np.arange(6), len(obj)))
    points = np.tile(obj, (6, 1))
    K0 = K.copy()
    K0[0, 0] = K0[1, 1] = fx_start
    intr = intrinsics_vector(K[None], DIST[None])
    problem = problem_class(points, np.zeros((len(points), 2)), index, intr, np.zeros((1, 6)), poses,
                            np.arange(9)[None] < 8, np.zeros((1, 6), bool))
    problem.uv = problem.project(problem.pack()) + rng.normal(0, 0.2, (len(points), 2))
    problem.intr = intrinsics_vector(K0[None], DIST[None])
    return problem


class _UphillProblem(SparseProblem):
    """A wrong gradient sign: every step goes uphill, so the damping blows up away from the minimum."""

    def normal_equations(self, x, weights):
        U, g_group, V, g_board, W = super().normal_equations(x, weights)
        return U, -g_group, V, -g_board, W


def test_damping_that_blows_up_away_from_the_minimum_is_not_convergence():
    problem = _single_camera_problem(fx_start=950.0, problem_class=_UphillProblem)
    x, cost, _, converged, message = solve_levenberg_marquardt(problem, problem.pack())
    assert not converged and "damping blew up" in message


def test_restarting_at_the_minimum_is_convergence():
    problem = _single_camera_problem(fx_start=950.0)
    x, _, _, converged, _ = solve_levenberg_marquardt(problem, problem.pack())
    assert converged and problem.unpack(x)[0][0, 0] == pytest.approx(900.0, rel=0.05)
    # nothing is left to gain: whatever stops it, that is not a failure
    for ftol in (1e-10, 0.0):
        _, _, _, again, message = solve_levenberg_marquardt(problem, x, ftol=ftol, xtol=0.0)
        assert again, message


def test_iteration_cap_is_reported_by_the_bundle_and_refused_by_the_pipeline(monkeypatch):
    cams, obs = parallel_rig(tilt_deg=30.0, n_sets=10, n_closeups=6)
    def capped(problem, options=BundleOptions()):
        return bundle_adjust(problem, dataclasses.replace(options, max_iterations=1))

    monkeypatch.setattr(bundle_module, "bundle_adjust", capped)
    with pytest.raises(CalibrationError, match=r"bundle adjustment did not converge \(robust pass: maximum "
                                               r"number of iterations \(1\) reached"):
        calibrate_rig(obs, BOARD)


def test_robust_pass_alone_not_converging_is_a_warning(monkeypatch):
    cams, obs = parallel_rig(tilt_deg=30.0, n_sets=10, n_closeups=6)

    def robust_capped(problem, x0, **kwargs):
        if kwargs.get("loss") != "linear":
            kwargs["max_iterations"] = 1
        return solve_levenberg_marquardt(problem, x0, **kwargs)

    monkeypatch.setattr(bundle_module, "solve_levenberg_marquardt", robust_capped)
    cal = calibrate_rig(obs, BOARD).calibration
    (warning,) = [w for w in cal.metrics["warnings"] if w["kind"] == "not_converged"]
    assert warning["camera"] is None and "robust pass did not converge" in warning["message"]
    assert "WARNING: bundle adjustment: the robust pass did not converge" in format_report(cal)


def test_not_converged_bundle_result_says_which_pass():
    rng = np.random.default_rng(1)
    cams = ring_cameras(3)
    board_R, board_t = board_poses_facing(BOARD, 12, rng)
    corners = synthetic_rig(BOARD, cams, board_R, board_t, 0.2, rng).observations.corners
    K = np.stack([c.K * [[1.02], [1.02], [1]] for c in cams])
    R = np.stack([rotvec_to_matrix(matrix_to_rotvec(c.R) + 0.01) for c in cams])
    t = np.stack([c.t + 10.0 for c in cams])
    result = bundle_adjust(BundleProblem(corners, BOARD, K, np.zeros((3, 5)), R, t, board_R, board_t),
                           BundleOptions(max_iterations=2))
    assert not result.success and not result.robust_converged
    assert "robust pass: maximum number of iterations (2) reached" in result.message
