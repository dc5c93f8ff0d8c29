import numpy as np
import pytest

from cellkit.core.people.keypoints import (BODY25, BODY25B, COCO17, MEDIAPIPE33, OPENPOSE18, SchemaError, bounding_box,
                                    detect_schema, is_empty, normalise_missing, schema_named, to_coco17,
                                    to_openpose18)


def coco_person(rng=None):
    """A plausible upright COCO-17 skeleton in pixels."""
    xy = {"nose": (100, 50), "l_eye": (105, 45), "r_eye": (95, 45), "l_ear": (110, 48), "r_ear": (90, 48),
          "l_shoulder": (125, 90), "r_shoulder": (75, 90), "l_elbow": (135, 140), "r_elbow": (65, 140),
          "l_wrist": (140, 185), "r_wrist": (60, 185), "l_hip": (115, 190), "r_hip": (85, 190),
          "l_knee": (117, 260), "r_knee": (83, 260), "l_ankle": (118, 330), "r_ankle": (82, 330)}
    return np.array([[*xy[j], 0.9] for j in COCO17.joints])


def test_coco_to_openpose18_adds_neck_at_shoulder_midpoint():
    coco = coco_person()
    coco[5, 2], coco[6, 2] = 0.8, 0.6
    op = to_openpose18(coco, "coco17")
    assert op.shape == (18, 3)
    np.testing.assert_allclose(op[1], [100.0, 90.0, 0.6])
    for name in ("nose", "r_wrist", "l_ankle", "r_ear"):
        np.testing.assert_array_equal(op[OPENPOSE18.index(name)], coco[COCO17.index(name)])


def test_neck_missing_when_a_shoulder_is_missing():
    coco = coco_person()
    coco[6] = 0.0
    op = to_openpose18(coco)
    assert op[1, 2] == 0 and np.isnan(op[1, :2]).all()


def test_body25b_and_body25_are_told_apart_by_geometry():
    coco = coco_person()
    neck = [100.0, 90.0, 0.9]
    b25b = np.vstack([coco, neck, [100, 30, 0.9], np.tile([118, 335, 0.8], (6, 1))])
    assert detect_schema(b25b) is BODY25B
    # the same person in BODY_25 order
    op = to_openpose18(coco)
    b25 = np.zeros((25, 3))
    for j, name in enumerate(BODY25.joints):
        if name in OPENPOSE18.joints:
            b25[j] = op[OPENPOSE18.index(name)]
    b25[8] = [100, 190, 0.9]
    assert detect_schema(b25) is BODY25
    np.testing.assert_allclose(to_openpose18(b25), to_openpose18(b25b), equal_nan=True)


def test_mediapipe_to_coco_and_openpose():
    coco = coco_person()
    mp = np.zeros((33, 3))
    for j, name in enumerate(COCO17.joints):
        mp[MEDIAPIPE33.index(name)] = coco[j]
    assert detect_schema(mp) is MEDIAPIPE33
    np.testing.assert_allclose(to_coco17(mp), coco)
    assert to_openpose18(mp)[1, 0] == pytest.approx(100.0)


def test_unknown_counts_and_ambiguous_25_are_errors():
    with pytest.raises(SchemaError, match="21 keypoints"):
        detect_schema(np.zeros((21, 3)))
    with pytest.raises(SchemaError, match="--schema"):
        detect_schema(np.zeros((25, 3)))
    with pytest.raises(SchemaError, match="unknown keypoint schema"):
        schema_named("halpe26")
    with pytest.raises(SchemaError, match="has 17 joints"):
        to_openpose18(np.zeros((18, 3)), "coco17")
    assert schema_named("BODY_25B") is BODY25B


def test_missing_joints_and_empty_people():
    kp = np.array([[0.0, 0.0, 0.0], [10.0, 20.0, 0.5], [np.nan, 3.0, 0.9]])
    out = normalise_missing(kp)
    assert np.isnan(out[0, :2]).all() and out[0, 2] == 0 and out[2, 2] == 0
    assert kp[0, 0] == 0.0  # input untouched
    people = np.stack([coco_person(), np.zeros((17, 3))])
    np.testing.assert_array_equal(is_empty(people), [False, True])
    box = bounding_box(people)
    np.testing.assert_allclose(box[0], [60, 45, 140, 330])
    assert np.isnan(box[1]).all()
