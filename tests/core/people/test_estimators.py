from pathlib import Path

import cv2
import numpy as np
import pytest

from cellkit.core.people.estimators import BlazePose, EstimatorError, MoveNet, blazepose_anchors, make_session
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
