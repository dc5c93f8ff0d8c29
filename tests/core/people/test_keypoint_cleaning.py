"""Keypoint cleaning against the synthetic people cell's truth: known swaps restored, jumps and wrong skeletons."""

import numpy as np
import pytest

from cellkit.core.people.keypoint_cleaning import clean_keypoints, temporal_outliers
from cellkit.core.people.left_right import swap_labelling
from cellkit.core.people.keypoints import BODY25B, OPENPOSE18, left_right_pairs, swap_left_right
from cellkit.core.synth.detector_errors import detector_errors, swap_bursts
from cellkit.core.synth.people import synthesize_people

PAIRS = left_right_pairs(OPENPOSE18)


@pytest.fixture(scope="module")
def cell():
    return synthesize_people(seed=3, n_users=1, frames_per_zone=30)   # 120 frames, six cameras


def _apart(cell, c, frames, min_px=40.0):
    """(F, P) bool: pairs whose true projections in camera ``c`` lie over ``min_px`` apart, both sides seen."""
    a, b = np.asarray(PAIRS).T
    proj = cell.cameras[c].project(cell.joints[frames].reshape(-1, 3)).reshape(len(frames), -1, 2)
    seen = cell.keypoints[c, frames][..., 2] >= 0.3
    return (np.linalg.norm(proj[:, a] - proj[:, b], axis=-1) > min_px) & seen[:, a] & seen[:, b]


def test_left_right_pairs_name_the_mirrored_joints():
    assert [(OPENPOSE18.joints[a], OPENPOSE18.joints[b]) for a, b in PAIRS][:2] == [("l_shoulder", "r_shoulder"),
                                                                                     ("l_elbow", "r_elbow")]
    names = {BODY25B.joints[a] for a, _ in left_right_pairs(BODY25B)}
    assert len(names) == 11 and {"l_big_toe", "l_heel", "l_eye"} <= names
    kp = np.arange(18 * 3, dtype=float).reshape(18, 3)
    twice = swap_left_right(swap_left_right(kp, PAIRS), PAIRS)
    np.testing.assert_array_equal(twice, kp)
    np.testing.assert_array_equal(swap_left_right(kp, PAIRS)[2], kp[5])    # r_shoulder <- l_shoulder


def test_a_known_swap_burst_is_restored(cell):
    """cam1 has every pair exchanged in frames 38-49 (the operator facing it: pairs far apart): the pairs far
    enough apart to tell are put back, and the other cameras and frames are left alone."""
    kp = cell.keypoints.copy()
    burst = np.zeros(kp.shape[1], bool)
    burst[38:50] = True
    kp[0] = swap_left_right(kp[0], PAIRS, burst)
    cleaned = clean_keypoints(cell.cameras, kp, OPENPOSE18)
    far = _apart(cell, 0, np.flatnonzero(burst))
    assert far.sum() > 40
    assert cleaned.swapped[0, burst][far].mean() > 0.9
    frames = np.arange(kp.shape[1])
    # pairs far apart are left alone outside the burst and in the other cameras (close ones, within the
    # noise of each other, may be exchanged either way: a few are)
    assert not (cleaned.swapped[0, ~burst] & _apart(cell, 0, frames[~burst])).any()
    assert not any((cleaned.swapped[c] & _apart(cell, c, frames)).any() for c in range(1, 6))
    a = np.asarray(PAIRS)[:, 0]
    good = far & cleaned.swapped[0, burst]
    np.testing.assert_allclose(cleaned.keypoints[0, burst][:, a][good], cell.keypoints[0, burst][:, a][good])
    assert cleaned.counts(0)["swapped_frames"] >= 10


def test_swaps_in_two_views_at_once_are_told_apart(cell):
    """cam2 and cam6 swapped in the same frames: each view is judged with the others' labelling, not against
    a triangulation the other swapped view spoils."""
    kp = np.where(cell.keypoints[..., 2:] >= 0.3, cell.keypoints, (np.nan, np.nan, 0.0))
    frames = np.zeros(kp.shape[1], bool)
    frames[4:16] = True
    for c in (1, 5):
        kp[c] = swap_left_right(kp[c], PAIRS, frames)
    swapped, noise = swap_labelling(cell.cameras, kp, PAIRS)
    for c in (1, 5):
        far = _apart(cell, c, np.flatnonzero(frames))
        assert far.sum() > 20 and swapped[c, frames][far].mean() > 0.8
    assert not any((swapped[c] & _apart(cell, c, np.arange(kp.shape[1]))).any() for c in (0, 2, 3, 4))
    assert np.all(np.isfinite(noise)) and np.all(noise < 10)


def test_a_jumping_joint_is_left_out_but_not_a_step(cell):
    kp = cell.keypoints.copy()
    c, j = 0, OPENPOSE18.index("neck")
    present = np.flatnonzero(kp[c, :, j, 2] > 0)
    f = present[len(present) // 2]
    kp[c, f, j, :2] += (60.0, -40.0)                  # one frame off its track
    kp[c, 90:, :, 0] += 30.0                           # and the camera turned at frame 90: a step, every joint
    jumps = temporal_outliers(kp, floor_px=15.0)
    assert jumps[c, f, j]
    assert not jumps[c, 88:93].any()


def test_a_view_of_another_person_is_left_as_it_is(cell):
    """cam2 picks someone else (the operator 70 frames later) in frames 20-44: not repaired, not gated."""
    kp = cell.keypoints.copy()
    kp[1, 20:45] = cell.keypoints[1, 90:115]
    cleaned = clean_keypoints(cell.cameras, kp, OPENPOSE18)
    other = cleaned.other_skeleton[1, 20:45]
    assert other.mean() > 0.5 and not cleaned.other_skeleton[1, 50:].any()
    kept = np.flatnonzero(other) + 20
    confident = kp[1, kept, :, 2] >= 0.3
    np.testing.assert_array_equal(cleaned.keypoints[1, kept][confident], kp[1, kept][confident])
    assert not cleaned.swapped[1, kept].any() and not cleaned.off_reprojection[1, kept].any()


def test_detector_errors_are_seeded_bursts():
    bursts = swap_bursts(600, 0.1, (5, 15), np.random.default_rng(0))
    assert 0.1 <= bursts.mean() < 0.13
    edges = np.flatnonzero(np.diff(np.r_[0, bursts.astype(int), 0]))
    runs = edges[1::2] - edges[::2]
    assert runs.min() >= 5
    cell = synthesize_people(seed=1, n_users=1, frames_per_zone=10)
    one, two = (detector_errors(cell.keypoints, OPENPOSE18, seed=4) for _ in range(2))
    np.testing.assert_array_equal(one.keypoints, two.keypoints)
    assert one.swapped.any(1).all()
    jitter = one.keypoints[..., :2] - cell.keypoints[..., :2]
    unswapped = ~one.swapped[..., None]
    assert np.nanstd(jitter[unswapped & (cell.keypoints[..., 2] > 0)]) == pytest.approx(3.0, rel=0.1)
