"""Pair graph against ground truth: stereo poses, spanning tree, chaining, disabled edges, bad graphs."""

import cv2
import numpy as np
import pytest
from rigs import (
    BOARD,
    board_poses_facing,
    closeup_views,
    opencv_stereo_views,
    project_view,
    ring_cameras,
    synthetic_rig,
)

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import PairResult
from cellkit.core.errors import CalibrationError, DisconnectedGraphError
from cellkit.core.geometry import rotation_angle_deg, rotvec_to_matrix
from cellkit.core.calib.intrinsics import IntrinsicsResult, calibrate_intrinsics
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.pairs import (
    PairGraph,
    PairPose,
    chain_poses,
    estimate_pair,
    initial_rig,
    shared_views,
    spanning_tree,
)

NOISE = 0.3


def exact(cam):
    return IntrinsicsResult(cam.K, cam.dist, 0.0, np.zeros(0), np.zeros(0, bool), None, None, cam.image_size)


@pytest.fixture(scope="module")
def ring():
    """Six cameras around a table; the printed side of the board faces one azimuth per set, so opposite
    cameras never see it together. Intrinsics come from 25 close-ups per camera."""
    rng = np.random.default_rng(0)
    cams = ring_cameras(6)
    board_R, board_t = board_poses_facing(BOARD, 150, rng)
    rig = synthetic_rig(BOARD, cams, board_R, board_t, NOISE, rng)
    intrinsics = [calibrate_intrinsics(closeup_views(BOARD, c.K, c.dist, 25, NOISE, rng)[0], BOARD, c.image_size)
                  for c in cams]
    return rig, intrinsics


def pose_errors(rig, init, reference):
    """Rotation (deg) and translation (mm) error of every camera against truth in the reference's frame."""
    ref = next(c for c in rig.cameras if c.name == reference)
    rot, trans = [], []
    for i, cam in enumerate(rig.cameras):
        R_true = cam.R @ ref.R.T
        t_true = cam.t - R_true @ ref.t
        rot.append(float(rotation_angle_deg(init.R[i], R_true)))
        trans.append(float(np.linalg.norm(init.t[i] - t_true)))
    return np.array(rot), np.array(trans)


def test_shared_views_counts():
    seen = np.array([[1, 1, 0, 1], [1, 0, 0, 1], [0, 0, 1, 1]], dtype=bool)
    expected = np.array([[3, 2, 1], [2, 2, 1], [1, 1, 2]])
    np.testing.assert_array_equal(shared_views(seen), expected)


@pytest.mark.parametrize("a, b", [(0, 1), (0, 5), (2, 3)])
def test_pair_pose_matches_truth_and_opencv(ring, a, b):
    rig, _ = ring
    cams, corners = rig.cameras, rig.observations.corners
    est = estimate_pair(corners[a], corners[b], BOARD, exact(cams[a]), exact(cams[b]), (cams[a].name, cams[b].name))
    R_true, t_true = rig.relative_pose(cams[a].name, cams[b].name)
    assert est.pair.n_shared >= 25 and est.n_used == est.pair.n_shared
    assert rotation_angle_deg(est.R, R_true) < 0.3
    assert np.linalg.norm(est.t - t_true) < 4.0  # mm, boards of 150 mm seen from about 1 m
    assert np.sqrt(2) * NOISE * 0.9 < est.pair.rms_px < np.sqrt(2) * NOISE * 1.05
    # the same problem as cv2.stereoCalibrate with fixed intrinsics, and the same answer on clean data
    R_cv, t_cv, rms_cv = opencv_stereo(corners[a], corners[b], cams[a], cams[b])
    assert rotation_angle_deg(est.R, R_cv) < 0.03
    assert np.linalg.norm(est.t - t_cv) < 0.5
    assert est.pair.rms_px == pytest.approx(rms_cv, rel=1e-3)


