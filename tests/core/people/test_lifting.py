from pathlib import Path

import numpy as np
import pytest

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
    from cellkit.core.people.keypoints import OPENPOSE18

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


def test_pose2sim_balancing_trial_reprojection():
    """Real data: Pose2Sim's BODY_25B detections triangulated with the Qualisys calibration (13.6 / 12.3 px)."""
    from cellkit.io.importers import read_pose2sim_toml, read_qualisys_qca
    from cellkit.io.keypoints import read_keypoint_folder

    folder = read_keypoint_folder(SAMPLE / "pose2sim_trial" / "pose-associated")
    assert folder.schema.name == "body25b" and len(folder.frames) == 100
    assert folder.people[("cam03", 52)].shape[0] == 0          # the people: [{}] file
    kp = np.full((4, 100, 25, 3), np.nan)
    kp[..., 2] = 0
    for c, cam in enumerate(folder.cameras):
        for f in folder.frames:
            if len(folder.people[(cam, f)]):
                kp[c, f] = folder.people[(cam, f)][0]
    calib = SAMPLE / "pose2sim_calibration"
    for cal, mean_px, median_px in ((read_pose2sim_toml(calib / "Calib_qualisys.toml"), 13.6, 12.3),
                                    (read_qualisys_qca(calib / "Calib.qca.txt"), 13.6, 12.3),
                                    (read_pose2sim_toml(calib / "Calib_scene.toml"), 10.0, 8.6)):
        lifted = triangulate_clip(cal.cameras, kp, min_confidence=0.3)
        err = reprojection_errors(cal.cameras, lifted.joints, kp, min_confidence=0.3)
        assert np.nanmean(err) == pytest.approx(mean_px, abs=0.15)
        assert np.nanmedian(err) == pytest.approx(median_px, abs=0.15)
