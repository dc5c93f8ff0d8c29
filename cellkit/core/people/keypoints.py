"""Keypoint schemas (OpenPose-18, COCO-17, BODY_25, BODY_25B, MediaPipe-33) and the mappings between them.

A skeleton array is shaped (..., n_joints, 3): pixel x, pixel y and a confidence in [0, 1]. A missing
joint has confidence 0 and x = y = NaN (files use OpenPose's (0, 0, 0); `cellkit.io.people.keypoints`
converts at the boundary).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from cellkit.core.errors import CellkitError


class SchemaError(CellkitError):
    """A keypoint array does not match any known schema, or the schema is ambiguous."""


@dataclass(frozen=True)
class Schema:
    """A named list of joints and the bones that join them.

    Parameters
    ----------
    name : str
    joints : tuple of str
    bones : tuple of (int, int)
        Joint index pairs, used for drawing and bone-length terms.
    """

    name: str
    joints: tuple[str, ...]
    bones: tuple[tuple[int, int], ...] = ()

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    def index(self, joint: str) -> int:
        """Position of ``joint``; KeyError listing the joints otherwise."""
        try:
            return self.joints.index(joint)
        except ValueError:
            raise KeyError(f"no joint {joint!r} in {self.name} ({', '.join(self.joints)})") from None


COCO17 = Schema(
    "coco17",
    ("nose", "l_eye", "r_eye", "l_ear", "r_ear", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow",
     "l_wrist", "r_wrist", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle"),
    ((5, 7), (7, 9), (6, 8), (8, 10), (5, 6), (5, 11), (6, 12), (11, 12), (11, 13), (13, 15), (12, 14),
     (14, 16), (0, 1), (0, 2), (1, 3), (2, 4)),
)

# The OpenPose COCO-18 order: COCO-17 re-ordered with a neck at index 1.
OPENPOSE18 = Schema(
    "openpose18",
    ("nose", "neck", "r_shoulder", "r_elbow", "r_wrist", "l_shoulder", "l_elbow", "l_wrist", "r_hip",
     "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle", "r_eye", "l_eye", "r_ear", "l_ear"),
    ((1, 2), (2, 3), (3, 4), (1, 5), (5, 6), (6, 7), (1, 8), (8, 9), (9, 10), (1, 11), (11, 12), (12, 13),
     (1, 0), (0, 14), (14, 16), (0, 15), (15, 17)),
)

BODY25 = Schema(
    "body25",
    ("nose", "neck", "r_shoulder", "r_elbow", "r_wrist", "l_shoulder", "l_elbow", "l_wrist", "mid_hip",
     "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle", "r_eye", "l_eye", "r_ear", "l_ear",
     "l_big_toe", "l_small_toe", "l_heel", "r_big_toe", "r_small_toe", "r_heel"),
    ((1, 2), (2, 3), (3, 4), (1, 5), (5, 6), (6, 7), (1, 8), (8, 9), (9, 10), (10, 11), (8, 12), (12, 13),
     (13, 14), (1, 0), (0, 15), (15, 17), (0, 16), (16, 18), (14, 19), (19, 20), (14, 21), (11, 22),
     (22, 23), (11, 24)),
)

# Pose2Sim's BODY_25B: COCO-17 first, then neck, head and the feet.
BODY25B = Schema(
    "body25b",
    COCO17.joints + ("neck", "head", "l_big_toe", "l_small_toe", "l_heel", "r_big_toe", "r_small_toe",
                     "r_heel"),
    COCO17.bones + ((17, 5), (17, 6), (17, 18), (15, 19), (19, 20), (15, 21), (16, 22), (22, 23), (16, 24)),
)

MEDIAPIPE33 = Schema(
    "mediapipe33",
    ("nose", "l_eye_inner", "l_eye", "l_eye_outer", "r_eye_inner", "r_eye", "r_eye_outer", "l_ear",
     "r_ear", "mouth_left", "mouth_right", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist",
     "r_wrist", "l_pinky", "r_pinky", "l_index", "r_index", "l_thumb", "r_thumb", "l_hip", "r_hip",
     "l_knee", "r_knee", "l_ankle", "r_ankle", "l_heel", "r_heel", "l_foot_index", "r_foot_index"),
    ((11, 13), (13, 15), (12, 14), (14, 16), (11, 12), (11, 23), (12, 24), (23, 24), (23, 25), (25, 27),
     (24, 26), (26, 28), (27, 29), (29, 31), (28, 30), (30, 32), (0, 2), (0, 5), (2, 7), (5, 8)),
)

SCHEMAS = {s.name: s for s in (OPENPOSE18, COCO17, BODY25, BODY25B, MEDIAPIPE33)}


def schema_named(name: str) -> Schema:
    """The schema called ``name`` (case-insensitive; ``body_25`` and ``body25`` both work)."""
    key = name.lower().replace("_", "").replace("-", "")
    if key not in SCHEMAS:
        raise SchemaError(f"unknown keypoint schema {name!r}; known: {', '.join(SCHEMAS)}")
    return SCHEMAS[key]


def _neck_fit(kp: np.ndarray, neck: int, a: int, b: int) -> float:
    """Median distance of joint ``neck`` from the midpoint of ``a`` and ``b``, relative to |a - b|."""
    mid = 0.5 * (kp[..., a, :2] + kp[..., b, :2])
    span = np.linalg.norm(kp[..., a, :2] - kp[..., b, :2], axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.linalg.norm(kp[..., neck, :2] - mid, axis=-1) / span
    rel = rel[np.isfinite(rel)]
    return float(np.median(rel)) if rel.size else float("nan")


def detect_schema(keypoints: np.ndarray) -> Schema:
    """Guess the schema of skeletons from their joint count (and geometry for the two 25-joint ones).

    Parameters
    ----------
    keypoints : ndarray, shape (..., n_joints, 3)

    Returns
    -------
    Schema
        17 -> COCO-17, 18 -> OpenPose-18, 33 -> MediaPipe-33; 25 -> BODY_25 when joint 1 sits at the
        shoulders' midpoint (its neck), BODY_25B when joint 17 does.

    Raises
    ------
    SchemaError
        Unknown joint count, or 25 joints whose geometry does not tell the two orders apart.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    n = kp.shape[-2] if kp.ndim >= 2 else -1
    by_count = {17: COCO17, 18: OPENPOSE18, 33: MEDIAPIPE33}
    if n in by_count:
        return by_count[n]
    if n != 25:
        raise SchemaError(f"{n} keypoints per person match no known schema (17, 18, 25 or 33 expected)")
    fit_25 = _neck_fit(kp, 1, 2, 5)
    fit_25b = _neck_fit(kp, 17, 5, 6)
    if np.isfinite(fit_25b) and (not np.isfinite(fit_25) or fit_25b < fit_25):
        return BODY25B
    if np.isfinite(fit_25):
        return BODY25
    raise SchemaError("25 keypoints per person but no neck and shoulders to tell BODY_25 from BODY_25B; "
                      "name the schema (--schema body25 or body25b)")


