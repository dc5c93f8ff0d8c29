"""Intrinsics against ground truth: synthetic close-ups with known K and poses, and OpenCV's stereo samples."""

import numpy as np
import pytest
from rigs import BOARD, DIST, IMAGE_SIZE, closeup_views, intrinsic_matrix, opencv_stereo_views

from cellkit.core.calib.board import Board
from cellkit.core.errors import CalibrationError
from cellkit.core.geometry import rotation_angle_deg
from cellkit.core.calib.intrinsics import calibrate_intrinsics, compare_intrinsics, estimate_board_poses

NOISE = 0.3
K_TRUE = intrinsic_matrix(641.3)


def focal_error_pct(K):
    return 100 * max(abs(K[0, 0] / K_TRUE[0, 0] - 1), abs(K[1, 1] / K_TRUE[1, 1] - 1))


@pytest.fixture(scope="module")
def closeups():
    return closeup_views(BOARD, K_TRUE, DIST, 25, NOISE, np.random.default_rng(7))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_focal_length_and_principal_point_recovered(seed):
    views, _, _ = closeup_views(BOARD, K_TRUE, DIST, 25, NOISE, np.random.default_rng(seed))
    res = calibrate_intrinsics(views, BOARD, IMAGE_SIZE)
    assert focal_error_pct(res.K) < 0.5
    assert np.allclose(res.K[:2, 2], K_TRUE[:2, 2], atol=4.0)
    assert np.allclose(res.dist[:2], DIST[:2], atol=0.02)
    # 2-D residual RMS of Gaussian noise is sqrt(2) sigma, a little less after the fit
    assert 0.9 * np.sqrt(2) * NOISE < res.rms_px < 1.05 * np.sqrt(2) * NOISE
    assert res.used.all() and res.per_view_rms_px.shape == (25,)


def test_board_poses_match_truth(closeups):
    views, R_true, t_true = closeups
    res = calibrate_intrinsics(views, BOARD, IMAGE_SIZE)
    # one small board, 28 corners at 0.3 px: a single view's tilt is known to a fraction of a degree
    angle = rotation_angle_deg(res.board_R, R_true)
    assert np.median(angle) < 0.3 and angle.max() < 1.5
    offset = np.linalg.norm(res.board_t - t_true, axis=1)  # mm, board at 200-400 mm
    assert np.median(offset) < 1.0 and offset.max() < 3.0


def test_corrupted_views_are_rejected(closeups):
    views, _, _ = closeups
    bad = views.copy()
    rng = np.random.default_rng(3)
    bad[[2, 9, 17]] += rng.normal(0, 3.0, bad[[2, 9, 17]].shape)
    bad[20, :14] += [4.0, -3.0]  # half the corners shifted: a mis-detection
    res = calibrate_intrinsics(bad, BOARD, IMAGE_SIZE)
    assert set(np.flatnonzero(~res.used)) == {2, 9, 17, 20}
    assert np.isnan(res.board_R[[2, 9, 17, 20]]).all()
    assert focal_error_pct(res.K) < 0.5
    assert res.rms_px < 1.05 * np.sqrt(2) * NOISE
    # without rejection the corrupted views pull the solution away
    raw = calibrate_intrinsics(bad, BOARD, IMAGE_SIZE, outlier_sigma=np.inf)
    assert raw.used.all() and raw.rms_px > 2 * res.rms_px


def test_missing_views_are_skipped_and_input_untouched(closeups):
    views = closeups[0].copy()
    views[[0, 5]] = np.nan
    before = views.copy()
    res = calibrate_intrinsics(views, BOARD, IMAGE_SIZE)
    np.testing.assert_array_equal(views, before)
    assert not res.used[[0, 5]].any() and res.n_used == 23
    assert np.isnan(res.per_view_rms_px[[0, 5]]).all() and np.isnan(res.board_t[[0, 5]]).all()


def test_too_few_views_is_a_clear_error(closeups):
    views = closeups[0].copy()
    views[2:] = np.nan
    with pytest.raises(CalibrationError, match=r"only 2 usable views \(need 4\)"):
        calibrate_intrinsics(views, BOARD, IMAGE_SIZE)


def test_wrong_board_shape_is_a_clear_error(closeups):
    with pytest.raises(CalibrationError, match="9 x 6"):
        calibrate_intrinsics(closeups[0], Board(9, 6, 25.0), IMAGE_SIZE)


