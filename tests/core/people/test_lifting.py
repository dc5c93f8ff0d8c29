from pathlib import Path

import numpy as np
import pytest

from cellkit.core.geometry import fit_rigid
from cellkit.core.people.keypoints import OPENPOSE18
from cellkit.core.people.lifting import (LiftingError, lift_clip, mpjpe, optimise_clip, pck3d, reprojection_errors,
                                         triangulate_clip)
from cellkit.core.synth.people import synthesize_people
from cellkit.core.triangulate import triangulate_weighted

SAMPLE = Path(__file__).resolve().parents[3] / "sample_data"


@pytest.fixture(scope="module")
def cell():
    return synthesize_people(seed=4, n_users=2)


def test_weighted_dlt_is_exact_without_noise(cell):
    cams = cell.cameras
    X = cell.joints[:5].reshape(-1, 3)
    P = np.stack([c.projection_matrix for c in cams])
    pts = np.stack([(X @ c.R.T + c.t) @ c.K.T for c in cams])
    pts = pts[..., :2] / pts[..., 2:]
    w = np.random.default_rng(0).uniform(0.3, 1.0, pts.shape[:2])
    np.testing.assert_allclose(triangulate_weighted(P, pts, w), X, atol=1e-6)
    w[1:] = 0
    assert np.isnan(triangulate_weighted(P, pts, w)).all()   # one view is not enough


def test_zone_selection_falls_back_to_confident_views(cell):
    labels = cell.labels()
    strict = triangulate_clip(cell.cameras, cell.keypoints, labels, fallback=False)
    lifted = triangulate_clip(cell.cameras, cell.keypoints, labels)
    everyone = triangulate_clip(cell.cameras, cell.keypoints)
    lost = np.isnan(strict.joints).any(-1)
    assert lost.mean() > 0.2                      # legs behind the table: fewer than two chosen views
    assert lifted.fell_back[lost].mean() > 0.9 and np.isnan(lifted.joints).any(-1).mean() < 0.05
    assert pck3d(lifted.joints, cell.joints) > pck3d(strict.joints, cell.joints) + 0.2
    assert mpjpe(everyone.joints, cell.joints) < 40.0
    assert (lifted.n_views[lifted.fell_back] >= 2).all()


def test_clip_optimisation_beats_dlt(cell):
    clip = slice(0, 25)
    kp, truth = cell.keypoints[:, clip], cell.joints[clip]
    dlt = triangulate_clip(cell.cameras, kp)
    opt = optimise_clip(cell.cameras, kp, dlt.joints)
    assert mpjpe(opt, truth) < 0.85 * mpjpe(dlt.joints, truth)
    assert mpjpe(opt, truth) < 20.0 and pck3d(opt, truth) > 0.99
    # bone lengths become consistent over the clip
    a, b = OPENPOSE18.bones[1]
    spread = lambda J: np.nanstd(np.linalg.norm(J[:, a] - J[:, b], axis=-1))  # noqa: E731
    assert spread(opt) < 0.5 * spread(dlt.joints)


def test_optimisation_recovers_occluded_joints(cell):
    """Walking between zones, some joints have fewer than two confident views: DLT loses them, the clip keeps them."""
    clip = slice(30, 60)
    kp, truth = cell.keypoints[:, clip], cell.joints[clip]
    dlt = triangulate_clip(cell.cameras, kp)
    lost = np.isnan(dlt.joints).any(-1)
    assert lost.sum() >= 10
    opt = optimise_clip(cell.cameras, kp, dlt.joints)
    err = np.linalg.norm(opt - truth, axis=-1)
    assert np.isfinite(opt).all() and err[lost].mean() < 60.0
    assert pck3d(opt, truth) > pck3d(dlt.joints, truth) and err[~lost].mean() < mpjpe(dlt.joints, truth)


def test_lift_clip_with_selection(cell):
    lifted = lift_clip(cell.cameras, cell.keypoints[:, :60], cell.labels()[:60], window=30)
    base = triangulate_clip(cell.cameras, cell.keypoints[:, :60], cell.labels()[:60])
    assert pck3d(lifted.joints, cell.joints[:60]) >= pck3d(base.joints, cell.joints[:60])
    assert mpjpe(lifted.joints, cell.joints[:60]) < mpjpe(base.joints, cell.joints[:60])