def _mapping_to_openpose18(schema: Schema) -> list[int | None]:
    """Source index of every OpenPose-18 joint (None for a neck computed from the shoulders)."""
    return [schema.joints.index(j) if j in schema.joints else None for j in OPENPOSE18.joints]


def to_openpose18(keypoints: np.ndarray, schema: Schema | str | None = None) -> np.ndarray:
    """Convert skeletons of any known schema to OpenPose-18 (the view-selection features' schema).

    Parameters
    ----------
    keypoints : ndarray, shape (..., n_joints, 3)
        x px, y px, confidence; NaN or a confidence of 0 marks a missing joint.
    schema : Schema, str or None
        The input's schema; detected with `detect_schema` when None.

    Returns
    -------
    ndarray, shape (..., 18, 3)
        When the input has no neck, the neck is the shoulders' midpoint with the lower of their two
        confidences (missing when either shoulder is missing).
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    schema = detect_schema(kp) if schema is None else (schema_named(schema) if isinstance(schema, str) else schema)
    if kp.shape[-2] != schema.n_joints:
        raise SchemaError(f"{schema.name} has {schema.n_joints} joints but the array has {kp.shape[-2]}")
    kp = normalise_missing(kp)
    mapping = _mapping_to_openpose18(schema)
    out = np.full(kp.shape[:-2] + (18, 3), np.nan)
    out[..., 2] = 0.0
    for dst, src in enumerate(mapping):
        if src is not None:
            out[..., dst, :] = kp[..., src, :]
    if mapping[1] is None:
        ls, rs = kp[..., schema.index("l_shoulder"), :], kp[..., schema.index("r_shoulder"), :]
        out[..., 1, :2] = 0.5 * (ls[..., :2] + rs[..., :2])
        out[..., 1, 2] = np.minimum(ls[..., 2], rs[..., 2])
    return normalise_missing(out)


def to_coco17(keypoints: np.ndarray, schema: Schema | str | None = None) -> np.ndarray:
    """Convert skeletons of any known schema to COCO-17, shape (..., 17, 3) (MoveNet's order)."""
    kp = np.asarray(keypoints, dtype=np.float64)
    schema = detect_schema(kp) if schema is None else (schema_named(schema) if isinstance(schema, str) else schema)
    idx = [schema.index(j) for j in COCO17.joints]
    return normalise_missing(kp[..., idx, :])


def normalise_missing(keypoints: np.ndarray) -> np.ndarray:
    """Return a copy where every missing joint (NaN coordinate or confidence <= 0) is (NaN, NaN, 0)."""
    kp = np.array(keypoints, dtype=np.float64, copy=True)
    missing = ~np.isfinite(kp[..., :2]).all(axis=-1) | ~(kp[..., 2] > 0)
    kp[missing] = (np.nan, np.nan, 0.0)
    return kp


def is_empty(keypoints: np.ndarray) -> np.ndarray:
    """True for skeletons with no joint present (e.g. a person of all-zero joints), shape (...)."""
    kp = normalise_missing(keypoints)
    return ~(kp[..., 2] > 0).any(axis=-1)


def bounding_box(keypoints: np.ndarray, min_confidence: float = 0.0) -> np.ndarray:
    """Box of the present joints, shape (..., 4) = x_min, y_min, x_max, y_max px (NaN when empty)."""
    kp = normalise_missing(keypoints)
    present = kp[..., 2] > min_confidence
    x = np.where(present, kp[..., 0], np.nan)
    y = np.where(present, kp[..., 1], np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows give NaN, as documented
        return np.stack([np.nanmin(x, -1), np.nanmin(y, -1), np.nanmax(x, -1), np.nanmax(y, -1)], axis=-1)


def left_right_pairs(schema: Schema) -> tuple[tuple[int, int], ...]:
    """Index pairs (left, right) of the schema's mirrored joints (``l_x``/``r_x``, ``x_left``/``x_right``).

    A 2-D pose model confuses the two sides of a body (most often seen from behind or in profile); these
    are the joints a swap exchanges.
    """
    pairs = []
    for i, name in enumerate(schema.joints):
        mirror = ("r_" + name[2:] if name.startswith("l_") else
                  name[: -len("_left")] + "_right" if name.endswith("_left") else None)
        if mirror in schema.joints:
            pairs.append((i, schema.joints.index(mirror)))
    return tuple(pairs)


def swap_left_right(keypoints: np.ndarray, pairs, where: np.ndarray | None = None) -> np.ndarray:
    """A copy of skeletons (..., J, 3) with each (left, right) joint pair of ``pairs`` exchanged.

    Parameters
    ----------
    keypoints : ndarray (..., J, 3)
    pairs : sequence of (int, int)
        E.g. `left_right_pairs`.
    where : ndarray (...) or (..., P) bool, optional
        Skeletons (or skeletons and pairs) to swap; default every one.
    """
    kp = np.array(keypoints, dtype=np.float64, copy=True)
    pairs = np.asarray(pairs, dtype=int).reshape(-1, 2)
    if not len(pairs):
        return kp
    mask = np.ones(kp.shape[:-2] + (len(pairs),), bool) if where is None else np.asarray(where, bool)
    if mask.ndim == kp.ndim - 2:
        mask = np.broadcast_to(mask[..., None], mask.shape + (len(pairs),))
    left, right = kp[..., pairs[:, 0], :], kp[..., pairs[:, 1], :]
    kp[..., pairs[:, 0], :] = np.where(mask[..., None], right, left)
    kp[..., pairs[:, 1], :] = np.where(mask[..., None], left, right)
    return kp
