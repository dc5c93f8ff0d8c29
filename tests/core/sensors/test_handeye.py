import numpy as np
import pytest

from cellkit.core.sensors.handeye import (match_robot_poses, opencv_hand_eye, pose_errors, quaternions_to_matrices,
                                        require_motions)
from cellkit.core.sensors.handeye_fit import calibrate_hand_eye
from cellkit.core.errors import CalibrationError, DegenerateMotionError, HandEyeError
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.core.synth.handeye import synthesize_hand_eye

MODES = ("eye-in-hand", "eye-to-hand")


def _fit(s, **kw):
    return calibrate_hand_eye(s.views, s.board, s.camera.K, s.camera.dist, s.robot_R, s.robot_t, s.mode, **kw)


@pytest.mark.parametrize("mode", MODES)
def test_every_opencv_method_and_the_fit_recover_exact_data(mode):
    s = synthesize_hand_eye(mode, 5, seed=3, robot_noise=(0.0, 0.0))
    for name, est in opencv_hand_eye(s.robot_R, s.robot_t, s.cam_R, s.cam_t, mode).items():
        rot, trans = pose_errors(*est, s.X_R, s.X_t)
        assert rot < 1e-4 and trans < 1e-3, name  # eye-to-hand: only right with the inverted robot poses
    result = _fit(s)
    assert pose_errors(result.R, result.t, s.X_R, s.X_t) < (1e-5, 1e-4)
    np.testing.assert_allclose(result.board_t, s.board_t, atol=1e-4)


@pytest.fixture(scope="module", params=MODES)
def noisy(request):
    s = synthesize_hand_eye(request.param, 10, seed=11, pixel_noise_px=0.3)
    return s, _fit(s)


def test_noisy_fit_is_close_to_truth_with_honest_uncertainty(noisy):
    s, r = noisy
    rot, trans = pose_errors(r.R, r.t, s.X_R, s.X_t)
    assert rot < 0.2 and trans < 5.0
    # the truth lies within 4 sigma of the estimate on every translation axis, and sigma is not absurdly large
    assert np.all(np.abs(r.t - s.X_t) < 4 * r.translation_std_mm)
    assert np.all(r.translation_std_mm < 5.0) and np.all(r.rotation_std_deg < 0.2)
    assert 0.25 < r.corner_sigma_px < 0.36  # measured from per-view PnP residuals: 0.3 px was added
    assert r.rms_px < 0.7
    # the mean distance of 2-D Gaussian residuals is sqrt(pi) / 2 = 0.886 x their RMS; the covariance gives the sigmas
    assert 0.8 < r.mean_px / r.rms_px < 0.95
    np.testing.assert_allclose(np.sqrt(np.diag(r.X_cov)), [*np.radians(r.rotation_std_deg), *r.translation_std_mm])


def test_modelling_robot_noise_beats_treating_poses_as_exact():
    # 1 mm of robot noise becomes pixels of reprojection error that a fit trusting the robot blames on X
    s = synthesize_hand_eye("eye-in-hand", 8, seed=6, pixel_noise_px=0.05)
    modelled = pose_errors(*(lambda r: (r.R, r.t))(_fit(s)), s.X_R, s.X_t)
    exact = pose_errors(*(lambda r: (r.R, r.t))(_fit(s, robot_sigma=(1e-5, 1e-2))), s.X_R, s.X_t)
    assert 2 * modelled[0] < exact[0] and 2 * modelled[1] < exact[1]


def test_a_failing_opencv_method_is_never_the_start():
    # small rotations: OpenCV's Tsai answers a rotation tens of degrees off (it only logs an error)
    s = synthesize_hand_eye("eye-in-hand", 6, seed=1, rotation_deg=(3.0, 8.0), robot_noise=(0.0, 0.0), pixel_noise_px=0.05)
    starts = opencv_hand_eye(s.robot_R, s.robot_t, s.cam_R, s.cam_t, s.mode)
    assert pose_errors(*starts["Tsai"], s.X_R, s.X_t)[0] > 20
    r = _fit(s)
    assert r.start_method != "Tsai"
    rot = pose_errors(r.R, r.t, s.X_R, s.X_t)[0]
    assert rot < 0.5 and rot < 4 * np.linalg.norm(r.rotation_std_deg)  # small motions: weakly determined, and said so