def test_view_rejection_recovers_joints_one_camera_gets_wrong(cell):
    """True projections in all six cameras; camera 3 puts the right wrist 70 px off in every frame."""
    frames = slice(0, 10)
    truth = cell.joints[frames]
    F, J = truth.shape[:2]
    kp = np.stack([np.concatenate([cam.project(truth.reshape(-1, 3)).reshape(F, J, 2), np.ones((F, J, 1))], axis=-1)
                   for cam in cell.cameras])
    assert np.isfinite(kp).all()
    wrist = OPENPOSE18.index("r_wrist")
    kp[3, :, wrist, :2] += [60.0, 35.0]
    plain = triangulate_clip(cell.cameras, kp, reproj_threshold_px=0)
    lifted = triangulate_clip(cell.cameras, kp)
    plain_err = np.linalg.norm(plain.joints[:, wrist] - truth[:, wrist], axis=-1)
    assert plain_err.min() > 15.0                                   # mm: one wrong view of six still pulls the DLT
    np.testing.assert_allclose(lifted.joints, truth, atol=1e-6)     # mm
    assert lifted.rejected[3, :, wrist].all() and lifted.rejected.sum() == F
    assert (lifted.n_views[:, wrist] == 5).all() and (plain.n_views == 6).all() and not plain.rejected.any()
    np.testing.assert_allclose(plain.joints[:, :wrist], truth[:, :wrist], atol=1e-6)


def test_view_rejection_leaves_consistent_views_alone(cell):
    """The cell's own detections (noise, occlusion, confidences): no joint's views disagree by 15 px on average."""
    for selection in (None, cell.labels()):
        default = triangulate_clip(cell.cameras, cell.keypoints, selection)
        plain = triangulate_clip(cell.cameras, cell.keypoints, selection, reproj_threshold_px=0)
        assert not default.rejected.any()
        np.testing.assert_array_equal(default.joints, plain.joints)
        np.testing.assert_array_equal(default.n_views, plain.n_views)


def test_metrics_by_hand():
    truth = np.zeros((1, 3, 3))
    pred = np.array([[[10.0, 0, 0], [0, 200.0, 0], [np.nan] * 3]])
    assert mpjpe(pred, truth) == pytest.approx(105.0)
    assert pck3d(pred, truth, 150.0) == pytest.approx(1 / 3)


def test_bad_shapes(cell):
    with pytest.raises(LiftingError, match="n_cameras=6"):
        triangulate_clip(cell.cameras, cell.keypoints[:4])
    with pytest.raises(LiftingError, match="selection must be"):
        triangulate_clip(cell.cameras, cell.keypoints, np.ones((3, 6), bool))
    with pytest.raises(LiftingError, match="rejected must be"):
        optimise_clip(cell.cameras, cell.keypoints[:, :5], cell.joints[:5], rejected=np.zeros((6, 4, 18), bool))


def _balancing_trial():
    """Pose2Sim's BODY_25B keypoints of the balancing trial as (4, 100, 25, 3), and the folder."""
    from cellkit.io.people.keypoints import read_keypoint_folder

    folder = read_keypoint_folder(SAMPLE / "pose2sim_trial" / "pose-associated")
    kp = np.full((4, 100, 25, 3), np.nan)
    kp[..., 2] = 0
    for c, cam in enumerate(folder.cameras):
        for f in folder.frames:
            if len(folder.people[(cam, f)]):
                kp[c, f] = folder.people[(cam, f)][0]
    return folder, kp


