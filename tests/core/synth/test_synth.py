"""The synthetic cell: a seed-like rig, a board trajectory with partial visibility, exact truth."""

import numpy as np
import pytest

from cellkit.core.geometry import project_points, rotation_angle_deg
from cellkit.core.synth.cell import (
    JITTER_MS,
    board_to_camera,
    default_rig,
    synthesize_cell,
    true_observations,
    truth_in_reference_frame,
    view_truth,
)


@pytest.fixture(scope="module")
def cell():
    return synthesize_cell(seed=0, n_sets=60, n_closeups=6, n_cameras=6)


def _visibility(cell) -> np.ndarray:
    return np.array([
        [view_truth(cam, cell.board, *board_to_camera(cell, s, c)).visible for s in range(len(cell.sets))]
        for c, cam in enumerate(cell.cameras)
    ])


def test_rig_looks_like_the_seed_cell():
    rig = default_rig()
    assert [c.name for c in rig] == [f"cam{i}" for i in range(1, 7)]
    for cam in rig:
        assert cam.image_size == (1280, 720)
        assert 637 <= cam.K[1, 1] <= cam.K[0, 0] <= 646
        assert 637 <= cam.K[0, 2] <= 657 and 357 <= cam.K[1, 2] <= 364
        assert abs(cam.dist[0]) <= 0.06 and np.abs(cam.dist[1:]).max() <= 0.06
        np.testing.assert_allclose(cam.R @ cam.R.T, np.eye(3), atol=1e-12)
        # The middle of the table's work volume is in view, in front of the camera.
        centre = cam.project(np.array([[0.0, 0.0, 300.0]]))[0]
        assert 320 < centre[0] < 960 and 180 < centre[1] < 540
    heights = np.sort([c.center[2] for c in rig])
    assert heights[2] + 800 < heights[3]  # two mounting heights, ~1 m apart
    distances = [np.linalg.norm(c.center[:2]) for c in rig]
    assert min(distances) > 1500 and max(distances) < 2500


def test_cell_is_deterministic_and_seed_dependent(cell):
    again = synthesize_cell(seed=0, n_sets=60, n_closeups=6, n_cameras=6)
    for a, b in zip(cell.sets, again.sets):
        np.testing.assert_array_equal(a.R, b.R)
        np.testing.assert_array_equal(a.t, b.t)
        assert a.capture_ms == b.capture_ms
    for a, b in zip(cell.cameras, again.cameras):
        np.testing.assert_array_equal(a.K, b.K)
        np.testing.assert_array_equal(a.t, b.t)
    other = synthesize_cell(seed=1, n_sets=5, n_closeups=1, n_cameras=6)
    assert not np.allclose(other.cameras[0].t, cell.cameras[0].t)
    shorter = synthesize_cell(seed=0, n_sets=10, n_closeups=6, n_cameras=6)
    np.testing.assert_array_equal(shorter.sets[9].t, cell.sets[9].t)  # a shorter run is a prefix


def test_visible_views_have_every_corner_inside_the_image(cell):
    for s in range(len(cell.sets)):
        for c, cam in enumerate(cell.cameras):
            R, t = board_to_camera(cell, s, c)
            truth = view_truth(cam, cell.board, R, t)
            np.testing.assert_allclose(truth.corners, project_points(cell.board.object_points(), cam.K, cam.dist, R, t))
            if truth.visible:
                w, h = cam.image_size
                assert truth.facing and truth.view_angle_deg <= 60 and truth.square_px >= 4
                assert (truth.corners >= 2).all() and (truth.corners[:, 0] <= w - 3).all() and (truth.corners[:, 1] <= h - 3).all()


def test_each_set_is_seen_by_some_cameras_and_not_others(cell):
    visible = _visibility(cell)
    per_camera = visible.mean(axis=1)
    assert (per_camera > 0.1).all() and (per_camera < 0.7).all()
    assert (visible.sum(axis=0) < len(cell.cameras)).all()
    assert (visible.sum(axis=0) >= 2).mean() > 0.5  # most sets link at least two cameras
    # Back views and small far boards both occur.
    facing = np.array([[view_truth(cam, cell.board, *board_to_camera(cell, s, c)).facing for s in range(60)] for c, cam in enumerate(cell.cameras)])
    assert (~facing).mean() > 0.2
    squares = [view_truth(cam, cell.board, *board_to_camera(cell, s, c)).square_px for c, cam in enumerate(cell.cameras) for s in range(60) if visible[c, s]]
    assert min(squares) < 6 and max(squares) > 12


def test_capture_times_jitter_around_the_set_time(cell):
    offsets = np.array([[(m - s.time_ms) if m is not None else np.nan for m in s.capture_ms] for s in cell.sets])
    captured = np.isfinite(offsets)
    assert np.abs(offsets[captured]).max() <= JITTER_MS
    assert offsets[captured].std() > JITTER_MS / 3
    assert 0.9 < captured.mean() < 1.0  # a camera now and then misses a set
    assert np.all(np.diff([s.time_ms for s in cell.sets]) == 500)


def test_closeups_are_whole_boards_reaching_the_image_corners(cell):
    for cam, views in zip(cell.cameras, cell.closeups):
        assert len(views) == 6
        corners = []
        for view in views:
            truth = view_truth(cam, cell.board, view.R, view.t)
            assert truth.visible and truth.view_angle_deg <= 55 and truth.square_px > 8
            corners.append(truth.corners)
        corners = np.concatenate(corners)
        w, h = cam.image_size
        for x, y in [(0, 0), (w, 0), (0, h), (w, h)]:
            assert np.hypot(corners[:, 0] - x, corners[:, 1] - y).min() < 350


def test_true_observations_hold_the_visible_captured_views(cell):
    obs = true_observations(cell)
    visible = _visibility(cell)
    captured = np.array([[m is not None for m in s.capture_ms] for s in cell.sets]).T
    np.testing.assert_array_equal(obs.seen, visible & captured)
    assert obs.corners.shape == (6, 60, 28, 2)
    assert obs.closeups["cam3"].shape == (6, 28, 2) and np.isfinite(obs.closeups["cam3"]).all()


def test_truth_in_reference_frame_keeps_relative_poses():
    rig = default_rig()
    ref = truth_in_reference_frame(rig, 2)
    np.testing.assert_allclose(ref[2].R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(ref[2].t, 0.0, atol=1e-9)
    point = np.array([[120.0, -80.0, 400.0]])
    in_ref = point @ rig[2].R.T + rig[2].t  # the same point in camera 3's frame
    for original, moved in zip(rig, ref):
        np.testing.assert_allclose(moved.project(in_ref), original.project(point), atol=1e-9)
        assert rotation_angle_deg(moved.R @ ref[0].R.T, original.R @ rig[0].R.T) < 1e-6
