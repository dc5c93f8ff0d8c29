"""2-D pose estimators running ONNX models with onnxruntime on the CPU: MoveNet MultiPose and BlazePose.

Images are RGB uint8 arrays (H, W, 3); keypoints come back in that image's pixels (x, y) with a
confidence, in the model's schema (MoveNet: COCO-17, BlazePose: MediaPipe-33). The sessions are
built from model bytes (``cellkit.io.people.models`` reads the files) or passed in ready-made.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cellkit.core.errors import CellkitError
from cellkit.core.people.keypoints import COCO17, MEDIAPIPE33, Schema
from cellkit.core.people.operator import select_operator


class EstimatorError(CellkitError):
    """A pose model does not have the tensors an estimator expects, or an image is unusable."""


def make_session(model, threads: int = 1):
    """An onnxruntime CPU session from model bytes, or ``model`` itself when it already is a session."""
    import onnxruntime as ort

    if isinstance(model, ort.InferenceSession):
        return model
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    try:
        return ort.InferenceSession(bytes(model), options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime's own exception types
        raise EstimatorError(f"not an ONNX model onnxruntime can load: {str(exc).splitlines()[0][:200]}") from None


def _require(session, inputs: set[str], what: str) -> None:
    names = {i.name for i in session.get_inputs()}
    if not inputs <= names:
        raise EstimatorError(f"this ONNX model is not {what}: it has inputs {sorted(names)}, expected {sorted(inputs)}")


def _check_image(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or min(image.shape[:2]) < 8:
        raise EstimatorError(f"expected an RGB uint8 image (H, W, 3), got {image.dtype} {image.shape}")
    return image


@dataclass(frozen=True)
class Detections:
    """People found in one image.

    Parameters
    ----------
    keypoints : ndarray (n_people, n_joints, 3)
        x px, y px, confidence in [0, 1].
    scores : ndarray (n_people,)
        Person scores.
    schema : Schema
    """

    keypoints: np.ndarray
    scores: np.ndarray
    schema: Schema


class MoveNet:
    """MoveNet MultiPose Lightning: up to six people, COCO-17, no separate detector.

    Parameters
    ----------
    model : bytes or onnxruntime.InferenceSession
    input_size : int
        Longer image side fed to the network (256; 512 finds smaller people). A multiple of 32.
    min_person_score : float
        People below this score are dropped.
    threads : int
    """

    schema = COCO17
    input_name = "serving_default_input:0"

    def __init__(self, model, input_size: int = 256, min_person_score: float = 0.2, threads: int = 1):
        if input_size % 32:
            raise EstimatorError(f"MoveNet's input size must be a multiple of 32, got {input_size}")
        self.session = make_session(model, threads)
        _require(self.session, {self.input_name}, "MoveNet MultiPose (input 'serving_default_input:0')")
        self.input_size = input_size
        self.min_person_score = min_person_score

    def preprocess(self, image: np.ndarray, input_size: int | None = None) -> tuple[np.ndarray, float]:
        """Resize the longer side to ``input_size`` (default: the estimator's), pad bottom/right to multiples of 32.

        Returns ((1, h, w, 3) uint8, scale = network px per image px).
        """
        image = _check_image(image)
        size = self.input_size if input_size is None else input_size
        h, w = image.shape[:2]
        scale = size / max(h, w)
        nh, nw = max(1, round(h * scale)), max(1, round(w * scale))
        resized = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
        ph, pw = -(-nh // 32) * 32, -(-nw // 32) * 32
        padded = np.zeros((ph, pw, 3), dtype=np.uint8)
        padded[:nh, :nw] = resized
        return padded[None], scale

    def postprocess(self, output: np.ndarray, padded_shape: tuple[int, int], scale: float) -> Detections:
        """Rows of (1, 6, 56) -> people in original pixels."""
        rows = np.asarray(output, dtype=np.float64).reshape(-1, 56)
        rows = rows[rows[:, 55] > self.min_person_score]
        ph, pw = padded_shape
        kp = rows[:, :51].reshape(-1, 17, 3)
        # the pixel-centre convention: normalised 0..1 spans the padded input's width in pixels
        x = kp[..., 1] * pw / scale
        y = kp[..., 0] * ph / scale
        people = np.stack([x, y, kp[..., 2]], axis=-1)
        order = np.argsort(-rows[:, 55])
        return Detections(people[order], rows[order, 55], COCO17)

    def __call__(self, image: np.ndarray, box: np.ndarray | None = None, input_size: int | None = None) -> Detections:
        """Detect the people in one RGB image, or only inside ``box``.

        Parameters
        ----------
        image : ndarray (H, W, 3) uint8
        box : ndarray (4,) int, optional
            x0, y0, x1, y1 px (end exclusive, inside the image, see `crop_box`): only this part is fed to
            the network; keypoints still come back in ``image``'s pixels.
        input_size : int, optional
            Longer side (px) of the image or crop fed to the network for this call. Default: the
            estimator's for a whole image; for a crop, the same scale as the whole image would get (the
            person is seen at the same resolution, only fewer pixels around them are processed).
        """
        image = _check_image(image)
        x0 = y0 = 0
        if box is not None:
            x0, y0, x1, y1 = (int(v) for v in box)
            if not (0 <= x0 < x1 <= image.shape[1] and 0 <= y0 < y1 <= image.shape[0]):
                raise EstimatorError(f"crop box {[x0, y0, x1, y1]} is not inside the {image.shape[1]} x {image.shape[0]} image")
            if input_size is None:
                input_size = max(32, round(max(x1 - x0, y1 - y0) * self.input_size / max(image.shape[:2])))
            image = image[y0:y1, x0:x1]
        batch, scale = self.preprocess(image, input_size)
        output = self.session.run(None, {self.input_name: batch})[0]
        det = self.postprocess(output, batch.shape[1:3], scale)
        if box is not None:
            det = Detections(det.keypoints + np.array([x0, y0, 0.0]), det.scores, det.schema)
        return det


def crop_box(person: np.ndarray, image_shape: tuple[int, ...], margin: float = 0.3, min_confidence: float = 0.2,
             min_joints: int = 5, min_aspect: float = 0.6) -> np.ndarray | None:
    """The box to search for a person in the next frame: their confident joints' box, widened.

    Parameters
    ----------
    person : ndarray (n_joints, 3)
        x px, y px, confidence (NaN or confidence 0 = missing).
    image_shape : tuple
        (H, W, ...) of the image the box must fit in.
    margin : float
        Added on every side, as a share of the joints' box's longer side (room for the head above the
        nose, the feet below the ankles and the motion until the next frame).
    min_confidence : float
    min_joints : int
        Fewer confident joints than this: None (search the whole image).
    min_aspect : float
        The shorter side is widened to at least this share of the longer one (arms that swing out).

    Returns
    -------
    ndarray (4,) int or None
        x0, y0, x1, y1 px, end exclusive, clipped to the image.
    """
    person = np.asarray(person, dtype=np.float64)
    ok = np.isfinite(person[:, :2]).all(axis=1) & (np.nan_to_num(person[:, 2]) > min_confidence)
    if ok.sum() < min_joints:
        return None
    lo, hi = person[ok, :2].min(axis=0), person[ok, :2].max(axis=0)
    centre, half = (lo + hi) / 2, (hi - lo) / 2 + margin * (hi - lo).max()
    half = np.maximum(half, min_aspect * half.max())
    h, w = image_shape[:2]
    x0, y0 = np.floor(np.maximum(centre - half, 0)).astype(int)
    x1, y1 = np.ceil(np.minimum(centre + half, [w, h])).astype(int)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None
    return np.array([x0, y0, x1, y1])


def detect_tracked(estimator: MoveNet, image: np.ndarray, previous: np.ndarray | None, crop_size: int | None = None,
                   rule: str = "largest", **box_options) -> tuple[Detections, np.ndarray | None]:
    """People near where the operator was in the previous frame, else in the whole image.

    Parameters
    ----------
    estimator : MoveNet
    image : ndarray (H, W, 3) uint8
    previous : ndarray (n_joints, 3) or None
        The operator's keypoints in the previous frame (image px), None on a first frame.
    crop_size : int, optional
        Longer side (px) of the crop fed to the network; default: the whole image's scale (see `MoveNet`).
    rule : str
        How the operator is picked among the people found (`select_operator`).
    box_options
        Passed to `crop_box`.

    Returns
    -------
    detections : Detections
        Only the people inside the crop when one was used (a bystander outside it is not reported).
    operator : ndarray (n_joints, 3) or None
        The operator's keypoints, to pass as ``previous`` with the next frame.
    """
    box = None if previous is None else crop_box(previous, image.shape, **box_options)
    det = estimator(image) if box is None else estimator(image, box, crop_size)
    operator = _operator(det, rule)
    if box is not None and (operator is None or crop_box(operator, image.shape, **box_options) is None):
        det = estimator(image)                            # lost in the crop: the whole image again
        operator = _operator(det, rule)
    return det, operator


def _operator(det: Detections, rule: str) -> np.ndarray | None:
    index = select_operator(det.keypoints, rule) if len(det.keypoints) else -1
    return det.keypoints[index] if index >= 0 else None


def blazepose_anchors() -> np.ndarray:
    """SSD anchor centres (2254, 2) in [0, 1] of BlazePose's detector: strides 8/16/32, 2/2/6 anchors per cell."""
    centres = []
    for stride, per_cell in ((8, 2), (16, 2), (32, 6)):
        fm = 224 // stride
        ys, xs = np.meshgrid(np.arange(fm), np.arange(fm), indexing="ij")
        cell = np.stack([(xs.ravel() + 0.5) / fm, (ys.ravel() + 0.5) / fm], axis=1)
        centres.append(np.repeat(cell, per_cell, axis=0))
    return np.concatenate(centres)


