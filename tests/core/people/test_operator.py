import numpy as np
import pytest

from cellkit.core.people.operator import operator_keypoints, select_operator, skeleton_size, track_operator
from cellkit.core.synth.people import synthesize_people


@pytest.fixture(scope="module")
def cell():
    return synthesize_people(seed=1, n_users=6, bystander=True)


def two_people_views(cell):
    for c in range(len(cell.cameras)):
        for f in range(len(cell.frames)):
            if (cell.bystander[c, f, :, 2] > 0).any() and (cell.keypoints[c, f, :, 2] > 0).any():
                yield c, f


def test_lowest_neck_picks_the_far_bystander_largest_picks_the_operator(cell):
    views = list(two_people_views(cell))
    assert len(views) > 300
    lowest = np.mean([select_operator(np.stack([cell.keypoints[c, f], cell.bystander[c, f]]), "lowest_neck") == 1
                      for c, f in views])
    largest = np.mean([select_operator(np.stack([cell.bystander[c, f], cell.keypoints[c, f]]), "largest") == 1
                       for c, f in views])
    assert lowest > 0.7       # the seed's rule is fooled in most views that show both
    assert largest > 0.93


def test_tracking_keeps_the_operator(cell):
    people = {}
    frames = list(range(250))
    for c, cam in enumerate(cell.names):
        for f in frames:
            persons = [cell.bystander[c, f], cell.keypoints[c, f]]  # bystander listed first on purpose
            people[(cam, int(f))] = np.stack([p for p in persons if (p[:, 2] > 0).any()] or [persons[1]])
    truth = cell.keypoints[:, frames]
    picked = operator_keypoints(people, cell.names, frames, "openpose18")
    both = np.array([[(cell.bystander[c, f, :, 2] > 0).any() and (cell.keypoints[c, f, :, 2] > 0).any()
                      for f in frames] for c in range(len(cell.cameras))])
    assert both.sum() > 200
    same = np.all(np.isclose(picked, truth, equal_nan=True), axis=(-1, -2))
    assert same[both].mean() > 0.97
    seed_rule = operator_keypoints(people, cell.names, frames, "openpose18", "lowest_neck")
    assert np.all(np.isclose(seed_rule, truth, equal_nan=True), axis=(-1, -2))[both].mean() < 0.35


def test_nobody_and_empty_people():
    assert select_operator(np.zeros((0, 18, 3))) == -1
    assert select_operator(np.zeros((2, 18, 3))) == -1
    track = track_operator([np.zeros((0, 0, 3)), np.zeros((1, 18, 3))])
    assert track.shape == (2, 18, 3) and (track[..., 2] == 0).all()
    assert skeleton_size(np.zeros((1, 18, 3)))[0] == 0.0
    with pytest.raises(ValueError, match="unknown operator rule"):
        select_operator(np.ones((1, 18, 3)), "tallest")
