"""Real keypoints made fit for geometry: left/right swaps undone, doubtful joints left out.

A real 2-D pose model's joints jitter by several px and its left and right swap in bursts while the body
turns; the drift check, refinement and lifting assume errors that are small and independent. Before they
run, per camera and frame (`clean_keypoints`):

1. **Confidence**: joints under ``min_confidence`` are missing.
2. **Left and right** (`cellkit.core.people.left_right.swap_labelling`): for each mirrored pair of joints
   (`cellkit.core.people.keypoints.left_right_pairs`), the views that have its sides exchanged are those
   whose exchange makes the pair reproject lowest from every view (Pose2Sim's and anipose's rule, here a
   joint choice over the views per frame and pair: a model often swaps the legs alone, and two views
   swapped at once mislead a test of each view against the others).
3. **Jumps** (`temporal_outliers`): a joint that leaves its own track for one or two frames and comes back,
   by more than `JUMP_SIGMAS` times the camera's typical deviation (and at least `JUMP_FLOOR_SHARE` of the
   image diagonal); a step (a camera's move) is no jump, nor is fast motion.
4. **Reprojection** (`reprojection_outliers`): a joint farther from the other cameras' triangulation, about
   the frame's common shift, than `GATE_SIGMAS` robust sigmas of its camera's noise (learned from the clip)
   is left out; not in a frame where most joints fail: there the whole skeleton disagrees (another person
   picked, a camera moved), which is the drift check's to judge, not a joint's outlier.

Views whose whole skeleton disagrees with the others' (another person picked, `skeleton_mismatch`) are left
as they are and lend nothing to the others' geometry: the drift check sets them aside.

Measured on the synthetic people cell (600 frames, six views) with +3 px of jitter and swap bursts (10% of
the frames, 5-15 frames long), 20 runs (benchmarks/drift_noisy.py): of the swapped pairs whose sides lie
over 40 px apart 81% are restored, and 0.5% of the unswapped ones exchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellkit.core.people.keypoints import Schema, detect_schema, left_right_pairs, normalise_missing, swap_left_right
from cellkit.core.people.left_right import frame_shift, swap_labelling, undistorted_keypoints
from cellkit.core.people.pose_correction import robust_sigma
from cellkit.core.triangulate import REJECT_THRESHOLD_PX, triangulate_rejecting

#: Temporal outlier: off the midpoint of its neighbours by over this many times the camera's median such
#: deviation, and over `JUMP_FLOOR_SHARE` of the image diagonal.
JUMP_SIGMAS = 8.0
JUMP_FLOOR_SHARE = 0.01
#: Reprojection gate in robust sigmas (Rayleigh: 2 in 10^8 of Gaussian noise beyond 6; a real detector's
#: tails are heavier). At 4 sigmas the gate cost the drift check a third of a sparse rig's usable frames.
GATE_SIGMAS = 6.0
#: Share of a frame's joints failing the gate beyond which the frame is left whole (a skeleton's matter).
GATE_FRAME_SHARE = 0.5
#: A view's skeleton is another's (`skeleton_mismatch`) where its common shift exceeds this share of its
#: size, or its spread about that shift `SPREAD_SHARE` (the drift check's own rule, `residual_field`).
SHIFT_SHARE, SPREAD_SHARE = 0.5, 0.15


@dataclass(frozen=True)
class KeypointCleaning:
    """What `clean_keypoints` did to a clip's keypoints.

    Parameters
    ----------
    keypoints : ndarray (C, F, J, 3)
        The cleaned keypoints (distorted px, confidence; (NaN, NaN, 0) = missing).
    pairs : tuple of (int, int)
        The mirrored joint pairs (left, right) considered.
    swapped : ndarray (C, F, P) bool
        Pairs whose sides were exchanged.
    low_confidence, jumped, off_reprojection : ndarray (C, F, J) bool
        Joints left out: under the confidence threshold, temporal outliers, far from the other cameras'
        triangulation.
    noise_px : ndarray (C,)
        Robust noise per coordinate of each camera's joints about the other cameras' triangulation (and
        the frame's shift), px; NaN where not measured (fewer than three cameras).
    gate_px : ndarray (C,)
        The reprojection gate applied per camera, px (NaN: none applied).
    other_skeleton : ndarray (C, F) bool
        Views left as they are: their skeleton is not the one the other views see (`skeleton_mismatch`).
    """

    keypoints: np.ndarray
    pairs: tuple
    swapped: np.ndarray
    low_confidence: np.ndarray
    jumped: np.ndarray
    off_reprojection: np.ndarray
    noise_px: np.ndarray
    gate_px: np.ndarray
    other_skeleton: np.ndarray | None = None

    @property
    def swapped_frames(self) -> np.ndarray:
        """(C, F) bool: frames with at least one pair exchanged."""
        return self.swapped.any(-1)

    def counts(self, c: int) -> dict:
        """What was repaired in camera ``c``: frames with swaps, swapped pairs and joints left out per reason."""
        return {"swapped_frames": int(self.swapped_frames[c].sum()), "swapped_pairs": int(self.swapped[c].sum()),
                "low_confidence": int(self.low_confidence[c].sum()), "jumps": int(self.jumped[c].sum()),
                "off_reprojection": int(self.off_reprojection[c].sum()),
                "other_skeleton": 0 if self.other_skeleton is None else int(self.other_skeleton[c].sum())}


def temporal_outliers(keypoints: np.ndarray, floor_px: np.ndarray | float = 0.0,
                      sigmas: float = JUMP_SIGMAS) -> np.ndarray:
    """(C, F, J) bool: joints that leave their own track for one or two frames and come back.

    A joint is a jump where, for a neighbour before it and one after it (one or two frames away, both
    present), it lies farther than the limit from their midpoint while they lie within half the limit of
    each other (a step, such as a camera's move, is no jump, nor is fast motion: its neighbours lie far
    apart). The limit: ``sigmas`` times the camera's median such distance, at least ``floor_px`` (per camera
    (C,) or one value). Keypoints (C, F, J, 3) as everywhere.
    """
    kp = normalise_missing(keypoints)
    C, F = kp.shape[:2]
    xy = kp[..., :2]
    pad = np.full((C, 2) + xy.shape[2:], np.nan)
    padded = np.concatenate([pad, xy, pad], axis=1)
    at = {k: padded[:, 2 + k: 2 + k + F] for k in (-2, -1, 1, 2)}
    tests = []
    for before, after in ((-1, 1), (-1, 2), (-2, 1), (-2, 2)):
        dev = np.linalg.norm(xy - 0.5 * (at[before] + at[after]), axis=-1)
        tests.append((dev, np.linalg.norm(at[before] - at[after], axis=-1)))
    first = tests[0][0]
    typical = np.array([np.nanmedian(first[c]) if np.isfinite(first[c]).any() else np.inf for c in range(C)])
    limit = np.maximum(sigmas * typical, np.broadcast_to(np.asarray(floor_px, float), (C,)))[:, None, None]
    out = np.zeros(kp.shape[:3], bool)
    for dev, gap in tests:
        out |= (np.nan_to_num(dev) > limit) & (np.nan_to_num(gap, nan=np.inf) < 0.5 * limit)
    return out


def others_projection(cameras, und: np.ndarray, weights: np.ndarray, c: int,
                      threshold_px: float | None = REJECT_THRESHOLD_PX) -> np.ndarray:
    """Joints triangulated by every camera but ``c``, projected into ``c``: (F, J, 2) undistorted px.

    Parameters
    ----------
    cameras : sequence of CameraModel (C)
    und : ndarray (C, F, J, 2)
        Undistorted detections, NaN = missing.
    weights : ndarray (C, F, J)
        Confidence (0 = unused).
    c : int
    threshold_px : float or None
        View rejection of the triangulation (`cellkit.core.triangulate.triangulate_rejecting`).
    """
    C, F, J = und.shape[:3]
    others = [e for e in range(C) if e != c]
    P = np.stack([cameras[e].projection_matrix for e in others])
    X, _ = triangulate_rejecting(P, und[others].reshape(len(others), -1, 2), weights[others].reshape(len(others), -1),
                                 threshold_px)
    x = np.concatenate([X, np.ones((len(X), 1))], axis=1) @ cameras[c].projection_matrix.T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.where(x[:, 2:3] > 1e-9, x[:, :2] / x[:, 2:3], np.nan)
    return uv.reshape(F, J, 2)


def reprojection_outliers(cameras, keypoints: np.ndarray, pairs=(), sigmas: float = GATE_SIGMAS,
                          threshold_px: float | None = REJECT_THRESHOLD_PX):
    """Joints far from the other cameras' triangulation, about the frame's common shift (`frame_shift`).

    Parameters
    ----------
    cameras : sequence of CameraModel (C >= 3)
    keypoints : ndarray (C, F, J, 3)
    pairs : sequence of (int, int)
        Mirrored pairs (counted once in the frame's shift).
    sigmas : float
        The gate in robust sigmas of each camera's distances (learned from the clip).
    threshold_px : float or None
        View rejection of the others' triangulation.

    Returns
    -------
    outliers : ndarray (C, F, J) bool
        Over the gate, except in frames where more than `GATE_FRAME_SHARE` of the joints are.
    gate_px, noise_px : ndarray (C,)
    """
    kp = normalise_missing(keypoints)
    C = kp.shape[0]
    und = undistorted_keypoints(cameras, kp)
    out = np.zeros(kp.shape[:3], bool)
    noise = np.full(C, np.nan)
    for c in range(C):
        proj = others_projection(cameras, und, kp[..., 2], c, threshold_px)
        shift = frame_shift(und[c] - proj, pairs)
        about = und[c] - proj - shift[:, None]
        noise[c] = robust_sigma(about.reshape(-1, 2))
        dev = np.linalg.norm(about, axis=-1)
        judged = np.isfinite(dev)
        bad = judged & (dev > sigmas * noise[c])
        whole = bad.sum(1) > GATE_FRAME_SHARE * np.maximum(judged.sum(1), 1)
        out[c] = bad & ~whole[:, None]
    return out, sigmas * noise, noise


def skeleton_mismatch(cameras, keypoints: np.ndarray, pairs=(), min_joints: int = 6,
                      threshold_px: float | None = REJECT_THRESHOLD_PX) -> np.ndarray:
    """(C, F) bool: views whose skeleton is not the one the other views see (another person picked, a lost
    track), left as they are by the cleaning (the drift check sets them aside).

    Against the joints the other cameras triangulate: the view's common shift over `SHIFT_SHARE` of the
    skeleton's size, or the median distance about that shift over `SPREAD_SHARE` of it, a mirrored pair of
    ``pairs`` judged by the better of its two assignments (a swap is not a mismatch); never with fewer than
    ``min_joints`` joints placed. Keypoints (C, F, J, 3) as everywhere.
    """
    kp = normalise_missing(keypoints)
    C = kp.shape[0]
    und = undistorted_keypoints(cameras, kp)
    pairs = np.asarray(pairs, int).reshape(-1, 2)
    out = np.zeros(kp.shape[:2], bool)
    for c in range(C):
        proj = others_projection(cameras, und, kp[..., 2], c, threshold_px)
        shift = frame_shift(und[c] - proj, pairs)
        obs = und[c] - shift[:, None]
        d = np.linalg.norm(obs - proj, axis=-1)
        if len(pairs):
            a, b = pairs.T
            crossed = np.linalg.norm(obs[:, a] - proj[:, b], axis=-1), np.linalg.norm(obs[:, b] - proj[:, a], axis=-1)
            better = np.nansum(np.stack(crossed), 0) < np.nansum(np.stack([d[:, a], d[:, b]]), 0)
            d[:, a], d[:, b] = np.where(better, crossed[0], d[:, a]), np.where(better, crossed[1], d[:, b])
        placed = np.isfinite(d)
        some = placed.sum(1) >= max(min_joints, 2)
        spread = np.nanmedian(np.where(some[:, None], d, 0.0), axis=1)
        box = np.where(placed[..., None], proj, np.nan)
        lo = np.nanmin(np.where(some[:, None, None], box, 0.0), axis=1)
        hi = np.nanmax(np.where(some[:, None, None], box, 0.0), axis=1)
        size = np.maximum(np.linalg.norm(hi - lo, axis=-1), 1.0)
        out[c] = some & ((np.linalg.norm(shift, axis=-1) > SHIFT_SHARE * size) | (spread > SPREAD_SHARE * size))
    return out


def clean_keypoints(cameras, keypoints: np.ndarray, schema: Schema | None = None, min_confidence: float = 0.3,
                    threshold_px: float | None = REJECT_THRESHOLD_PX) -> KeypointCleaning:
    """Undo left/right swaps and leave out low-confidence, jumping and off-reprojection joints (see the module).

    Parameters
    ----------
    cameras : sequence of CameraModel (C)
        With fewer than three cameras only the confidence and jump steps run (the others need a view left
        out and two to triangulate).
    keypoints : ndarray (C, F, J, 3)
        Distorted px and confidence; (NaN, NaN, 0) or confidence 0 = missing. Not modified.
    schema : Schema, optional
        Which joints are mirrored; default `cellkit.core.people.keypoints.detect_schema`.
    min_confidence : float
        Joints below it are missing.
    threshold_px : float or None
        View rejection of the other cameras' triangulations (the reprojection gate's).

    Returns
    -------
    KeypointCleaning
    """
    kp = normalise_missing(keypoints)
    C, F, J = kp.shape[:3]
    schema = detect_schema(kp) if schema is None else schema
    pairs = left_right_pairs(schema) if schema.n_joints == J else ()
    low = (kp[..., 2] > 0) & (kp[..., 2] < min_confidence)
    kp[low] = (np.nan, np.nan, 0.0)
    swapped = np.zeros((C, F, len(pairs)), bool)
    off = np.zeros((C, F, J), bool)
    noise = gate = np.full(C, np.nan)
    # a view showing another person is neither repaired nor lends its joints to the others' geometry
    other = skeleton_mismatch(cameras, kp, pairs, threshold_px=threshold_px) if C >= 3 else np.zeros((C, F), bool)
    apart = lambda k: np.where(other[..., None, None], (np.nan, np.nan, 0.0), k)  # noqa: E731
    if C >= 3 and pairs:
        swapped = swap_labelling(cameras, apart(kp), pairs)[0] & ~other[..., None]
        kp = swap_left_right(kp, pairs, swapped)
    floor = JUMP_FLOOR_SHARE * np.array([np.hypot(*cam.image_size) for cam in cameras], float)
    jumped = temporal_outliers(kp, floor) & ~other[..., None]
    kp[jumped] = (np.nan, np.nan, 0.0)
    if C >= 3:
        off, gate, noise = reprojection_outliers(cameras, apart(kp), pairs, threshold_px=threshold_px)
        off &= ~other[..., None]
        kp[off] = (np.nan, np.nan, 0.0)
    return KeypointCleaning(kp, tuple(pairs), swapped, low, jumped, off, noise, gate, other)
