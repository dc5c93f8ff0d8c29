"""Which detected person is the operator: the seed's lowest-neck rule, or the largest skeleton, tracked.

The seed (Section 4.2.3) keeps the person whose neck has the lowest y (highest in the image). In a
cell seen from above a far bystander stands higher in the image than the operator, so that rule
picks the bystander; the default here keeps the largest skeleton (the nearest person) and then
follows it from frame to frame.
"""

from __future__ import annotations

import numpy as np

from cellkit.core.people.keypoints import Schema, bounding_box, normalise_missing, schema_named, to_openpose18

RULES = ("largest", "lowest_neck")


# (joint a, joint b, bone length / body height) on OpenPose-18: a person's height from any visible bone
_BONES = ((1, 8, 0.29), (1, 11, 0.29), (2, 5, 0.23), (8, 11, 0.12), (2, 3, 0.186), (5, 6, 0.186),
          (3, 4, 0.146), (6, 7, 0.146), (8, 9, 0.245), (11, 12, 0.245), (9, 10, 0.24), (12, 13, 0.24))


def skeleton_size(people: np.ndarray, min_confidence: float = 0.1, schema: Schema | str | None = None) -> np.ndarray:
    """Apparent body height of each person, px, shape (n_people,) (0 when empty).

    The median over the visible bones of bone length / its share of the body height, so a person half
    hidden behind the table still measures full size; falls back to the box diagonal with no bone.
    """
    people = normalise_missing(people)
    is_op18 = people.shape[-2] == 18 and getattr(schema, "name", schema) in (None, "openpose18")
    op = people if is_op18 else to_openpose18(people, schema)
    ok = op[..., 2] > min_confidence
    estimates = []
    for a, b, share in _BONES:
        length = np.linalg.norm(op[..., a, :2] - op[..., b, :2], axis=-1) / share
        estimates.append(np.where(ok[..., a] & ok[..., b], length, np.nan))
    est = np.sort(np.stack(estimates, axis=-1), axis=-1)      # NaN sort last
    count = np.isfinite(est).sum(axis=-1)
    have = count > 0
    lo = np.take_along_axis(est, np.maximum((count - 1) // 2, 0)[..., None], -1)[..., 0]
    hi = np.take_along_axis(est, np.maximum(count // 2, 0)[..., None], -1)[..., 0]
    height = np.where(count % 2 == 1, lo, 0.5 * (lo + hi))   # the median of the finite estimates
    box = bounding_box(people, min_confidence)
    diag = np.hypot(box[..., 2] - box[..., 0], box[..., 3] - box[..., 1])
    size = np.where(have, height, diag)
    return np.where(np.isfinite(size), size, 0.0)


def select_operator(people: np.ndarray, rule: str = "largest", schema: Schema | str | None = None) -> int:
    """Index of the operator among one image's people, or -1 when there is nobody.

    Parameters
    ----------
    people : ndarray, shape (n_people, n_joints, 3)
    rule : {"largest", "lowest_neck"}
        ``largest``: the biggest skeleton (box diagonal of confident joints). ``lowest_neck``: the
        seed's rule, the smallest neck y (neck = the shoulders' midpoint when the schema has none).
    schema : Schema or str, optional
        Needed for ``lowest_neck`` when the joint count is ambiguous.
    """
    if rule not in RULES:
        raise ValueError(f"unknown operator rule {rule!r}; use one of {RULES}")
    people = normalise_missing(people)
    if people.ndim != 3 or len(people) == 0:
        return -1
    present = (people[..., 2] > 0).any(axis=-1)
    if not present.any():
        return -1
    if rule == "largest":
        return int(np.argmax(np.where(present, skeleton_size(people, schema=schema), -1.0)))
    neck_y = to_openpose18(people, schema)[:, 1, 1]
    if not np.isfinite(neck_y).any():
        return int(np.argmax(present))
    return int(np.nanargmin(neck_y))


def track_operator(frames: list[np.ndarray], rule: str = "largest", schema: Schema | str | None = None,
                   max_jump: float = 0.5) -> np.ndarray:
    """The operator's skeleton in every frame of one camera, kept on the same person across frames.

    Parameters
    ----------
    frames : list of ndarray, each (n_people, n_joints, 3)
        The people of each frame (n_people may be 0).
    rule : {"largest", "lowest_neck"}
        How to pick the operator when there is no track yet (first frame, or the track was lost).
        ``lowest_neck`` is applied frame by frame, untracked, exactly as in the seed.
    max_jump : float
        A person continues the track when its box centre moved less than ``max_jump`` times the
        track's size and its size changed by less than a factor of two; otherwise the rule picks again.

    Returns
    -------
    ndarray, shape (n_frames, n_joints, 3)
        (NaN, NaN, 0) in frames without anyone.
    """
    n_joints = next((p.shape[1] for p in frames if np.ndim(p) == 3 and len(p)), 0)
    out = np.full((len(frames), n_joints, 3), np.nan)
    out[..., 2] = 0.0
    counts = [len(p) if np.ndim(p) == 3 else 0 for p in frames]
    if not any(counts):
        return out
    # Everyone of every frame in one array: boxes and sizes in one vectorised pass, the loop stays scalar.
    everyone = normalise_missing(np.concatenate([np.asarray(p, dtype=np.float64) for p, n in zip(frames, counts) if n]))
    starts = np.r_[0, np.cumsum(counts)]
    tracked = rule == "largest"
    if tracked:
        boxes = bounding_box(everyone, 0.1)
        centers = 0.5 * (boxes[:, :2] + boxes[:, 2:])
        sizes = skeleton_size(everyone, schema=schema)
        present = (everyone[..., 2] > 0).any(axis=-1)
    last_center = last_scale = None
    for f, n in enumerate(counts):
        if not n:
            continue
        lo, hi = starts[f], starts[f + 1]
        pick = -1
        if tracked and last_center is not None:
            with np.errstate(invalid="ignore"):
                jump = np.linalg.norm(centers[lo:hi] - last_center, axis=1) / max(last_scale, 1.0)
                ratio = sizes[lo:hi] / max(last_scale, 1.0)
            ok = np.isfinite(jump) & (jump < max_jump) & (ratio > 0.5) & (ratio < 2.0)
            if ok.any():
                pick = int(np.argmin(np.where(ok, jump, np.inf)))
        if pick < 0 and tracked:  # `select_operator`'s largest rule on the sizes already known
            pick = int(np.argmax(np.where(present[lo:hi], sizes[lo:hi], -1.0))) if present[lo:hi].any() else -1
        elif pick < 0:
            pick = select_operator(everyone[lo:hi], rule, schema)
        if pick < 0:
            continue
        out[f] = everyone[lo + pick]
        if tracked and np.isfinite(boxes[lo + pick]).all():
            last_center, last_scale = centers[lo + pick], float(sizes[lo + pick])
    return out


def operator_keypoints(people: dict, cameras: list[str], frames: list[int], schema: Schema | str,
                       rule: str = "largest", openpose18: bool = True) -> np.ndarray:
    """The operator's skeleton per camera and frame from everyone detected.

    Parameters
    ----------
    people : dict (camera, frame) -> ndarray (n_people, n_joints, 3)
        Absent keys (missing files) count as frames without anyone.
    cameras : list of str
    frames : list of int
    schema : Schema or str
        The joint order of the arrays.
    rule : {"largest", "lowest_neck"}
    openpose18 : bool
        Convert to OpenPose-18 (the view-selection schema); False keeps the input schema (for lifting).

    Returns
    -------
    ndarray, shape (n_cameras, n_frames, 18 or the schema's n_joints, 3)
    """
    schema = schema_named(schema) if isinstance(schema, str) else schema
    n_joints = 18 if openpose18 else schema.n_joints
    out = np.full((len(cameras), len(frames), n_joints, 3), np.nan)
    out[..., 2] = 0.0
    for c, cam in enumerate(cameras):
        seen = [people.get((cam, f), np.zeros((0, 0, 3))) for f in frames]
        if openpose18:
            seen = _each_to_openpose18(seen, schema)
        track = track_operator(seen, rule, "openpose18" if openpose18 else schema)
        if track.shape[1]:
            out[c] = track
    return out


def _each_to_openpose18(frames: list[np.ndarray], schema: Schema) -> list[np.ndarray]:
    """`to_openpose18` of every frame's people (n_people may be 0), converted in one pass."""
    counts = [len(p) for p in frames]
    if not any(counts):
        return [np.zeros((0, 18, 3)) for _ in frames]
    converted = to_openpose18(np.concatenate([p for p, n in zip(frames, counts) if n]), schema)
    return np.split(converted, np.cumsum(counts)[:-1])