def _nms(boxes: np.ndarray, scores: np.ndarray, iou: float) -> list[int]:
    """Greedy non-maximum suppression on (n, 4) x0, y0, x1, y1 boxes."""
    keep, order = [], list(np.argsort(-scores))
    while order:
        i = order.pop(0)
        keep.append(i)
        rest = np.array(order, dtype=int)
        if not len(rest):
            break
        x0 = np.maximum(boxes[i, 0], boxes[rest, 0])
        y0 = np.maximum(boxes[i, 1], boxes[rest, 1])
        x1 = np.minimum(boxes[i, 2], boxes[rest, 2])
        y1 = np.minimum(boxes[i, 3], boxes[rest, 3])
        inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
        area = lambda b: (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])  # noqa: E731
        overlap = inter / np.maximum(area(boxes[i]) + area(boxes[rest]) - inter, 1e-9)
        order = [int(j) for j, o in zip(rest, overlap) if o < iou]
    return keep


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.clip(x, -80.0, 80.0)))


class BlazePose:
    """MediaPipe BlazePose in two stages: the person detector, then the GHUM full landmark model per ROI.

    Parameters
    ----------
    detector, landmarks : bytes or onnxruntime.InferenceSession
        ``pose_detection`` and ``pose_landmark_full``.
    max_people : int
        Landmarks are run on at most this many detections (best first).
    min_detection_score : float
    threads : int
    """

    schema = MEDIAPIPE33

    def __init__(self, detector, landmarks, max_people: int = 1, min_detection_score: float = 0.5, threads: int = 1):
        self.detector = make_session(detector, threads)
        self.landmarks = make_session(landmarks, threads)
        for session, what, shape in ((self.detector, "the BlazePose detector", [1, 224, 224, 3]),
                                     (self.landmarks, "the BlazePose landmark model", [1, 256, 256, 3])):
            inputs = session.get_inputs()
            if len(inputs) != 1 or list(inputs[0].shape) != shape:
                raise EstimatorError(f"this ONNX model is not {what}: input {[(i.name, i.shape) for i in inputs]}, "
                                     f"expected one input of shape {shape}")
        self.max_people = max_people
        self.min_detection_score = min_detection_score
        self._anchors = blazepose_anchors()

    def detect(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Person ROIs: (n, 4) centre x, centre y px, side px, rotation rad; and their scores (n,)."""
        image = _check_image(image)
        h, w = image.shape[:2]
        scale = 224 / max(h, w)
        nh, nw = round(h * scale), round(w * scale)
        top, left = (224 - nh) // 2, (224 - nw) // 2
        box = np.zeros((224, 224, 3), dtype=np.float32)
        box[top:top + nh, left:left + nw] = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA)
        raw, logits = self.detector.run(None, {self.detector.get_inputs()[0].name: (box / 127.5 - 1.0)[None]})
        raw, scores = raw[0].astype(np.float64), _sigmoid(logits[0, :, 0])
        ok = np.flatnonzero(scores > self.min_detection_score)
        if not len(ok):
            return np.zeros((0, 4)), np.zeros(0)
        raw, scores, anchors = raw[ok], scores[ok], self._anchors[ok]
        cx, cy = raw[:, 0] / 224 + anchors[:, 0], raw[:, 1] / 224 + anchors[:, 1]
        bw, bh = raw[:, 2] / 224, raw[:, 3] / 224
        keep = _nms(np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], 1), scores, 0.3)[: self.max_people]
        # keypoints 0 (hip centre) and 1 (scale and rotation), letterbox [0, 1] -> image pixels
        kx = (raw[keep][:, [4, 6]] / 224 + anchors[keep][:, :1]) * 224
        ky = (raw[keep][:, [5, 7]] / 224 + anchors[keep][:, 1:]) * 224
        kx, ky = (kx - left) / scale, (ky - top) / scale
        side = 2.0 * 1.25 * np.hypot(kx[:, 1] - kx[:, 0], ky[:, 1] - ky[:, 0])
        rotation = np.pi / 2 - np.arctan2(-(ky[:, 1] - ky[:, 0]), kx[:, 1] - kx[:, 0])
        rotation = (rotation + np.pi) % (2 * np.pi) - np.pi
        return np.stack([kx[:, 0], ky[:, 0], side, rotation], 1), scores[keep]

    @staticmethod
    def roi_transform(roi: np.ndarray, size: int = 256) -> np.ndarray:
        """2 x 3 affine map from image pixels to the upright ROI crop (size x size)."""
        cx, cy, side, rot = roi
        c, s = np.cos(rot), np.sin(rot)
        # crop axes in the image: x along (c, s), y along (-s, c); crop centre at (size / 2, size / 2)
        src = np.array([[cx, cy], [cx + c * side / 2, cy + s * side / 2], [cx - s * side / 2, cy + c * side / 2]])
        dst = np.array([[size / 2, size / 2], [size, size / 2], [size / 2, size]])
        return cv2.getAffineTransform(src.astype(np.float32), dst.astype(np.float32))

    def __call__(self, image: np.ndarray) -> Detections:
        """Detect people and their 33 landmarks in one RGB image."""
        image = _check_image(image)
        rois, det_scores = self.detect(image)
        people, scores = [], []
        for roi, det_score in zip(rois, det_scores):
            M = self.roi_transform(roi)
            crop = cv2.warpAffine(image, M, (256, 256), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            out = self.landmarks.run(None, {self.landmarks.get_inputs()[0].name: (crop.astype(np.float32) / 255.0)[None]})
            lm = out[0].reshape(-1, 5)[:33].astype(np.float64)
            presence = float(_sigmoid(out[1].ravel()[0]))
            inv = cv2.invertAffineTransform(M)
            xy = lm[:, :2] @ inv[:, :2].T + inv[:, 2]
            conf = _sigmoid(lm[:, 3]) * _sigmoid(lm[:, 4])
            people.append(np.column_stack([xy, conf]))
            scores.append(presence * det_score)
        if not people:
            return Detections(np.zeros((0, 33, 3)), np.zeros(0), MEDIAPIPE33)
        return Detections(np.stack(people), np.array(scores), MEDIAPIPE33)