def test_too_few_poses_and_one_axis_rotations_are_refused():
    s = synthesize_hand_eye("eye-in-hand", 2, seed=0)
    with pytest.raises(HandEyeError, match="at least 3 robot poses"):
        _fit(s)
    turns = rotvec_to_matrix(np.array([[0, 0, a] for a in np.radians([0, 20, 45, 70])]))
    base = rotvec_to_matrix(np.array([0.3, -0.2, 0.1]))
    with pytest.raises(DegenerateMotionError, match="about one axis"):
        require_motions(base @ turns)        # only the last joint turns
    with pytest.raises(DegenerateMotionError, match="about one axis"):
        require_motions(turns @ base)        # only the base joint turns
    with pytest.raises(DegenerateMotionError, match="barely rotates"):
        require_motions(np.repeat(base[None], 4, axis=0))
    assert issubclass(DegenerateMotionError, CalibrationError)


def test_robot_poses_match_captures_by_time_or_not_at_all():
    index = match_robot_poses(np.array([1000.0, 2000.0, 3000.0]), np.array([1010.0, 2990.0, 5000.0]), 60.0)
    assert index.tolist() == [0, -1, 1]
    with pytest.raises(HandEyeError, match="no robot pose lies within 60 ms"):
        match_robot_poses(np.array([1000.0]), np.array([5000.0]), 60.0)


def test_non_unit_quaternions_are_refused():
    R = quaternions_to_matrices(np.array([[0.0, 0.0, np.sin(0.25), np.cos(0.25)]]))
    np.testing.assert_allclose(R[0], rotvec_to_matrix(np.array([0.0, 0.0, 0.5])), atol=1e-12)
    with pytest.raises(ValueError, match="row 1 has norm 2"):
        quaternions_to_matrices(np.array([[0, 0, 0, 1.0], [0, 0, 0, 2.0]]))


def test_free_intrinsics_are_refined_and_a_wild_corner_does_not_pull_the_fit():
    s = synthesize_hand_eye("eye-in-hand", 10, seed=8, pixel_noise_px=0.2)
    views = s.views.copy()
    views[3, 5] += [40.0, -25.0]                    # one corner detected on the wrong feature
    K_off = s.camera.K * np.array([[1.01, 1, 1.002], [1, 0.99, 0.998], [1, 1, 1]])
    r = calibrate_hand_eye(views, s.board, K_off, s.camera.dist, s.robot_R, s.robot_t, s.mode, free_intrinsics=True)
    # from 1 % off to within 0.5 % (10 views 450-700 mm away: focal length and distance trade off)
    assert abs(r.K[0, 0] / s.camera.K[0, 0] - 1) < 0.005 and abs(r.K[1, 1] / s.camera.K[1, 1] - 1) < 0.005
    assert 0.15 < r.corner_sigma_px < 0.3          # robust to the wild corner, measured under the fitted K
    rot, trans = pose_errors(r.R, r.t, s.X_R, s.X_t)
    assert rot < 0.5 and trans < 5.0


@pytest.mark.parametrize("model, dist", [("fisheye", [0.08, -0.03, 0.01, -0.002]),
                                         ("rational", [0.4, 0.1, 1e-3, -5e-4, 0.01, 0.5, 0.2, 0.02])])
def test_fisheye_and_rational_cameras_project_through_their_own_lens_model(model, dist):
    from cellkit.core.calib.calibration import CameraModel
    from cellkit.core.synth.rig import default_rig

    base = default_rig(2, 0)[0]
    camera = CameraModel("lens", base.image_size, base.K, np.array(dist), model=model)
    s = synthesize_hand_eye("eye-in-hand", 5, seed=3, robot_noise=(0.0, 0.0), camera=camera)
    r = _fit(s, model=model)
    assert pose_errors(r.R, r.t, s.X_R, s.X_t) < (1e-5, 1e-4) and r.rms_px < 1e-4 and r.model == model
    # read as a pinhole (radtan, no distortion), the same corners miss by 0.27 px (rational) or more: the lens model is used
    assert calibrate_hand_eye(s.views, s.board, s.camera.K, np.zeros(5), s.robot_R, s.robot_t, s.mode).rms_px > 0.1
    with pytest.raises(CalibrationError, match="hand-eye intrinsics: the radtan lens model has 5 coefficients"):
        calibrate_hand_eye(s.views, s.board, s.camera.K, s.camera.dist, s.robot_R, s.robot_t, s.mode)


