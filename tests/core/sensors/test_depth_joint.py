"""The depth camera in the joint bundle adjustment (`BundleProblem(sensors=...)`) on synthetic truth without
rendering: corners projected with noise, board-plane and border points drawn in the depth camera with the
D455-like noise, a depth scale, and contour points that sit a known fraction of a pixel inside the edge."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cellkit.core.calib.board import Board
from cellkit.core.calib.adjustment.bundle import bundle_adjust
from cellkit.core.calib.adjustment.problem import BundleOptions, BundleProblem
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.errors import CalibrationError
from cellkit.core.geometry import compose, project_points, rotation_angle_deg, rotvec_to_matrix
from cellkit.core.sensors.depth_joint import depth_point_sensor
from cellkit.core.sensors.depth_label import DepthLabel, DepthNoise, border_rectangle

BOARD = Board(7, 4, 60.0)
MARGIN = 30.0
NOISE = DepthNoise(1.0)
K = np.array([[640.0, 0, 639.5], [0, 640.0, 359.5], [0, 0, 1]])
K_DEPTH = np.array([[425.0, 0, 423.5], [0, 425.0, 239.5], [0, 0, 1]])
TRUE_R = rotvec_to_matrix(np.radians([0.2, -0.3, 0.1]))
TRUE_T = np.array([-59.0, 0.4, -0.3])
TRUE_SCALE = 1.006
EDGE_INSIDE = 0.6  # contour points lie this many footprints inside the edge (the model assumes 0.5)


def _board_poses(rng, n_views: int):
    """Board -> colour camera poses 0.9-1.8 m ahead, tilted 15-40 deg."""
    x0, y0, x1, y1 = border_rectangle(BOARD, MARGIN)
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    poses = []
    for _ in range(n_views):
        axis = np.append(rng.normal(size=2), 0.0)
        R_b = rotvec_to_matrix(axis / np.linalg.norm(axis) * np.radians(rng.uniform(15, 40)))
        distance = rng.uniform(900, 1800)
        poses.append((R_b, np.array([rng.uniform(-0.2, 0.2) * distance, rng.uniform(-0.1, 0.1) * distance, distance])
                      - R_b @ centre))
    return poses


def _label(R_b, t_b, rng) -> DepthLabel:
    """What the depth camera measures of the board at board -> colour pose (R_b, t_b): 400 plane points and 240
    contour points EDGE_INSIDE footprints inside the edge, with the depth noise along the ray and the scale."""
    x0, y0, x1, y1 = border_rectangle(BOARD, MARGIN)
    R_d, t_d = compose(TRUE_R, TRUE_T, R_b, t_b)  # board -> depth camera

    def measured(board_xy):
        points = np.column_stack([board_xy, np.zeros(len(board_xy))]) @ R_d.T + t_d
        z = points[:, 2] + rng.normal(size=len(points)) * NOISE.sigma_mm(points[:, 2])
        return TRUE_SCALE * points * (z / points[:, 2])[:, None]

    plane = measured(np.column_stack([rng.uniform(x0, x1, 400), rng.uniform(y0, y1, 400)]))
    along = rng.uniform(0, 1, 240)
    side = np.repeat(np.arange(4), 60)  # x = x0, x = x1, y = y0, y = y1
    xy = np.column_stack([np.select([side == 0, side == 1], [x0, x1], x0 + (x1 - x0) * along),
                          np.select([side == 2, side == 3], [y0, y1], y0 + (y1 - y0) * along)])
    inward = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], float)[side]
    ray = np.column_stack([xy, np.zeros(len(xy))]) @ R_d.T + t_d
    cosine = np.abs(ray @ R_d[:, 2]) / np.linalg.norm(ray, axis=1)
    footprint = ray[:, 2] / K_DEPTH[0, 0] / np.maximum(cosine, 0.2)
    return DepthLabel(plane, measured(xy + inward * (EDGE_INSIDE * footprint)[:, None]), np.zeros(4), 400)


def _scene(seed: int = 0, n_views: int = 8):
    rng = np.random.default_rng(seed)
    depth = CameraModel("rgbd", (848, 480), K_DEPTH, np.zeros(5), TRUE_R, TRUE_T)
    views = []
    for R_b, t_b in _board_poses(rng, n_views):
        corners = project_points(BOARD.object_points(), K, np.zeros(5), R_b, t_b) + rng.normal(size=(BOARD.n_corners, 2)) * 0.1
        views.append((R_b, t_b, corners, _label(R_b, t_b, rng)))
    return depth, views


def _nominal(depth: CameraModel) -> CameraModel:
    """The device's extrinsics: 0.5 deg and 3 mm off."""
    return dataclasses.replace(depth, R=rotvec_to_matrix(np.radians([0.5, 0, 0])) @ TRUE_R, t=TRUE_T + [3.0, 0, 0])


@pytest.fixture(scope="module")
def fits():
    depth, views = _scene()
    board_R, board_t = np.array([v[0] for v in views]), np.array([v[1] for v in views])
    corners = np.array([v[2] for v in views])[None]
    labels = [v[3] for v in views]
    nominal = _nominal(depth)
    out = {}
    for name, kw in (("joint", {}), ("second_stage", {"sensor_pass": "second_stage"})):
        sensor = depth_point_sensor(0, labels, range(len(labels)), board_R, board_t, BOARD, MARGIN, nominal, 1.0, NOISE)
        problem = BundleProblem(corners, BOARD, K[None], np.zeros((1, 5)), np.eye(3)[None], np.zeros((1, 3)), board_R,
                                board_t, held=True, sensors=[sensor])
        result = bundle_adjust(problem, BundleOptions(**kw))
        out[name] = result
    out["plain"] = bundle_adjust(BundleProblem(corners, BOARD, K[None], np.zeros((1, 5)), np.eye(3)[None],
                                               np.zeros((1, 3)), board_R, board_t, held=True))
    return out