def test_pair_pose_survives_boards_that_moved_between_exposures(ring):
    rig, _ = ring
    cams, corners = rig.cameras, rig.observations.corners.copy()
    rng = np.random.default_rng(5)
    both = np.flatnonzero(np.isfinite(corners[0]).all(axis=(1, 2)) & np.isfinite(corners[1]).all(axis=(1, 2)))
    for s in both[:2]:  # camera 2 caught the board 30 mm and 4 degrees later than camera 1
        R = rotvec_to_matrix(np.radians([3.0, -2.0, 1.5])) @ rig.board_R[s]
        t = rig.board_t[s] + [25.0, -15.0, 10.0]
        corners[1, s] = project_view(BOARD, cams[1].K, cams[1].dist, cams[1].R @ R, cams[1].R @ t + cams[1].t, NOISE, rng)
    est = estimate_pair(corners[0], corners[1], BOARD, exact(cams[0]), exact(cams[1]))
    R_true, t_true = rig.relative_pose("cam1", "cam2")
    R_cv, t_cv, _ = opencv_stereo(corners[0], corners[1], cams[0], cams[1])
    assert est.n_used == est.pair.n_shared - 2
    assert rotation_angle_deg(est.R, R_true) < 0.3 and np.linalg.norm(est.t - t_true) < 4.0
    assert np.linalg.norm(est.t - t_true) < 0.6 * np.linalg.norm(t_cv - t_true)
    assert est.pair.rms_px < 1.05 * np.sqrt(2) * NOISE


