from pathlib import Path

import cv2
import numpy as np
import pytest

from cellkit.core.people.estimators import (BlazePose, EstimatorError, MoveNet, blazepose_anchors, crop_box, detect_tracked,
                                          make_session)
from cellkit.core.people.keypoints import to_coco17
from cellkit.core.people.pck import head_length, pckh

SAMPLE = Path(__file__).resolve().parents[3] / "sample_data"
MODELS = SAMPLE / "models"


@pytest.fixture(scope="module")
def movenet():
    return MoveNet((MODELS / "movenet_multipose_lightning_fp16.onnx").read_bytes())


@pytest.fixture(scope="module")
def blazepose():
    return BlazePose((MODELS / "pose_detection_fp16.onnx").read_bytes(),
                     (MODELS / "pose_landmark_full_fp16.onnx").read_bytes())


@pytest.fixture(scope="module")
def frames():
    """First frame of each Pose2Sim camera with the OpenPose (BODY_25B) detections shipped beside it."""
    from cellkit.io.people.keypoints import read_openpose_json

    out = []
    for cam in ("cam01", "cam02", "cam03", "cam04"):
        ok, bgr = cv2.VideoCapture(str(SAMPLE / "pose2sim_trial" / "videos" / f"{cam}.mp4")).read()
        assert ok
        ref = read_openpose_json(SAMPLE / "pose2sim_trial" / "pose-associated" / f"{cam}_json" / f"{cam}.0000.json")[0]
        out.append((cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), ref))
    return out


def test_movenet_preprocess_keeps_aspect_and_pads_to_32(movenet):
    batch, scale = movenet.preprocess(np.zeros((1920, 1080, 3), np.uint8))
    assert batch.shape == (1, 256, 160, 3) and scale == pytest.approx(256 / 1920)


def test_movenet_postprocess_maps_back_to_pixels(movenet):
    out = np.zeros((1, 6, 56))
    out[0, 0, 55] = 0.9
    out[0, 0, 0:3] = [0.5, 0.25, 0.8]      # nose: y, x, score normalised to the padded input
    out[0, 1, 55] = 0.1                    # below the person threshold
    det = movenet.postprocess(out, (256, 160), 256 / 1920)
    assert det.keypoints.shape == (1, 17, 3)
    np.testing.assert_allclose(det.keypoints[0, 0], [0.25 * 160 * 7.5, 0.5 * 256 * 7.5, 0.8])


def test_estimators_agree_with_openpose_on_real_frames(movenet, blazepose, frames):
    """MoveNet and BlazePose find the person where OpenPose did (PCKh@0.5 against OpenPose's joints)."""
    for estimator in (movenet, blazepose):
        preds, refs = [], []
        for rgb, ref in frames:
            det = estimator(rgb)
            assert len(det.keypoints) >= 1
            preds.append(to_coco17(det.keypoints[0], det.schema))
            refs.append(to_coco17(ref, "body25b"))
        heads = head_length(np.stack([f[1] for f in frames]), "body25b")
        assert pckh(np.stack(preds), np.stack(refs), heads, 0.5) > 0.8
        median = np.nanmedian(np.linalg.norm(np.stack(preds)[..., :2] - np.stack(refs)[..., :2], axis=-1))
        assert median < 30.0       # px on 1080 x 1920 frames, person ~1200 px tall


def test_blazepose_anchors_and_roi_transform():
    anchors = blazepose_anchors()
    assert anchors.shape == (2254, 2)
    np.testing.assert_allclose(anchors[0], [0.5 / 28, 0.5 / 28])
    np.testing.assert_allclose(anchors[-1], [6.5 / 7, 6.5 / 7])
    M = BlazePose.roi_transform(np.array([100.0, 200.0, 50.0, np.pi / 2]))
    np.testing.assert_allclose(M @ [100, 200, 1], [128, 128], atol=1e-4)
    np.testing.assert_allclose(M @ [100, 225, 1], [256, 128], atol=1e-4)  # rotated by 90 degrees


def test_pckh_formula():
    truth = np.array([[[0, 0, 1], [10, 0, 1], [20, 0, 0]]], dtype=float)
    pred = np.array([[[1, 0], [15, 0], [20, 0]]], dtype=float)
    assert pckh(pred, truth, np.array([10.0]), 0.2) == pytest.approx(0.5)   # 1 < 2 yes, 5 < 2 no, third not counted
    assert pckh(pred, truth, np.array([30.0]), 0.2) == pytest.approx(1.0)


def test_bad_models_and_images(movenet):
    with pytest.raises(EstimatorError, match="not an ONNX model"):
        make_session(b"this is not a model")
    with pytest.raises(EstimatorError, match="not MoveNet"):
        MoveNet(movenet.session.__class__((MODELS / "pose_detection_fp16.onnx").read_bytes(),
                                          providers=["CPUExecutionProvider"]))
    with pytest.raises(EstimatorError, match="RGB uint8"):
        movenet(np.zeros((64, 64), np.uint8))
    with pytest.raises(EstimatorError, match="multiple of 32"):
        MoveNet(movenet.session, input_size=250)


def clip(cam: str, n: int = 10) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(SAMPLE / "pose2sim_trial" / "videos" / f"{cam}.mp4"))
    out = []
    for _ in range(n):
        ok, bgr = capture.read()
        assert ok
        out.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    return out


