"""End-to-end calibration on synthetic rigs with known truth (projected corners, no images)."""

import numpy as np
import pytest

from cellkit.core.calib.evaluation.accuracy import compare_to_truth
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.errors import BoardError, CalibrationError, DisconnectedGraphError
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.pipeline import calibrate_rig
from rigs import BOARD, board_poses_facing, closeup_views, ring_cameras, synthetic_rig

NOISE = 0.2


def _truth_models(rig):
    return [CameraModel(c.name, c.image_size, c.K, c.dist, c.R, c.t) for c in rig.cameras]


@pytest.fixture(scope="module")
def rig():
    rng = np.random.default_rng(7)
    cams = ring_cameras(5)
    R, t = board_poses_facing(BOARD, 150, rng)
    rig = synthetic_rig(BOARD, cams, R, t, NOISE, rng)
    closeups = {c.name: closeup_views(BOARD, c.K, c.dist, 25, NOISE, rng)[0] for c in cams}
    obs = rig.observations
    return rig, Observations(obs.cameras, obs.image_sizes, obs.corners, obs.set_times_ms, closeups)


@pytest.fixture(scope="module")
def ba_run(rig):
    return calibrate_rig(rig[1], BOARD, method="ba")


def test_bundle_adjustment_recovers_the_rig(rig, ba_run):
    # 0.2 px noise, 175 x 75 mm board at ~1 m: a principal-point error of ~1 px (0.09 deg) is what the
    # data supports, so these bounds are about twice what a correct solver reaches here.
    errors = compare_to_truth(ba_run.calibration, _truth_models(rig[0]))
    initial = compare_to_truth(ba_run.initial, _truth_models(rig[0]))
    assert max(e.rotation_deg for e in errors) < 0.2
    assert max(e.translation_mm for e in errors) < 6.0
    assert max(e.focal_pct for e in errors) < 0.3
    assert sum(e.translation_mm for e in errors) < sum(e.translation_mm for e in initial)
    # residual RMS of a correct model sits at the noise floor: sigma * sqrt(2) per corner, less the fitted dof
    assert ba_run.calibration.metrics["rms_px"] == pytest.approx(NOISE * np.sqrt(2), rel=0.1)


def test_run_carries_metrics_pairs_and_tree(ba_run):
    cal = ba_run.calibration
    assert cal.reference == "cam1"
    np.testing.assert_allclose(cal.camera("cam1").R, np.eye(3), atol=1e-12)
    assert set(cal.metrics["per_camera_rms_px"]) == set(cal.names)
    assert len(ba_run.tree) == len(cal.names) - 1
    enabled = [p for p in cal.pairs if p.enabled]
    # the seed's cross-camera MSE (single-view PnP pose carried into the other camera) drops with refinement
    initial = cal.metrics["pair_mse_initial_px2"]
    assert enabled and all(np.isfinite(p.mse_px2) for p in enabled)
    assert np.mean([p.mse_px2 for p in enabled]) < np.mean([initial[f"{p.a}-{p.b}"] for p in enabled])
    assert ba_run.residuals.shape == (5, 150, BOARD.n_corners, 2)


def test_reference_camera_is_the_world_frame(rig):
    run = calibrate_rig(rig[1], BOARD, reference="cam3")
    np.testing.assert_allclose(run.calibration.camera("cam3").t, 0, atol=1e-9)
    errors = compare_to_truth(run.calibration, _truth_models(rig[0]))
    assert max(e.translation_mm for e in errors) < 6.0


def test_nan_and_inf_corners_drop_only_those_corners(rig):
    obs = rig[1]
    corners = obs.corners.copy()
    seen = np.argwhere(np.isfinite(corners).all(axis=(-1, -2)))
    (c, s), (c2, s2) = seen[3], seen[8]
    corners[c, s, 5] = [np.inf, np.nan]     # one bad corner: the other 27 still count
    corners[c2, s2, 3:] = np.nan            # too few corners left: the view goes
    bad = Observations(obs.cameras, obs.image_sizes, corners, obs.set_times_ms, obs.closeups)
    run = calibrate_rig(bad, BOARD)
    assert np.isnan(run.residuals[c, s, 5]).all()
    assert np.isfinite(np.delete(run.residuals[c, s], 5, axis=0)).all()
    assert np.isnan(run.residuals[c2, s2]).all()


def test_one_camera_calibrates_its_intrinsics(rig):
    obs = rig[1]
    one = Observations(obs.cameras[:1], obs.image_sizes[:1], obs.corners[:1], obs.set_times_ms,
                       {obs.cameras[0]: obs.closeups[obs.cameras[0]]})
    run = calibrate_rig(one, BOARD)
    cam, true = run.calibration.cameras[0], rig[0].cameras[0]
    assert run.calibration.pairs == () and run.tree == ()
    np.testing.assert_allclose(cam.R, np.eye(3), atol=1e-12)
    assert abs(cam.K[0, 0] / true.K[0, 0] - 1) < 0.003
    assert run.calibration.metrics["rms_px"] == pytest.approx(NOISE * np.sqrt(2), rel=0.1)


def test_camera_that_never_sees_the_board_is_named(rig):
    obs = rig[1]
    corners = obs.corners.copy()
    corners[2] = np.nan
    blind = Observations(obs.cameras, obs.image_sizes, corners, obs.set_times_ms)
    with pytest.raises(CalibrationError, match="camera 'cam3' never sees the board"):
        calibrate_rig(blind, BOARD)


