"""The drift check against the synthetic people cell's truth: a bumped camera, an unmoved clip, bad picks."""

from dataclasses import replace

import numpy as np
import pytest

from cellkit.core.people.drift import MOVED, NO_EVIDENCE, STEADY, SUSPECT, DriftError, detect_drift
from cellkit.core.people.pose_correction import (correction_size, corrected_camera, corrected_points, fit_correction,
                                                 project_pinhole)
from cellkit.core.people.residual_field import ResidualField, window_scan
from cellkit.core.people.keypoints import OPENPOSE18
from cellkit.core.synth.detector_errors import detector_errors
from cellkit.core.synth.drift import bump_camera
from cellkit.core.synth.people import observe, people_rig, robot_arm, synthesize_people

BUMP_AT = 60


@pytest.fixture(scope="module")
def cell():
    return synthesize_people(seed=3, n_users=1, frames_per_zone=30)   # 120 frames


@pytest.fixture(scope="module")
def bumped(cell):
    """cam4 turned by 2 deg at frame 60; cam2 picks someone else in frames 20-44; cam6 loses the operator
    after 10 frames."""
    data, truth = bump_camera(cell, "cam4", 2.0, 0.0, from_frame=BUMP_AT, seed=1)
    kp = data.keypoints.copy()
    kp[1, 20:45] = cell.keypoints[1, 90:115]            # another person (the operator elsewhere, later)
    kp[5, 10:] = (np.nan, np.nan, 0.0)
    return detect_drift(cell.cameras, kp, window=30), truth


def test_fit_correction_recovers_an_exact_pose_correction():
    rng = np.random.default_rng(0)
    cam = people_rig()[0]
    X = rng.uniform([-600, -400, -800], [600, 400, 1000], (40, 18, 3))
    truth = np.r_[np.radians([0.8, -0.5, 0.3]), 12.0, -20.0, 8.0]
    points = X @ cam.R.T + cam.t
    seen = project_pinhole(corrected_points(points, truth), cam.K)
    fit = fit_correction(points, seen, np.ones((40, 18)), cam.K, sigma_floor_px=1e-6, iterations=20)
    np.testing.assert_allclose(fit.delta, truth, atol=1e-6)
    rot, move = correction_size(cam, fit.delta)
    assert rot == pytest.approx(np.degrees(np.linalg.norm(truth[:3])), abs=1e-6)
    assert move == pytest.approx(np.linalg.norm(corrected_camera(cam, truth).center - cam.center), abs=1e-6)


def test_the_window_takes_up_a_translation_a_rotation_cannot(cell):
    """cam4 moved 30 mm along its axis at frame 60 (a scale change about the image centre, no rotation's),
    seen through exact joints with 2 px of noise: the window's shift is the field's, a rotation's less."""
    cam, F = cell.cameras[3], cell.joints.shape[0]
    points = cell.joints @ cam.R.T + cam.t
    ok = np.isfinite(points).all(-1)
    points = np.where(ok[..., None], points, 1000.0)
    moved = np.arange(F)[:, None, None] >= BUMP_AT
    exact = np.where(moved, project_pinhole(corrected_points(points, np.r_[0, 0, 0, 0, 0, -30.0]), cam.K),
                     project_pinhole(points, cam.K))
    noisy = exact + np.random.default_rng(0).normal(0.0, 2.0, exact.shape)
    truth = np.sqrt(np.mean(np.sum((exact - project_pinhole(points, cam.K)) ** 2, -1)[BUMP_AT:][ok[BUMP_AT:]]))
    still = np.zeros(F, bool)
    for observed, after in ((noisy, slice(BUMP_AT + 30, None)), (project_pinhole(points, cam.K) + noisy - exact, None)):
        field = ResidualField(points, observed, ok.astype(float), ok.sum(1) >= 6, still, np.zeros(F))
        six, three = (window_scan(cam, field, 30, 15, "start", dof=d) for d in (6, 3))
        shift6, stat6, sigma, shift3 = six.shift, six.raw, six.sigma, three.shift
        if after is None:                                       # unmoved: nothing significant nor large
            assert np.nanmax(shift6) < 0.3 * truth and np.nanmax(stat6) < 40
            continue
        assert 2.0 < truth and sigma == pytest.approx(2.0, rel=0.2)
        assert np.nanmedian(shift6[after]) == pytest.approx(truth, rel=0.2) and np.nanmin(stat6[after]) > 40
        # a rotation takes up the field's mean over the operator (off the image centre), not its scale
        assert np.nanmedian(shift3[after]) < 0.85 * np.nanmedian(shift6[after])


