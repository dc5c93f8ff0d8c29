import numpy as np
import pytest

from cellkit.core.people.keypoints import OPENPOSE18
from cellkit.core.synth.people import SEED_ZONE_MAP, synthesize_people


@pytest.fixture(scope="module")
def data():
    return synthesize_people(seed=3)


def test_sized_like_the_seed_subset(data):
    assert data.keypoints.shape == (6, 1300, 18, 3) and data.joints.shape == (1300, 18, 3)
    assert len(set(data.users)) == 13 and set(data.zones) == {"1", "2", "3", "4"}
    assert data.names == ["cam1", "cam2", "cam3", "cam4", "cam5", "cam6"]
    assert data.zone_map == SEED_ZONE_MAP
    labels = data.labels()
    assert labels[data.zones == "1"][0].tolist() == [False, False, False, True, False, True]


def test_deterministic_from_the_seed(data):
    again = synthesize_people(seed=3)
    np.testing.assert_array_equal(again.keypoints, data.keypoints)
    assert not np.array_equal(synthesize_people(seed=4).joints, data.joints)


def test_users_differ_in_height(data):
    heights = [data.joints[data.users == u][..., 2].max() for u in dict.fromkeys(data.users)]
    assert max(heights) - min(heights) > 200.0


def test_confident_detections_lie_on_the_true_projection(data):
    for c, cam in enumerate(data.cameras):
        proj = cam.project(data.joints.reshape(-1, 3)).reshape(-1, 18, 2)
        kp = data.keypoints[c]
        good = (kp[..., 2] > 0.6) & ~data.occluded[c]
        err = np.linalg.norm(kp[..., :2] - proj, axis=-1)[good]
        assert good.sum() > 1000 and np.median(err) < 4.0   # sigma 1.5 + 6 (1 - conf) px


def test_occluded_and_truncated_joints_are_weak_or_missing(data):
    conf = data.keypoints[..., 2]
    assert data.occluded.mean() > 0.03
    assert conf[data.occluded].max() <= 0.3 and (conf[data.occluded] == 0).mean() > 0.4
    w, h = data.cameras[0].image_size
    for c, cam in enumerate(data.cameras):
        proj = cam.project(data.joints.reshape(-1, 3)).reshape(-1, 18, 2)
        outside = (proj[..., 0] < -30) | (proj[..., 0] > w + 30) | (proj[..., 1] < -30) | (proj[..., 1] > h + 30)
        assert (conf[c][outside] == 0).all()


def test_zone_cameras_see_the_operator_better(data):
    """The seed's map holds in this cell: the mapped cameras have the more confident skeletons."""
    conf = data.keypoints[..., 2].mean(-1).T        # (F, C)
    labels = data.labels()
    assert conf[labels].mean() > conf[~labels].mean() + 0.1


def test_faces_fade_from_behind(data):
    nose = OPENPOSE18.index("nose")
    conf = data.keypoints[..., nose, 2]
    labels = data.labels().T
    assert conf[labels].mean() > 2 * conf[~labels].mean() * 0.6


def test_bystander_is_far_and_optional(data):
    assert data.bystander is None
    with_b = synthesize_people(seed=3, bystander=True, n_users=2)
    shown = (with_b.bystander[..., 2] > 0).any(-1)
    assert 0.1 < shown.mean() < 0.8
