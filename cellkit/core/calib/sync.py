"""Grouping captures of different cameras into synchronised sets by timestamp."""

from __future__ import annotations

import numpy as np

from cellkit.core.errors import CalibrationError


def synchronise(times_ms: list[np.ndarray], tolerance_ms: float = 60.0) -> np.ndarray:
    """Group captures into synchronised sets.

    A set holds at most one capture per camera, and all its captures lie within ``tolerance_ms`` of the
    set's first capture (the seed's rule |t1 - t2| < 60 ms). A sweep over all captures in time order:
    a capture joins the open set when it is within tolerance of the set's start and its camera is
    not in the set yet; otherwise it opens a new set.

    Parameters
    ----------
    times_ms : list of ndarray, one per camera, shape (n_frames_c,)
        Capture times in milliseconds.
    tolerance_ms : float
        Strict upper bound on the time difference within a set.

    Returns
    -------
    sets : ndarray, shape (n_sets, n_cameras), int
        Frame index of each camera in each set, -1 where the camera has no capture in the set.
        Sets are in time order.
    """
    if not tolerance_ms > 0:
        raise ValueError(f"tolerance must be positive, got {tolerance_ms}")
    events = [(float(t), cam, i) for cam, times in enumerate(times_ms) for i, t in enumerate(np.asarray(times))]
    if any(not np.isfinite(t) for t, _, _ in events):
        raise ValueError("timestamps must be finite")
    events.sort()
    n_cams = len(times_ms)
    sets: list[list[int]] = []
    start = -np.inf
    for t, cam, i in events:
        if not sets or t - start >= tolerance_ms or sets[-1][cam] != -1:
            sets.append([-1] * n_cams)
            start = t
        sets[-1][cam] = i
    return np.asarray(sets, dtype=np.int64).reshape(-1, n_cams)


def set_times(sets: np.ndarray, times_ms: list[np.ndarray]) -> np.ndarray:
    """Mean capture time of each set, shape (n_sets,), ms."""
    out = np.empty(len(sets))
    for s, row in enumerate(sets):
        out[s] = np.mean([times_ms[c][i] for c, i in enumerate(row) if i >= 0])
    return out


def require_overlap(sets: np.ndarray, cameras: tuple[str, ...], times_ms: list[np.ndarray], tolerance_ms: float) -> None:
    """Raise a clear error when no two cameras ever captured within the tolerance of each other."""
    if len(cameras) < 2:
        return
    if ((sets >= 0).sum(axis=1) >= 2).any():
        return
    spans = ", ".join(
        f"{name} {np.min(t):.0f}..{np.max(t):.0f} ms" for name, t in zip(cameras, times_ms) if len(t)
    )
    raise CalibrationError(
        f"the timestamps of different cameras never match within {tolerance_ms:g} ms ({spans}); "
        "check the camera clocks or raise sync_tolerance_ms in cellkit.toml"
    )