def test_unmoved_clip_is_steady_on_every_camera(cell):
    report = detect_drift(cell.cameras, cell.keypoints, window=30)
    assert [c.status for c in report.cameras] == [STEADY] * 6
    assert all(c.moved is False and c.first_flagged is None for c in report.cameras)
    assert not report.flagged.any() and not report.bystander.any()


def test_bumped_camera_is_flagged_within_30_frames_with_its_move(bumped):
    report, truth = bumped
    cam = report.camera("cam4")
    assert cam.status == MOVED and cam.moved is True
    assert BUMP_AT <= cam.first_flagged <= BUMP_AT + 30
    assert cam.rotation_deg == pytest.approx(2.0, abs=0.4)
    # from 60 frames on either side translation and rotation are not told apart (the translation's std is
    # over 15 mm): a rotation only; benchmarks/drift.py measures longer clips, where both are
    assert np.isnan(cam.translation_mm) or cam.translation_mm < 20.0
    assert cam.shift_px > 5 and cam.residual_direction.shape == (2,)
    assert [c.name for c in report.cameras if c.moved] == ["cam4"]
    assert [c.status for c in report.cameras if c.name not in ("cam4", "cam6")] == [STEADY] * 4


def test_wrong_operator_pick_is_a_mismatch_not_a_move(bumped):
    report, _ = bumped
    cam2 = report.camera("cam2")
    # most wrong picks stand far from the projection; the rest (the operator at a similar place) are outvoted
    assert cam2.status == STEADY and cam2.n_mismatched >= 15
    assert report.mismatch[1, 20:45].mean() > 0.6 and not report.mismatch[1, 50:].any()


def test_camera_without_the_operator_is_not_enough_evidence(bumped):
    cam6 = bumped[0].camera("cam6")
    assert cam6.status == NO_EVIDENCE and cam6.moved is None
    assert "usable frames" in cam6.reason and np.isnan(cam6.rotation_deg)


def test_keypoints_of_another_rig_are_refused(cell):
    small = tuple(replace(c, image_size=(640, 360)) for c in cell.cameras)
    with pytest.raises(DriftError, match="cam1.*outside its 640 x 360 image"):
        detect_drift(small, cell.keypoints)
    with pytest.raises(DriftError, match="n_cameras=5"):
        detect_drift(cell.cameras[:5], cell.keypoints)
    with pytest.raises(DriftError, match="at least 3 cameras"):
        detect_drift(cell.cameras[:2], cell.keypoints[:2])


def test_too_few_frames_with_three_cameras_is_an_error(cell):
    with pytest.raises(DriftError, match="only 20 of 20 frames|needs at least one window"):
        detect_drift(cell.cameras, cell.keypoints[:, :20], window=30)


def test_a_clip_of_bystanders_only_is_an_error(cell):
    """Someone walking past 4.2 m from the table (outside the ring of cameras), seen by three cameras."""
    F, a = 40, np.radians(30.0)
    joints = cell.joints[:F] + np.r_[4200 * np.cos(a), 4200 * np.sin(a), 0] - cell.joints[:F, 8].mean(0) * [1, 1, 0]
    kp, _ = observe(cell.cameras, joints, np.full(F, a + np.pi), robot_arm(F, 30.0), 0.85, np.random.default_rng(0))
    with pytest.raises(DriftError, match="everyone is a bystander"):
        detect_drift(cell.cameras, kp, window=30)


def test_a_20_mm_move_is_flagged_within_30_frames_once_the_reference_calibrates_the_statistic():
    """240 frames, cam3 moved 20 mm (no turn) at frame 180: the 150 frames before give every camera four
    pairs of reference blocks, whose dispersion (pooled over the cameras) calibrates the window statistic,
    so a shift of ~4 px (under the keypoint noise, 5 px) counts; nothing else is flagged."""
    cell = synthesize_people(seed=5, n_users=2, frames_per_zone=30)
    data, _ = bump_camera(cell, "cam3", 0.0, 20.0, from_frame=180, seed=2)
    report = detect_drift(cell.cameras, data.keypoints, window=30)
    cam = report.camera("cam3")
    assert cam.status == MOVED and 180 <= cam.first_flagged <= 210
    assert cam.shift_px < cam.sigma_px                  # below the noise threshold of an uncalibrated window
    assert cam.calibrated_from is not None and cam.calibrated_from < 180 and cam.dispersion >= 1.0
    assert not report.calibrated[:, :120].any()         # the first four blocks are the reference
    assert [c.name for c in report.cameras if c.moved] == ["cam3"]