def test_chaining_reaches_a_camera_the_reference_never_shares_a_set_with(ring):
    rig, intrinsics = ring
    corners_before = rig.observations.corners.copy()
    shared = shared_views(rig.observations.seen)
    assert shared[0, 3] == 0  # cam1 and cam4 face each other across the table
    init = initial_rig(rig.observations, BOARD, intrinsics, "cam1")
    np.testing.assert_array_equal(rig.observations.corners, corners_before)
    names = rig.observations.cameras
    expected = {(names[i], names[j]) for i in range(6) for j in range(i + 1, 6) if shared[i, j] >= 3}
    assert {(p.a, p.b) for p in init.pairs} == expected
    assert all(p.n_shared == shared[names.index(p.a), names.index(p.b)] for p in init.pairs)
    parents = dict((child, parent) for parent, child in init.tree)
    assert parents["cam4"] != "cam1" and len(init.tree) == 5  # reached through intermediate cameras
    np.testing.assert_allclose(init.R[0], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(init.t[0], 0.0, atol=1e-12)
    rot, trans = pose_errors(rig, init, "cam1")
    # intrinsics from 25 close-ups each (focal errors up to 0.2 %), chained over up to three edges
    assert rot.max() < 0.5 and trans.max() < 12.0
    # with exact intrinsics the chain alone costs a fraction of a degree and a few mm
    exact_init = initial_rig(rig.observations, BOARD, [exact(c) for c in rig.cameras], "cam1")
    rot, trans = pose_errors(rig, exact_init, "cam1")
    assert rot.max() < 0.3 and trans.max() < 5.0


def test_board_poses_per_set_in_the_world_frame(ring):
    rig, intrinsics = ring
    init = initial_rig(rig.observations, BOARD, intrinsics, "cam1")
    ref = rig.cameras[0]
    seen_any = rig.observations.seen.any(axis=0)
    assert np.isnan(init.board_t[~seen_any]).all() and np.isfinite(init.board_t[seen_any]).all()
    R_true = ref.R @ rig.board_R[seen_any]
    t_true = rig.board_t[seen_any] @ ref.R.T + ref.t
    # fitted to every camera that saw the set (the best single view alone: median 0.6 deg, max 7 deg)
    angle = rotation_angle_deg(init.board_R[seen_any], R_true)
    offset = np.linalg.norm(init.board_t[seen_any] - t_true, axis=1)
    assert np.median(angle) < 0.4 and angle.max() < 2.5
    assert np.median(offset) < 3.0 and offset.max() < 6.0


def test_disabled_edges_and_reference_change_the_tree(ring):
    rig, intrinsics = ring
    base = initial_rig(rig.observations, BOARD, intrinsics, "cam1")
    assert ("cam1", "cam2") in base.tree
    cut = initial_rig(rig.observations, BOARD, intrinsics, "cam1", disabled_pairs=frozenset({("cam2", "cam1")}))
    assert ("cam1", "cam2") not in cut.tree and ("cam2", "cam1") not in cut.tree
    assert ("cam1", "cam2") in cut.graph.disabled
    flags = {(p.a, p.b): p.enabled for p in cut.pairs}
    assert flags[("cam1", "cam2")] is False and flags[("cam1", "cam6")] is True
    rot, trans = pose_errors(rig, cut, "cam1")
    assert rot.max() < 0.5 and trans.max() < 12.0

    other = initial_rig(rig.observations, BOARD, intrinsics, "cam3")
    np.testing.assert_allclose(other.R[2], np.eye(3), atol=1e-12)
    assert all(parent != "cam1" or child != "cam2" for parent, child in other.tree)
    rot, trans = pose_errors(rig, other, "cam3")
    assert rot.max() < 0.5 and trans.max() < 12.0


def test_disabling_edges_into_two_halves_names_the_components(ring):
    rig, intrinsics = ring
    left, right = ["cam1", "cam2", "cam3"], ["cam4", "cam5", "cam6"]
    cut = frozenset((a, b) for a in left for b in right)
    with pytest.raises(DisconnectedGraphError) as info:
        initial_rig(rig.observations, BOARD, intrinsics, "cam1", disabled_pairs=cut)
    assert sorted(map(sorted, info.value.components)) == [left, right]
    assert "cam1, cam2, cam3" in str(info.value) and "cam4, cam5, cam6" in str(info.value)


def test_cameras_that_never_share_a_set_are_a_disconnected_graph(ring):
    rig, intrinsics = ring
    obs = rig.observations
    corners = obs.corners.copy()
    first_half = obs.seen[:3].any(axis=0)
    corners[3:, first_half] = np.nan
    split = Observations(obs.cameras, obs.image_sizes, corners, obs.set_times_ms)
    with pytest.raises(DisconnectedGraphError) as info:
        initial_rig(split, BOARD, intrinsics, "cam2")
    assert sorted(map(sorted, info.value.components)) == [["cam1", "cam2", "cam3"], ["cam4", "cam5", "cam6"]]


def test_blind_camera_and_unknown_names_are_clear_errors(ring):
    rig, intrinsics = ring
    obs = rig.observations
    corners = obs.corners.copy()
    corners[4] = np.nan
    blind = Observations(obs.cameras, obs.image_sizes, corners, obs.set_times_ms)
    with pytest.raises(CalibrationError, match="'cam5' never saw the board"):
        initial_rig(blind, BOARD, intrinsics, "cam1")
    with pytest.raises(CalibrationError, match="reference camera 'cam9'"):
        initial_rig(obs, BOARD, intrinsics, "cam9")
    with pytest.raises(CalibrationError, match="unknown camera 'camX'"):
        initial_rig(obs, BOARD, intrinsics, "cam1", disabled_pairs=frozenset({("cam1", "camX")}))


def test_pair_without_enough_shared_sets_is_an_error(ring):
    rig, _ = ring
    cams, corners = rig.cameras, rig.observations.corners
    with pytest.raises(CalibrationError, match="cam1 and cam4 share only 0 usable sets"):
        estimate_pair(corners[0], corners[3], BOARD, exact(cams[0]), exact(cams[3]), ("cam1", "cam4"))


def fake_edge(a, b, n, rms=0.4):
    return PairPose(PairResult(a, b, n, rms), np.eye(3), np.zeros(3), n)


def test_tree_prefers_well_covered_chains_over_a_thin_direct_edge():
    cams = ("r", "x", "y", "z")
    edges = (fake_edge("r", "x", 3), fake_edge("r", "y", 60), fake_edge("x", "y", 50), fake_edge("y", "z", 40))
    graph = PairGraph(cams, np.zeros((4, 4), int), edges)
    tree = spanning_tree(graph, "r")
    assert tree[0] == ("r", "y") and set(tree) == {("r", "y"), ("y", "x"), ("y", "z")}
    # without the good chain the thin edge is used
    assert ("r", "x") in spanning_tree(graph, "r", disabled={("y", "x")})
    with pytest.raises(DisconnectedGraphError) as info:
        spanning_tree(graph, "r", disabled={("r", "x"), ("r", "y")})
    assert info.value.components == [["x", "y", "z"], ["r"]]


def test_tree_breaks_equal_coverage_by_pair_rms():
    cams = ("r", "x", "y", "z")
    edges = (fake_edge("r", "x", 60), fake_edge("r", "y", 60), fake_edge("x", "z", 40, rms=0.9),
             fake_edge("y", "z", 40, rms=0.4))
    tree = spanning_tree(PairGraph(cams, np.zeros((4, 4), int), edges), "r")
    assert ("y", "z") in tree and ("x", "z") not in tree


def test_chain_composes_and_inverts_edges():
    rng = np.random.default_rng(2)
    R = rotvec_to_matrix(rng.normal(0, 0.5, (3, 3)))
    t = rng.normal(0, 500, (3, 3))  # world -> camera of cameras a (= world), b, c
    R[0], t[0] = np.eye(3), 0.0
    R_ab, t_ab = R[1], t[1]
    R_cb = R[1] @ R[2].T
    t_cb = t[1] - R_cb @ t[2]  # stored as (c, b): x_b = R_cb x_c + t_cb
    R_out, t_out = chain_poses([("a", "b"), ("b", "c")], {("a", "b"): (R_ab, t_ab), ("c", "b"): (R_cb, t_cb)},
                               "a", cameras=["c", "a", "b", "d"])
    np.testing.assert_allclose(R_out[:3], R[[2, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(t_out[:3], t[[2, 0, 1]], atol=1e-9)
    assert np.isnan(R_out[3]).all() and np.isnan(t_out[3]).all()


def test_opencv_stereo_baseline():
    left, right, reference = opencv_stereo_views()
    board = Board(9, 6, 1.0)
    size = tuple(reference["image_size_wh"])
    intrinsics = [calibrate_intrinsics(v, board, size) for v in (left, right)]
    obs = Observations(("left", "right"), (size, size), np.stack([left, right]), np.arange(len(left)) * 1000.0)
    init = initial_rig(obs, board, intrinsics, "left")
    ref = reference["stereoCalibrate_fix_intrinsic"]
    baseline = np.linalg.norm(init.t[1])
    assert abs(baseline / 3.345 - 1) < 0.01
    assert rotation_angle_deg(init.R[1], np.array(ref["R"])) < 0.2
    assert init.tree == (("left", "right"),)
    assert init.pairs[0].n_shared == 13 and init.pairs[0].rms_px < ref["rms_px"] * 1.02


def opencv_stereo(pa, pb, cam_a, cam_b):
    both = np.isfinite(pa).all(axis=(1, 2)) & np.isfinite(pb).all(axis=(1, 2))
    obj = [BOARD.object_points().astype(np.float32)] * int(both.sum())
    rms, _, _, _, _, R, t, _, _ = cv2.stereoCalibrate(
        obj, list(pa[both].astype(np.float32)), list(pb[both].astype(np.float32)), cam_a.K.copy(), cam_a.dist.copy(),
        cam_b.K.copy(), cam_b.dist.copy(), cam_a.image_size, flags=cv2.CALIB_FIX_INTRINSIC,
        criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12))
    return R, t.ravel(), rms


def test_stereo_fit_reports_whether_it_converged(ring, monkeypatch):
    rig, _ = ring
    cams, corners = rig.cameras, rig.observations.corners
    est = estimate_pair(corners[0], corners[1], BOARD, exact(cams[0]), exact(cams[1]))
    assert est.converged and est.message.startswith("converged")
    # a fit stopped by its iteration cap is not a result, and says so
    monkeypatch.setattr("cellkit.core.calib.stereo.MAX_ITERATIONS", 1)
    capped = estimate_pair(corners[0], corners[1], BOARD, exact(cams[0]), exact(cams[1]))
    assert not capped.converged and "maximum number of iterations (1)" in capped.message