def test_factory_guess_converges_to_truth(closeups):
    views = closeups[0]
    K0 = K_TRUE.copy()
    K0[:2, :2] *= 1.04  # factory values 4 % off
    K0[:2, 2] += [12.0, -8.0]
    res = calibrate_intrinsics(views, BOARD, IMAGE_SIZE, K0=K0, dist0=np.zeros(5))
    free = calibrate_intrinsics(views, BOARD, IMAGE_SIZE)
    assert focal_error_pct(res.K) < 0.5
    np.testing.assert_allclose(res.K, free.K, atol=0.05)


def test_fixed_factory_intrinsics_are_kept(closeups):
    views, R_true, t_true = closeups
    res = calibrate_intrinsics(views, BOARD, IMAGE_SIZE, K0=K_TRUE, dist0=DIST, fix_intrinsics=True)
    np.testing.assert_array_equal(res.K, K_TRUE)
    np.testing.assert_array_equal(res.dist, DIST)
    assert np.median(rotation_angle_deg(res.board_R, R_true)) < 0.3
    assert 0.9 * np.sqrt(2) * NOISE < res.rms_px < 1.05 * np.sqrt(2) * NOISE
    with pytest.raises(CalibrationError, match="K0"):
        calibrate_intrinsics(views, BOARD, IMAGE_SIZE, fix_intrinsics=True)


def test_k3_only_with_many_wide_views():
    rng = np.random.default_rng(11)
    few, _, _ = closeup_views(BOARD, K_TRUE, DIST, 12, NOISE, rng)
    assert calibrate_intrinsics(few, BOARD, IMAGE_SIZE).dist[4] == 0.0
    central, _, _ = closeup_views(BOARD, K_TRUE, DIST, 120, NOISE, rng, depth_mm=(600.0, 900.0), tilt_deg=20.0)
    central = central[(np.abs(central - [640, 360]) < [300, 200]).all(axis=(1, 2))][:20]
    assert len(central) >= 15  # enough views, but none near the border
    assert calibrate_intrinsics(central, BOARD, IMAGE_SIZE).dist[4] == 0.0
    wide, _, _ = closeup_views(BOARD, K_TRUE, DIST, 30, NOISE, rng)
    res = calibrate_intrinsics(wide, BOARD, IMAGE_SIZE)
    assert res.dist[4] != 0.0 and focal_error_pct(res.K) < 0.5


def test_board_poses_without_enough_corners_are_nan(closeups):
    views = closeups[0][:3].copy()
    views[1, 4:] = np.nan
    R, t, rms = estimate_board_poses(views, BOARD, K_TRUE, DIST)
    assert np.isnan(R[1]).all() and np.isnan(t[1]).all() and np.isnan(rms[1])
    assert np.isfinite(rms[[0, 2]]).all()


def test_comparison_table_against_factory_values(closeups):
    res = calibrate_intrinsics(closeups[0], BOARD, IMAGE_SIZE)
    K_ref = K_TRUE.copy()
    K_ref[0, 0] = 650.0
    table = compare_intrinsics(res, K_ref, np.zeros(5))
    assert table["fx"]["reference"] == 650.0
    assert table["fx"]["diff_px"] == pytest.approx(res.K[0, 0] - 650.0)
    assert table["fx"]["diff_pct"] == pytest.approx(100 * (res.K[0, 0] - 650.0) / 650.0)
    assert abs(table["cy"]["diff_px"]) < 4.0
    assert table["dist"]["estimated"] == pytest.approx(list(res.dist))


@pytest.mark.parametrize(
    "side, rms_ref, fx_ref",
    [("left", 0.408, 536.07), ("right", 0.458, 542.34)],
)
def test_opencv_stereo_samples(side, rms_ref, fx_ref):
    left, right, reference = opencv_stereo_views()
    views = left if side == "left" else right
    res = calibrate_intrinsics(views, Board(9, 6, 1.0), tuple(reference["image_size_wh"]))
    assert res.rms_px <= rms_ref * 1.02
    assert abs(res.K[0, 0] / fx_ref - 1) < 0.005
    # view 02 (about 6x the median error on both sides) is the outlier; the rest stay
    assert not res.used[1] and res.n_used >= 11
    # over all 13 views, rejected included, the RMS is still no worse than OpenCV's by 2 %
    assert np.sqrt(np.mean(res.per_view_rms_px**2)) <= rms_ref * 1.02
