"""Keypoints as a real 2-D pose model gets them wrong: extra jitter and bursts of left/right swaps.

The synthetic people cell's detection errors are small and independent; a real detector's are not. Its
joints jitter by a few px more, and while the body turns it confuses left and right for several frames in
a row (OpenPose and MoveNet seen from behind or in profile). `detector_errors` adds both, seeded, so that
the drift check, refinement and lifting can be measured on keypoints that fool them
(benchmarks/drift_noisy.py).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cellkit.core.people.keypoints import left_right_pairs, normalise_missing, swap_left_right


class DetectorErrors(NamedTuple):
    """`detector_errors`' result."""

    keypoints: np.ndarray   # (C, F, J, 3) the keypoints with the errors
    swapped: np.ndarray     # (C, F) bool: frames whose detection has left and right exchanged


def swap_bursts(n_frames: int, share: float, burst_frames: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """Frames (F,) bool covered by bursts of ``burst_frames`` (lo, hi inclusive) consecutive frames, drawn until
    about ``share`` of the frames are covered."""
    out = np.zeros(n_frames, bool)
    lo, hi = burst_frames
    for _ in range(10 * n_frames):
        if out.mean() >= share:
            break
        length = int(rng.integers(lo, hi + 1))
        start = int(rng.integers(0, max(n_frames - length, 0) + 1))
        out[start: start + length] = True
    return out


def detector_errors(keypoints: np.ndarray, schema, seed: int = 0, noise_px: float = 3.0, swap_share: float = 0.1,
                    burst_frames: tuple[int, int] = (5, 15), cameras: np.ndarray | None = None) -> DetectorErrors:
    """Add a real detector's errors to skeletons: Gaussian jitter and bursts of left/right swaps, per camera.

    Parameters
    ----------
    keypoints : ndarray (C, F, J, 3)
        px, px, confidence; (NaN, NaN, 0) = missing (kept missing).
    schema : Schema
        Which joints are mirrored (`cellkit.core.people.keypoints.left_right_pairs`).
    seed : int
        Draws the jitter and the bursts.
    noise_px : float
        Standard deviation of the extra jitter per coordinate, px.
    swap_share : float
        Share of each camera's frames whose detection has every left/right pair exchanged.
    burst_frames : (int, int)
        Shortest and longest burst of swapped frames.
    cameras : ndarray (C,) bool, optional
        Cameras that get the swaps (default every one); the jitter goes to every camera.

    Returns
    -------
    DetectorErrors
    """
    rng = np.random.default_rng(seed)
    kp = normalise_missing(keypoints)
    C, F = kp.shape[:2]
    present = kp[..., 2] > 0
    kp[..., :2] += np.where(present[..., None], rng.normal(0.0, noise_px, kp[..., :2].shape), 0.0)
    chosen = np.ones(C, bool) if cameras is None else np.asarray(cameras, bool)
    swapped = np.stack([swap_bursts(F, swap_share, burst_frames, rng) if chosen[c] else np.zeros(F, bool)
                        for c in range(C)])
    swapped &= present.any(-1)
    return DetectorErrors(swap_left_right(kp, left_right_pairs(schema), swapped), swapped)