def test_disconnected_graph_names_components(rig):
    obs = rig[1]
    cut = frozenset((a, b) for a in ("cam1", "cam2") for b in ("cam3", "cam4", "cam5"))
    with pytest.raises(DisconnectedGraphError) as info:
        calibrate_rig(obs, BOARD, disabled_pairs=cut | {("cam1", "cam2")} - {("cam1", "cam2")})
    assert sorted(map(sorted, info.value.components)) == [["cam1", "cam2"], ["cam3", "cam4", "cam5"]]


def _ros_order(corners):
    """Each view in ROS camera_calibration's order (corner 0 above the last), as detection delivers an
    8 x 6 board: the order then differs between cameras that see the board from different sides."""
    out = corners.copy()
    flip = corners[..., 0, 1] > corners[..., -1, 1]
    out[flip] = out[flip][:, ::-1]
    return out, flip


@pytest.fixture(scope="module")
def half_turn_rig():
    from cellkit.core.calib.board import Board

    board = Board(8, 6, 25.0)
    rng = np.random.default_rng(11)
    cams = ring_cameras(4)
    R, t = board_poses_facing(board, 80, rng)
    synth = synthetic_rig(board, cams, R, t, NOISE, rng)
    obs = synth.observations
    corners, flip = _ros_order(obs.corners)
    return board, synth, Observations(obs.cameras, obs.image_sizes, corners, obs.set_times_ms), flip


def test_half_turn_board_is_settled_by_geometry(half_turn_rig):
    board, synth, obs, flip = half_turn_rig
    seen = np.isfinite(obs.corners).all(axis=(-1, -2))
    # the ROS rule really disagrees across these cameras: the test would be empty otherwise
    mixed = [(flip[:, s] & seen[:, s]).any() and (~flip[:, s] & seen[:, s]).any() for s in range(obs.n_sets)]
    assert sum(mixed) >= 5
    run = calibrate_rig(obs, board)
    # the same rig as from the corners in their true order (this rig without close-ups is good to 0.7 deg)
    true_order = calibrate_rig(synth.observations, board)
    for cam, ref in zip(run.calibration.cameras, true_order.calibration.cameras):
        np.testing.assert_allclose(cam.R, ref.R, atol=1e-6)
        np.testing.assert_allclose(cam.t, ref.t, atol=1e-3)
        np.testing.assert_allclose(cam.K, ref.K, atol=1e-3)
    turns = run.calibration.metrics["half_turns"]
    assert turns["turned_views"] > 0 and turns["unsettled_pairs"] == []
    assert len(turns["left_out"]) <= 0.02 * seen.sum()
    assert run.calibration.metrics["rms_px"] == pytest.approx(NOISE * np.sqrt(2), rel=0.1)


def test_half_turn_settling_recovers_the_true_relative_order(half_turn_rig):
    from cellkit.core.calib.half_turn import settle_half_turns
    from cellkit.core.calib.intrinsics import estimate_board_poses

    board, synth, obs, flip = half_turn_rig
    poses = [estimate_board_poses(obs.corners[c], board, cam.K, cam.dist) for c, cam in enumerate(synth.cameras)]
    turns = settle_half_turns(obs.corners, board, np.stack([p[0] for p in poses]), np.stack([p[1] for p in poses]))
    kept = np.isfinite(obs.corners).all(axis=(-1, -2)) & ~turns.left_out
    # per set, the settled order differs from the true one by the same half turn in every camera
    for s in range(obs.n_sets):
        undone = (flip[:, s] ^ turns.turned[:, s])[kept[:, s]]
        assert undone.all() or not undone.any()


def test_held_out_sets_of_a_half_turn_board_are_scored_in_one_order(half_turn_rig):
    from cellkit.core.calib.evaluation.holdout import score_held_out, split_sets, subset

    board, synth, obs, _ = half_turn_rig
    train, test = split_sets(obs.seen, 0.3, 0)
    cal = calibrate_rig(subset(obs, train), board).calibration
    mixed = score_held_out(obs.corners[:, test], board, cal.cameras)
    true_order = score_held_out(synth.observations.corners[:, test], board, cal.cameras)
    assert mixed.rms_px == pytest.approx(true_order.rms_px, rel=1e-6) and mixed.rms_px < 2 * NOISE
    assert mixed.rigidity["rmse_mm"] == pytest.approx(true_order.rigidity["rmse_mm"], rel=1e-6)


def test_square_board_refused(rig):
    from cellkit.core.calib.board import Board

    with pytest.raises(BoardError, match="quarter turn"):
        calibrate_rig(rig[1], Board(5, 5, 25.0))


def test_stereo_fits_that_did_not_converge_are_loud_warnings(monkeypatch):
    rng = np.random.default_rng(3)
    cams = ring_cameras(3, radius=700.0)
    R, t = board_poses_facing(BOARD, 20, rng, elevation_deg=(50.0, 70.0))
    obs = synthetic_rig(BOARD, cams, R, t, NOISE, rng).observations
    closeups = {c.name: closeup_views(BOARD, c.K, c.dist, 6, NOISE, rng)[0] for c in cams}
    obs = Observations(obs.cameras, obs.image_sizes, obs.corners, obs.set_times_ms, closeups)
    # (converged fits give no such warning: test_noise_gate's run and the acceptance test have none)
    monkeypatch.setattr("cellkit.core.calib.stereo.MAX_ITERATIONS", 1)
    run = calibrate_rig(obs, BOARD)
    stereo = [w for w in run.calibration.metrics["warnings"] if w["kind"] == "not_converged"]
    assert len(stereo) == len(run.graph.edges) >= 2
    assert all("the stereo fit did not converge" in w["message"] for w in stereo)
    assert any("spanning-tree edge" in w["message"] for w in stereo)
    assert {w["camera"] for w in stereo} <= set(obs.cameras)
