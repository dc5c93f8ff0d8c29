"""PCKh: the share of keypoints within a fraction of the head length of the truth (seed eq. 4.13)."""

from __future__ import annotations

import numpy as np

from cellkit.core.people.keypoints import Schema, normalise_missing, schema_named


def head_length(keypoints: np.ndarray, schema: Schema | str) -> np.ndarray:
    """Head length per skeleton, px, shape (...): neck -> head top where the schema has both (BODY_25B),
    else the ear-to-ear distance (COCO-17, OpenPose-18, MediaPipe-33). NaN when the joints are missing."""
    schema = schema_named(schema) if isinstance(schema, str) else schema
    kp = normalise_missing(keypoints)
    pair = ("neck", "head") if {"neck", "head"} <= set(schema.joints) else ("l_ear", "r_ear")
    a, b = (schema.index(j) for j in pair)
    return np.linalg.norm(kp[..., a, :2] - kp[..., b, :2], axis=-1)


def pckh(predicted: np.ndarray, truth: np.ndarray, head: np.ndarray, threshold: float = 0.2) -> float:
    """PCKh@threshold = (1/N) sum_j [ ||p_hat_j - p_j|| < threshold * head_len ] over the N true joints.

    Parameters
    ----------
    predicted, truth : ndarray (n_images, n_joints, 2 or 3)
        Same joint order; a missing prediction (NaN) counts as wrong, a missing true joint is not counted.
    head : ndarray (n_images,)
        Head length per image, px.
    threshold : float
    """
    pred = np.asarray(predicted, dtype=np.float64)[..., :2]
    true = np.asarray(truth, dtype=np.float64)
    has = np.isfinite(true[..., :2]).all(-1)
    if true.shape[-1] == 3:
        has &= true[..., 2] > 0
    head = np.asarray(head, dtype=np.float64)[:, None]
    has &= np.isfinite(head) & (head > 0)
    err = np.nan_to_num(np.linalg.norm(pred - true[..., :2], axis=-1), nan=np.inf)
    return float((err < threshold * head)[has].mean()) if has.any() else float("nan")