def test_a_camera_whose_move_shows_only_in_a_neighbour_is_a_suspect_not_the_neighbour(cell):
    """Four cameras, cam4 turned 2 deg at frame 60: cam4 itself has too few usable frames to tell, and its
    move shows in cam6's residuals (one of cam6's three views). Leaving cam4 out clears cam6, so cam6 is
    steady and cam4 a suspect, never a flag on the wrong camera."""
    data, _ = bump_camera(cell, "cam4", 2.0, 0.0, from_frame=BUMP_AT, seed=1)
    idx = [cell.names.index(n) for n in ("cam1", "cam3", "cam4", "cam6")]
    report = detect_drift([cell.cameras[i] for i in idx], data.keypoints[idx], window=30)
    assert not any(c.moved for c in report.cameras)
    assert report.camera("cam4").status == SUSPECT and report.camera("cam4").moved is None
    assert "leaving it out of the others' triangulation clears cam6" in report.camera("cam4").reason
    assert report.camera("cam6").status == STEADY


@pytest.fixture(scope="module")
def long_cell():
    return synthesize_people(seed=5, n_users=2, frames_per_zone=30)   # 240 frames


@pytest.mark.parametrize("seed", [1, 3])
def test_bursts_of_swapped_noisy_frames_make_suspects_never_a_move(long_cell, seed):
    """+3 px of jitter and left/right swap bursts (5-15 frames, 15% of each camera's frames), no camera moved.
    Used raw, the bursts make windows count, and the verdict holds: the move they suggest is not over the
    threshold, or not consistent across the frames after, so the camera is suspect with the frames named.
    Cleaned first, nothing is left to suspect."""
    err = detector_errors(long_cell.keypoints, OPENPOSE18, seed=seed, swap_share=0.15)
    raw = detect_drift(long_cell.cameras, err.keypoints, schema=OPENPOSE18, clean=False)
    assert not any(c.moved for c in raw.cameras)
    suspects = [c for c in raw.cameras if c.status == SUSPECT]
    assert suspects and all(c.suspect_frames and c.moved is None and c.first_flagged is None for c in suspects)
    assert all(c.status in (STEADY, SUSPECT) for c in raw.cameras)
    assert raw.cleaning is None
    if seed == 1:
        cleaned = detect_drift(long_cell.cameras, err.keypoints, schema=OPENPOSE18)
        assert [c.status for c in cleaned.cameras] == [STEADY] * 6
        swapped = cleaned.cleaning.swapped_frames
        assert (swapped & err.swapped).sum() > 0.5 * err.swapped.sum()


def test_a_1_deg_20_mm_move_is_still_flagged_through_swaps_and_noise(long_cell):
    data, _ = bump_camera(long_cell, "cam3", 1.0, 20.0, from_frame=120, seed=1)
    err = detector_errors(data.keypoints, OPENPOSE18, seed=1)
    report = detect_drift(long_cell.cameras, err.keypoints, schema=OPENPOSE18)
    cam = report.camera("cam3")
    assert [c.name for c in report.cameras if c.moved] == ["cam3"]
    assert 120 <= cam.first_flagged <= 170 and set(cam.found_by) == {"clip", "calibration"}
    assert cam.rotation_deg == pytest.approx(1.0, abs=0.25) and cam.blocks_agreeing[0] >= 2
    assert report.reference == "both" and set(report.references) == {"start", "calibration"}
    assert "within the clip: moved" in cam.reason and "| against the calibration: moved" in cam.reason


def test_a_move_since_calibrating_is_found_against_the_calibration(cell):
    """cam5 was turned by 1.5 deg before the clip: the clip's own start already shows it against the
    calibration (from the first window on), while within the clip nothing changes."""
    data, _ = bump_camera(cell, "cam5", 1.5, 0.0, from_frame=0, seed=4)
    report = detect_drift(cell.cameras, data.keypoints, window=30)
    cam = report.camera("cam5")
    assert [c.name for c in report.cameras if c.moved] == ["cam5"]
    assert "calibration" in cam.found_by and report.references["calibration"].camera("cam5").from_start
    assert cam.rotation_deg == pytest.approx(1.5, abs=0.3)