def test_joint_fit_recovers_the_depth_camera_within_its_std(fits):
    fit = fits["joint"].sensors[0]
    # measured on 5 scenes: 0.005-0.011 deg, 0.11-0.29 mm, |scale error| <= 3.5e-4, edge offset 0.08-0.11, with
    # std 0.005-0.008 deg, 0.1-0.2 mm, 2e-4 per parameter
    assert rotation_angle_deg(fit.R, TRUE_R) < 0.03
    assert np.linalg.norm(fit.t - TRUE_T) < 0.6
    assert abs(fit.scale - TRUE_SCALE) < 6e-4
    assert fit.edge_offset == pytest.approx(EDGE_INSIDE - 0.5, abs=0.03)
    # the measured noise: plane points about as the model says (it adds a quantisation these points lack),
    # border points well within their footprint (their in-plane error is the depth noise's)
    assert 0.8 < fit.noise[0] < 1.05
    assert 0.1 < fit.noise[1] < 0.3
    assert np.isfinite(fit.std[:8]).all() and (fit.std[:6] > 0).all()


def test_second_stage_holds_the_noisy_colour_poses_and_is_worse(fits):
    # 0.1 px corners: the board poses the second stage holds are off by more than the depth points' noise, and
    # its errors (5 scenes: 0.014-0.068 deg, 0.9-2.1 mm, scale 0.07-0.14 %) are many times its own std (0.004 deg,
    # 0.08 mm)
    joint, second = fits["joint"].sensors[0], fits["second_stage"].sensors[0]
    assert rotation_angle_deg(second.R, TRUE_R) < 0.1
    assert np.linalg.norm(second.t - TRUE_T) < 2.5
    assert rotation_angle_deg(joint.R, TRUE_R) < rotation_angle_deg(second.R, TRUE_R)
    assert np.linalg.norm(joint.t - TRUE_T) < np.linalg.norm(second.t - TRUE_T)


def test_joint_pass_moves_the_board_poses_second_stage_does_not(fits):
    plain, joint, second = fits["plain"], fits["joint"], fits["second_stage"]
    np.testing.assert_array_equal(second.board_t, plain.board_t)  # the colour solution is untouched
    assert np.abs(joint.board_t - plain.board_t).max() > 1e-3


def test_a_sensor_on_an_unknown_camera_is_refused(fits):
    depth, views = _scene(n_views=3)
    sensor = depth_point_sensor(2, [v[3] for v in views], range(3), np.array([v[0] for v in views]),
                                np.array([v[1] for v in views]), BOARD, MARGIN, depth)
    with pytest.raises(CalibrationError, match="camera index 2"):
        bundle_adjust(BundleProblem(np.array([v[2] for v in views])[None], BOARD, K[None], np.zeros((1, 5)),
                                    np.eye(3)[None], np.zeros((1, 3)), np.array([v[0] for v in views]),
                                    np.array([v[1] for v in views]), held=True, sensors=[sensor]))


def test_rig_pipeline_refines_the_depth_camera_with_every_cameras_corners():
    # two colour cameras 300 mm apart, the depth camera on the second; intrinsics calibrated from the sets alone
    from cellkit.core.calib.observations import Observations
    from cellkit.core.calib.pipeline import calibrate_rig

    rng = np.random.default_rng(5)
    R_1, t_1 = rotvec_to_matrix(np.radians([0.0, -8.0, 0.0])), np.array([-300.0, 0.0, 20.0])  # world -> camera 2
    poses = _board_poses(rng, 12)
    corners = np.stack([[project_points(BOARD.object_points(), K, np.zeros(5), *compose(R, t, R_b, t_b))
                         + rng.normal(size=(BOARD.n_corners, 2)) * 0.1 for R_b, t_b in poses]
                        for R, t in ((np.eye(3), np.zeros(3)), (R_1, t_1))])
    labels = [_label(*compose(R_1, t_1, R_b, t_b), rng) for R_b, t_b in poses]
    obs = Observations(("c1", "c2"), ((1280, 720),) * 2, corners, np.arange(len(poses)) * 100.0)
    seen = []

    def depth_on_c2(cameras, board_R, board_t):
        seen.append(cameras[1].name)
        R_b, t_b = cameras[1].R @ board_R, np.einsum("ij,sj->si", cameras[1].R, board_t) + cameras[1].t
        return [depth_point_sensor(1, labels, range(len(labels)), R_b, t_b, BOARD, MARGIN,
                                   _nominal(CameraModel("c2", (848, 480), K_DEPTH, np.zeros(5), TRUE_R, TRUE_T)))]

    plain = calibrate_rig(obs, BOARD, point_sensors=lambda *a: [])  # no sensors given: the colour calibration
    run = calibrate_rig(obs, BOARD, point_sensors=depth_on_c2)
    assert seen == ["c2"] and plain.sensors == ()
    (fit,) = run.sensors
    # measured 0.04 deg, 0.7 mm, 1.5e-4 (std 0.07-0.16 deg: camera 2's intrinsics and pose are free too)
    assert rotation_angle_deg(fit.R, TRUE_R) < 0.15 and np.linalg.norm(fit.t - TRUE_T) < 1.5
    assert abs(fit.scale - TRUE_SCALE) < 1e-3
    # the colour rig stays as good (measured: camera 2 off by 0.08 deg, 0.6 mm; without depth 0.18 deg, 0.3 mm)
    assert rotation_angle_deg(run.calibration.cameras[1].R, R_1) < 0.15
    assert np.linalg.norm(run.calibration.cameras[1].t - t_1) < 1.5