def test_the_jacobian_matches_the_residuals_beyond_the_huber_corner_too():
    from cellkit.core.sensors.handeye_problem import LOSS_SCALE, HandEyeProblem

    s = synthesize_hand_eye("eye-to-hand", 4, seed=2, pixel_noise_px=0.3)
    views = s.views.copy()
    views[1, 7] += [6.0, -4.0]                                            # a wild corner: beyond the loss's corner
    problem = HandEyeProblem(views, s.board.object_points(), s.camera.K, s.camera.dist, "radtan", s.robot_R,
                             s.robot_t, s.mode, (s.X_R, s.X_t), (s.board_R, s.board_t), np.full(4, 0.3),
                             (0.001, 1.0), None, False)
    p = problem.x0(s.X_t, s.board_t) + np.random.default_rng(0).normal(size=12 + 24) * 1e-4
    J = problem.jacobian(p)
    whitened = problem.whitened(p)[:2 * 54 * 4].reshape(-1, 2)
    assert np.sum(np.hypot(*whitened.T) > LOSS_SCALE) >= 1
    for k in range(len(p)):
        h = 1e-6 * max(1.0, abs(p[k]))
        e = np.zeros_like(p)
        e[k] = h
        central = (problem.residuals(p + e) - problem.residuals(p - e)) / (2 * h)
        np.testing.assert_allclose(J[:, k], central, rtol=0, atol=2e-4 * np.abs(central).max() + 1e-9)


@pytest.mark.parametrize("mode", MODES)
def test_a_half_turn_board_is_ordered_by_the_robots_motion(mode):
    """An 8 x 6 board with its views in mixed orders (as detection's per-image rule gives them when the
    camera rolls) is the same fit as the board in its true order: the robot's motion settles each view."""
    from dataclasses import replace

    from cellkit.core.calib.board import Board

    s = synthesize_hand_eye(mode, 15, seed=5, pixel_noise_px=0.2, rotation_deg=(10.0, 60.0),
                            board=Board(8, 6, 30.0))
    flip = np.random.default_rng(0).random(len(s.views)) < 0.4
    ros = s.views.copy()
    ros[flip] = ros[flip][:, ::-1]
    assert 0 < flip.sum() < len(flip)
    truth_order, ros_order = _fit(s), _fit(replace(s, views=ros))
    # the same minimum, to the solver tolerance (deg, mm)
    assert pose_errors(ros_order.R, ros_order.t, truth_order.R, truth_order.t) < (1e-4, 1e-3)
    assert ros_order.n_views == truth_order.n_views == 15


@pytest.mark.parametrize("mode", MODES)
def test_robot_poses_in_metres_are_refused_naming_the_unit(mode):
    """ROS tf2 prints metres; the board is in mm. The fit once soaked the factor 1000 up in its robot-pose
    corrections and reported 0.029 px RMS for a result 652 mm off."""
    s = synthesize_hand_eye(mode, 12, seed=2, pixel_noise_px=0.2)
    with pytest.raises(HandEyeError, match=r"not in one unit \(robot poses in metres\? multiply them by 1000"):
        calibrate_hand_eye(s.views, s.board, s.camera.K, s.camera.dist, s.robot_R, s.robot_t / 1000.0, s.mode)
    _fit(s)  # the same session in mm passes the check


@pytest.mark.parametrize("mode", MODES)
def test_robot_noise_is_estimated_when_the_robot_is_noisier_than_given(mode):
    s = synthesize_hand_eye(mode, 30, seed=21, pixel_noise_px=0.02, robot_noise=(0.004, 4.0))
    fitted = _fit(s, robot_sigma=(0.001, 1.0))
    np.testing.assert_allclose(fitted.robot_sigma_fitted, (0.004, 4.0), rtol=0.25)
    assert fitted.robot_noisier_than_given and fitted.robot_sigma_given == (0.001, 1.0)
    fixed = _fit(s, robot_sigma=(0.001, 1.0), fit_robot_noise=False)
    assert fixed.robot_sigma_fitted == (0.001, 1.0) and not fixed.robot_noisier_than_given
    # the prior held at 1/4 of the truth claims a 1 sigma far too small; the fitted one is the honest one
    assert np.all(fitted.translation_std_mm > 1.8 * fixed.translation_std_mm)


def test_a_quieter_robot_than_given_is_weighted_as_quiet():
    s = synthesize_hand_eye("eye-in-hand", 30, seed=22, pixel_noise_px=0.02, robot_noise=(0.0002, 0.2))
    fitted = _fit(s, robot_sigma=(0.001, 1.0))
    np.testing.assert_allclose(fitted.robot_sigma_fitted, (0.0002, 0.2), rtol=0.35)
    assert not fitted.robot_noisier_than_given
