"""Refinement of extrinsics from the operator's joints against the synthetic cell's true poses."""

import numpy as np
import pytest

from cellkit.core.geometry import rotation_angle_deg
from cellkit.core.people.keypoints import OPENPOSE18
from cellkit.core.people.refinement import RefinementError, refine_extrinsics
from cellkit.core.synth.drift import bump_camera
from cellkit.core.synth.people import synthesize_people


@pytest.fixture(scope="module")
def cell():
    return synthesize_people(seed=3, n_users=1, frames_per_zone=30)


@pytest.fixture(scope="module")
def bumped(cell):
    data, truth = bump_camera(cell, "cam4", 2.0, 50.0, from_frame=0, seed=1)
    return cell.cameras, data.keypoints, truth


def test_bumped_camera_is_restored_and_the_others_stay(bumped):
    cameras, kp, truth = bumped
    result = refine_extrinsics(cameras, kp, ["cam4"], bones=OPENPOSE18.bones, max_frames=60)
    new = result.cameras[3]
    assert result.success and result.refined == ("cam4",)
    assert rotation_angle_deg(new.R, truth.R) < 0.25 and np.linalg.norm(new.center - truth.center) < 12.0
    assert result.rotation_deg["cam4"] == pytest.approx(2.0, abs=0.25)
    assert result.translation_mm["cam4"] == pytest.approx(50.0, abs=12.0)
    assert result.rms_px[1] < result.rms_px[0]
    for old, kept in zip(cameras, result.cameras):
        if old.name != "cam4":
            assert kept is old                           # the fixed cameras keep the world frame and scale


def test_before_and_after_are_over_the_same_detections(cell, bumped):
    """The figures compare the given and the refined poses, each with the joints fitted to it, over one set of
    detections: refining a camera that did not move leaves them nearly equal (4.465 -> 4.464 px, cost -0.05%
    measured), restoring a bumped one lowers its RMS (8.6 -> 4.3 px) and the cost (19,700 -> 11,700)."""
    steady = refine_extrinsics(cell.cameras, cell.keypoints, ["cam4"], bones=OPENPOSE18.bones, max_frames=60)
    assert steady.rotation_deg["cam4"] < 0.2
    (c0, c1), (a0, a1), (r0, r1) = steady.cost, steady.rms_px, steady.refined_rms_px
    assert c1.total <= c0.total and c1.total == pytest.approx(c0.total, rel=0.005)
    assert a1 == pytest.approx(a0, rel=0.01) and r1 == pytest.approx(r0, rel=0.01)
    for before, after in steady.camera_rms_px.values():
        assert after == pytest.approx(before, rel=0.01)
    assert steady.camera_rms_px["cam4"] == (r0, r1) and steady.fixed_rms_px[1] == pytest.approx(a1, rel=0.05)
    assert 0.95 * steady.n_detections <= steady.n_compared <= steady.n_detections
    assert steady.gate_px == 24.0 and c0.prior == 0.0 == c1.prior    # one camera refined: no prior

    cameras, kp, _ = bumped
    moved = refine_extrinsics(cameras, kp, ["cam4"], bones=OPENPOSE18.bones, max_frames=60)
    (c0, c1), (r0, r1) = moved.cost, moved.refined_rms_px
    assert c1.total < 0.7 * c0.total and c1.reprojection < c0.reprojection
    assert c0.total == pytest.approx(c0.reprojection + c0.bones + c0.prior)
    assert r1 < 0.6 * r0 and r1 < 1.2 * steady.refined_rms_px[1]   # back to the unmoved camera's error
    assert moved.rms_px[1] < moved.rms_px[0] and moved.fixed_rms_px[1] < moved.fixed_rms_px[0]
    assert moved.n_compared == steady.n_compared == moved.n_detections      # same detections, none gated out


def test_refinement_refuses_what_it_cannot_do(bumped):
    cameras, kp, _ = bumped
    with pytest.raises(RefinementError, match="fewer than two fixed"):
        refine_extrinsics(cameras, kp, ["cam2", "cam3", "cam4", "cam5", "cam6"])
    with pytest.raises(RefinementError, match="no camera cam9"):
        refine_extrinsics(cameras, kp, ["cam9"])
    with pytest.raises(RefinementError, match="20 at least"):
        refine_extrinsics(cameras, kp[:, :10], ["cam4"])


def test_several_operators_each_keep_their_own_bones():
    """Three operators of different heights (40 frames each): cam4 bumped and refined with cam6, which did
    not move; with one length per bone and operator cam6 stays where it was (one length per bone for all
    three moves it 1.4 mm here, up to 0.18 deg on longer clips: benchmarks/drift.py)."""
    cell = synthesize_people(seed=3, n_users=3, frames_per_zone=10)
    data, truth = bump_camera(cell, "cam4", 2.0, 50.0, from_frame=0, seed=1)
    result = refine_extrinsics(cell.cameras, data.keypoints, ["cam4", "cam6"], bones=OPENPOSE18.bones,
                               operators=cell.users, max_frames=60)
    bumped, kept = result.cameras[3], result.cameras[5]
    assert rotation_angle_deg(bumped.R, truth.R) < 0.25 and np.linalg.norm(bumped.center - truth.center) < 12.0
    assert rotation_angle_deg(kept.R, cell.cameras[5].R) < 0.02
    assert np.linalg.norm(kept.center - cell.cameras[5].center) < 0.5
    with pytest.raises(RefinementError, match="operator of each of the 120 frames"):
        refine_extrinsics(cell.cameras, data.keypoints, ["cam4"], operators=cell.users[:50])