def test_pose2sim_balancing_trial_reprojection():
    """Real data: Pose2Sim's BODY_25B detections triangulated with the Qualisys calibration (13.6 / 12.3 px)."""
    from cellkit.io.importers import read_pose2sim_toml, read_qualisys_qca

    folder, kp = _balancing_trial()
    assert folder.schema.name == "body25b" and len(folder.frames) == 100
    assert folder.people[("cam03", 52)].shape[0] == 0          # the people: [{}] file
    calib = SAMPLE / "pose2sim_calibration"
    for cal, mean_px, median_px in ((read_pose2sim_toml(calib / "Calib_qualisys.toml"), 13.6, 12.3),
                                    (read_qualisys_qca(calib / "Calib.qca.txt"), 13.6, 12.3),
                                    (read_pose2sim_toml(calib / "Calib_scene.toml"), 10.0, 8.6)):
        # every confident view (the reference's plain confidence-weighted DLT)
        lifted = triangulate_clip(cal.cameras, kp, min_confidence=0.3, reproj_threshold_px=0)
        err = reprojection_errors(cal.cameras, lifted.joints, kp, min_confidence=0.3)
        assert np.nanmean(err) == pytest.approx(mean_px, abs=0.15)
        assert np.nanmedian(err) == pytest.approx(median_px, abs=0.15)


# Pose2Sim's TRC names of the 13 COCO body joints without eyes and ears
TRC_JOINTS = {"nose": "Nose", "l_shoulder": "LShoulder", "r_shoulder": "RShoulder", "l_elbow": "LElbow",
              "r_elbow": "RElbow", "l_wrist": "LWrist", "r_wrist": "RWrist", "l_hip": "LHip", "r_hip": "RHip",
              "l_knee": "LKnee", "r_knee": "RKnee", "l_ankle": "LAnkle", "r_ankle": "RAnkle"}


def test_pose2sim_balancing_trial_against_pose2sim_triangulation():
    """Real data: distance to Pose2Sim's own triangulation (pose-3d/*.trc) after one rigid alignment, 13 joints.

    Qualisys .qca calibration, plain DLT over every confident view: 40.3 mm (nose 146 mm: in frames 4-8 and 15
    only cam01 and cam02 see it, their rays miss by 57-89 px and the DLT puts it 1.8 m off; Pose2Sim drops
    such joints and interpolates). With per-joint view rejection (15 px): 2.1 mm mean, 1.1 mm median, 860 of
    8987 views left out, 6 of the 1300 joints unresolved (NaN). With Pose2Sim's own conversion of that
    calibration (Calib_qualisys.toml), which its triangulation used: 0.86 mm mean, 0.37 mm median.
    """
    from cellkit.io.importers import read_pose2sim_toml, read_qualisys_qca
    from cellkit.io.people.keypoints import read_trc

    folder, kp = _balancing_trial()
    names, ref = read_trc(SAMPLE / "pose2sim_trial" / "pose-3d" / "S00_P00_T01_BalancingTrial_0-100.trc")
    ref = 1000.0 * ref[:, [names.index(n) for n in TRC_JOINTS.values()]]             # m -> mm, Y up
    ours = [folder.schema.index(j) for j in TRC_JOINTS]
    cameras = read_qualisys_qca(SAMPLE / "pose2sim_calibration" / "Calib.qca.txt").cameras

    def distances(joints):
        R, t = fit_rigid(joints, ref)
        return np.linalg.norm(joints @ R.T + t - ref, axis=-1)

    plain = triangulate_clip(cameras, kp, reproj_threshold_px=0)
    d_plain = distances(plain.joints[:, ours])
    assert np.nanmean(d_plain) == pytest.approx(40.3, abs=0.3) and np.nanmean(d_plain[:, 0]) > 140.0
    lifted = triangulate_clip(cameras, kp)
    d = distances(lifted.joints[:, ours])
    assert np.nanmean(d) < 2.5 and np.nanmedian(d) < 1.5 and np.nanmean(d[:, 0]) < 2.5
    assert (d > 30.0).sum() <= 20                     # joints where Pose2Sim kept other views (it tries every subset)
    assert np.isnan(d).sum() == 6 and 800 < lifted.rejected.sum() < 920
    err = np.where(lifted.rejected, np.nan, reprojection_errors(cameras, lifted.joints, kp, min_confidence=0.3))
    assert np.nanmean(err) == pytest.approx(9.8, abs=0.15)                          # px, over the views kept
    toml = read_pose2sim_toml(SAMPLE / "pose2sim_calibration" / "Calib_qualisys.toml").cameras
    d_toml = distances(triangulate_clip(toml, kp).joints[:, ours])
    assert np.nanmean(d_toml) < 1.2 and np.nanmedian(d_toml) < 0.6
