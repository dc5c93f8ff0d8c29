"""Refinement of extrinsics from the operator's joints against the synthetic cell's true poses."""

import numpy as np
import pytest

from cellkit.core.geometry import rotation_angle_deg
from cellkit.core.people.keypoints import OPENPOSE18
from cellkit.core.people.refinement import RefinementError, refine_extrinsics
from cellkit.core.synth.drift import bump_camera
from cellkit.core.synth.people import synthesize_people


@pytest.fixture(scope="module")
def bumped():
    cell = synthesize_people(seed=3, n_users=1, frames_per_zone=30)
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