def test_crop_box_widens_clips_and_gives_up():
    person = np.zeros((17, 3))
    person[:5] = [[100, 100, 0.9], [140, 100, 0.9], [120, 300, 0.9], [110, 200, 0.9], [130, 250, 0.9]]
    # joints' box 100..140 x 100..300: longer side 200, margin 0.3 -> 60 px on every side;
    # width 40 + 120 = 160 < 0.6 x 320 = 192 -> widened to 192 about the centre x = 120
    np.testing.assert_array_equal(crop_box(person, (1000, 1000)), [24, 40, 216, 360])
    np.testing.assert_array_equal(crop_box(person, (330, 200)), [24, 40, 200, 330])     # clipped to the image
    low = person.copy()
    low[3:, 2] = 0.1                                 # only 3 confident joints
    assert crop_box(low, (1000, 1000)) is None
    nan = person.copy()
    nan[3:, :2] = np.nan
    assert crop_box(nan, (1000, 1000)) is None


def test_crop_maps_back_to_image_pixels_exactly(movenet):
    """A crop's keypoints are the cropped image's plus the box corner, to the last bit, wherever the crop is."""
    rgb = clip("cam01", 1)[0]
    small = cv2.resize(rgb, (270, 480), interpolation=cv2.INTER_AREA)
    found = []
    for x, y in ((0, 0), (333, 17), (901, 500)):
        image = np.zeros((1080, 1280, 3), np.uint8)
        image[y:y + 480, x:x + 270] = small
        box = np.array([x, y, x + 270, y + 480])
        det = movenet(image, box, 192)
        alone = movenet(small.copy(), input_size=192)
        assert len(det.keypoints) >= 1
        np.testing.assert_array_equal(det.keypoints - [x, y, 0], alone.keypoints)
        np.testing.assert_array_equal(det.scores, alone.scores)
        found.append(det.keypoints[0, :, :2] - [x, y])
    np.testing.assert_allclose(found[1], found[0], atol=1e-9)
    np.testing.assert_allclose(found[2], found[0], atol=1e-9)
    with pytest.raises(EstimatorError, match="not inside"):
        movenet(rgb, np.array([-1, 0, 100, 100]))


def test_crop_at_the_whole_images_scale_by_default(movenet):
    """Without an input size a crop gets the scale the whole image would: a crop that is the whole image agrees."""
    rgb = clip("cam03", 1)[0]
    whole = movenet(rgb)
    same = movenet(rgb, np.array([0, 0, rgb.shape[1], rgb.shape[0]]))
    np.testing.assert_array_equal(same.keypoints, whole.keypoints)


def test_tracked_operator_agrees_with_the_whole_view(movenet):
    """On real Pose2Sim clips the crop path finds the operator within a few px of the whole-view path."""
    for cam in ("cam01", "cam04"):
        previous, dist = None, []
        for rgb in clip(cam):
            reference = movenet(rgb).keypoints[0]
            det, previous = detect_tracked(movenet, rgb, previous, crop_size=192)
            assert previous is not None and len(det.keypoints) >= 1
            ok = (reference[:, 2] > 0.3) & (previous[:, 2] > 0.3)
            assert ok.sum() >= 12
            dist.append(np.linalg.norm(reference[ok, :2] - previous[ok, :2], axis=1))
        dist = np.concatenate(dist)
        # person ~1200 px tall on 1080 x 1920 frames; measured medians 6.4 (cam01) and 8.3 px (cam04)
        assert np.median(dist) < 15.0 and np.percentile(dist, 90) < 35.0


def test_tracking_falls_back_to_the_whole_view_when_the_crop_is_empty(movenet):
    rgb = clip("cam02", 1)[0]
    reference = movenet(rgb).keypoints[0]
    far = np.zeros((17, 3))                           # an "operator" in the top left corner, where nobody is
    far[:, :2] = np.random.default_rng(0).uniform(0, 60, (17, 2))
    far[:, 2] = 0.9
    assert crop_box(far, rgb.shape)[2] < 200
    det, operator = detect_tracked(movenet, rgb, far, crop_size=192)
    np.testing.assert_array_equal(operator, reference)   # searched again in the whole image
    _, first = detect_tracked(movenet, rgb, None)
    np.testing.assert_array_equal(first, reference)


def test_int8_model_agrees_with_the_float_model():
    """The int8-backbone MoveNet: keypoints within a few px of the fp16 model's, and still on OpenPose's joints."""
    fp16 = MoveNet((MODELS / "movenet_multipose_lightning_fp16.onnx").read_bytes())
    int8 = MoveNet((MODELS / "movenet_multipose_lightning_int8.onnx").read_bytes())
    from cellkit.io.people.keypoints import read_openpose_json

    dist, preds, refs, raw = [], [], [], []
    for cam in ("cam01", "cam02", "cam03", "cam04"):
        rgb = clip(cam, 1)[0]
        a, b = fp16(rgb).keypoints[0], int8(rgb).keypoints[0]
        dist.append(np.linalg.norm(a[:, :2] - b[:, :2], axis=1))
        ref = read_openpose_json(SAMPLE / "pose2sim_trial" / "pose-associated" / f"{cam}_json" / f"{cam}.0000.json")[0]
        preds.append(b)
        refs.append(to_coco17(ref, "body25b"))
        raw.append(ref)
    dist = np.concatenate(dist)
    assert np.median(dist) < 8.0 and dist.max() < 60.0      # measured: median 3.7 px, max 33 px
    assert pckh(np.stack(preds), np.stack(refs), head_length(np.stack(raw), "body25b"), 0.5) > 0.9
