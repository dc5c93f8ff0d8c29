"""Board labelling in depth and the depth-to-colour fit against the synthetic truth (160 x 120 depth, 6 views)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cellkit.core.sensors.depth_fit import depth_errors, fit_depth_extrinsics
from cellkit.core.sensors.depth_label import DepthLabelError, border_rectangle, label_board
from cellkit.core.errors import CalibrationError
from cellkit.core.geometry import compose, rotation_angle_deg
from cellkit.core.synth.depth import render_depth, synthesize_rgbd

N_VIEWS = 6


@pytest.fixture(scope="module", params=[0, 1])
def labelled(request):
    """Each view labelled from the nominal extrinsics, as `cellkit depth` does; true colour board poses."""
    scene = synthesize_rgbd(request.param, N_VIEWS, depth_size=(160, 120), colour_size=(320, 180))
    images = [render_depth(scene, v) for v in range(N_VIEWS)]
    labels = [label_board(image, scene.nominal, scene.board, scene.margin_mm,
                          *compose(scene.nominal.R, scene.nominal.t, scene.board_R[v], scene.board_t[v]),
                          scene.errors.noise) for v, image in enumerate(images)]
    return scene, images, labels


def _true_board_frame(scene, view, points):
    """Measured depth points -> board frame through the true extrinsics and scale."""
    R_bd, t_bd = compose(scene.depth.R, scene.depth.t, scene.board_R[view], scene.board_t[view])
    return (points / scene.errors.scale - t_bd) @ R_bd


def test_labels_hold_the_board_plane_and_its_border(labelled):
    scene, _, labels = labelled
    x0, y0, x1, y1 = border_rectangle(scene.board, scene.margin_mm)
    for v, label in enumerate(labels):
        plane = _true_board_frame(scene, v, label.plane_points)
        z = label.plane_points[:, 2]
        # every plane point is on the board (within 5 sigma of the depth noise) and inside its edge
        assert np.all(np.abs(plane[:, 2]) < 5 * scene.errors.noise.sigma_mm(z) + 2.0)
        out = np.maximum.reduce([x0 - plane[:, 0], plane[:, 0] - x1, y0 - plane[:, 1], plane[:, 1] - y1])
        assert out.max() < 3.0  # depth noise along an oblique ray moves a point a little across the edge
        # the limit points: a contour pixel's centre lies 0-1 footprint inside the physical edge (more where
        # the board is tilted, or a hole at the edge pushes the contour in); measured p50 0.3-0.8, p90 <= 2
        limit = _true_board_frame(scene, v, label.limit_points)
        edge = np.minimum(np.minimum(limit[:, 0] - x0, x1 - limit[:, 0]), np.minimum(limit[:, 1] - y0, y1 - limit[:, 1]))
        in_footprints = edge / (label.limit_points[:, 2] / scene.depth.K[0, 0])
        assert len(limit) > 30
        assert 0.25 < np.median(in_footprints) < 1.0
        assert np.percentile(np.abs(in_footprints), 90) < 2.5 and in_footprints.min() > -0.2


def test_fit_recovers_the_depth_pose_and_scale(labelled):
    scene, _, labels = labelled
    R, t, scale, std = fit_depth_extrinsics(labels, scene.board_R, scene.board_t, scene.board, scene.margin_mm,
                                            scene.nominal, scene.errors.noise)
    start = rotation_angle_deg(scene.nominal.R, scene.depth.R), np.linalg.norm(scene.nominal.t - scene.depth.t)
    assert start == pytest.approx((0.6, 4.0))
    # measured on seeds 0-4: at most 0.10 deg, 1.8 mm, 3.3e-4 of scale (the scale error is 0.3-0.8 %)
    assert rotation_angle_deg(R, scene.depth.R) < 0.2
    assert np.linalg.norm(t - scene.depth.t) < 2.5
    assert abs(scale - scene.errors.scale) < 1e-3 < abs(scene.errors.scale - 1)
    assert np.all(np.isfinite(std)) and np.all(std > 0)


def test_errors_fall_from_nominal_to_fitted_and_the_truth_scores_like_the_fit(labelled):
    scene, _, labels = labelled
    args = (labels, scene.board_R, scene.board_t, scene.board, scene.margin_mm, scene.colour)
    before = depth_errors(*args, scene.nominal.R, scene.nominal.t)
    R, t, scale, _ = fit_depth_extrinsics(labels, scene.board_R, scene.board_t, scene.board, scene.margin_mm,
                                          scene.nominal, scene.errors.noise)
    after = depth_errors(*args, R, t, scale)
    truth = depth_errors(*args, scene.depth.R, scene.depth.t, scene.errors.scale)
    assert after.orthogonal_mm < 0.6 * before.orthogonal_mm
    assert after.depth_to_colour_px < before.depth_to_colour_px
    assert after.orthogonal_mm == pytest.approx(truth.orthogonal_mm, rel=0.15)
    assert after.depth_to_colour_px == pytest.approx(truth.depth_to_colour_px, rel=0.15)
    assert before.n_plane_points == sum(len(lab.plane_points) for lab in labels)
    # per view: the same RMS over each view's own points; under the truth each view's plane error is its
    # depth noise (the model's sigma at each point's depth, along the ray, seen along the board's normal)
    n = np.array([len(lab.plane_points) for lab in labels])
    assert len(after.view_orthogonal_mm) == len(after.view_longitudinal_mm) == N_VIEWS
    assert np.sqrt(np.sum(n * np.square(after.view_orthogonal_mm)) / n.sum()) == pytest.approx(after.orthogonal_mm)
    noise = []
    for v, lab in enumerate(labels):
        p = lab.plane_points
        along_normal = np.abs(p @ (scene.depth.R @ scene.board_R[v][:, 2])) / p[:, 2]
        noise.append(np.sqrt(np.mean((scene.errors.noise.sigma_mm(p[:, 2]) * along_normal) ** 2)))
    np.testing.assert_allclose(truth.view_orthogonal_mm, noise, rtol=0.15)  # measured 0.95-1.08 x, seeds 0-3
    assert np.all(np.array(after.view_orthogonal_mm) < np.array(before.view_orthogonal_mm))


def test_plane_only_fit_without_scale(labelled):
    scene, _, labels = labelled
    R, t, scale, std = fit_depth_extrinsics(labels, scene.board_R, scene.board_t, scene.board, scene.margin_mm,
                                            scene.nominal, fit_scale=False, longitudinal=False)
    assert scale == 1.0 and np.isnan(std[6])
    assert rotation_angle_deg(R, scene.depth.R) < rotation_angle_deg(scene.nominal.R, scene.depth.R)


def test_board_not_in_the_depth_image_is_named(labelled):
    scene, images, _ = labelled
    pose = compose(scene.nominal.R, scene.nominal.t, scene.board_R[0], scene.board_t[0])
    with pytest.raises(DepthLabelError, match="only 0 pixels with depth"):
        label_board(np.zeros_like(images[0]), scene.nominal, scene.board, scene.margin_mm, *pose)
    behind = (pose[0], pose[1] * np.array([1, 1, -1]))
    with pytest.raises(DepthLabelError, match="outside the depth image"):
        label_board(images[0], scene.nominal, scene.board, scene.margin_mm, *behind)
    # only the wall where the board should be: it lies on a plane, but far larger than the board
    empty = render_depth(dataclasses.replace(scene, board_t=scene.board_t + np.array([0, 0, 1e5])), 0)
    with pytest.raises(DepthLabelError, match="not the board"):
        label_board(empty, scene.nominal, scene.board, scene.margin_mm, *pose)
    with pytest.raises(DepthLabelError, match="intrinsics are for 160 x 120"):
        label_board(images[0][:, :80], scene.nominal, scene.board, scene.margin_mm, *pose)


def test_too_few_views_is_refused(labelled):
    scene, _, labels = labelled
    with pytest.raises(CalibrationError, match="labelled in 2 depth images"):
        fit_depth_extrinsics(labels[:2], scene.board_R[:2], scene.board_t[:2], scene.board, scene.margin_mm, scene.nominal)
