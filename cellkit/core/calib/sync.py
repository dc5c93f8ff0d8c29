"""Grouping captures of different cameras into synchronised sets by timestamp."""

from __future__ import annotations

import numpy as np

from cellkit.core.errors import CalibrationError


def synchronise(times_ms: list[np.ndarray], tolerance_ms: float = 60.0,
                offsets_ms: np.ndarray | None = None) -> np.ndarray:
    """Group captures into synchronised sets by matching mutually nearest frames.

    A set holds at most one capture per camera, all within ``tolerance_ms`` of each other (the seed's
    rule |t1 - t2| < 60 ms) once each camera's clock offset is taken off. Cameras join one after the
    other: a capture joins the set whose mean time is nearest to it when it is also the capture of its
    camera nearest to that set (mutual nearest neighbours) and the set stays within the tolerance;
    other captures open sets of their own. A greedy sweep anchored on each set's first capture
    instead paired a camera 30 ms late with the other camera's earlier frame although the next one
    was 3.3 ms away (continuous video at 30 fps).

    Parameters
    ----------
    times_ms : list of ndarray, one per camera, shape (n_frames_c,)
        Capture times in milliseconds, each camera on its own clock.
    tolerance_ms : float
        Strict upper bound on the time difference within a set.
    offsets_ms : ndarray, shape (n_cameras,), optional
        Clock offset of each camera, ms: its capture at ``t`` happened at ``t - offset`` on the common
        clock (a camera whose clock runs 30 ms ahead has +30). Default 0.

    Returns
    -------
    sets : ndarray, shape (n_sets, n_cameras), int
        Frame index of each camera in each set, -1 where the camera has no capture in the set.
        Sets are in time order.
    """
    if not tolerance_ms > 0:
        raise ValueError(f"tolerance must be positive, got {tolerance_ms}")
    n_cams = len(times_ms)
    offsets = np.zeros(n_cams) if offsets_ms is None else np.asarray(offsets_ms, dtype=np.float64)
    if offsets.shape != (n_cams,) or not np.isfinite(offsets).all():
        raise ValueError(f"offsets_ms must be {n_cams} finite numbers, got {offsets_ms!r}")
    times = [np.asarray(t, dtype=np.float64).ravel() - off for t, off in zip(times_ms, offsets)]
    if any(not np.isfinite(t).all() for t in times):
        raise ValueError("timestamps must be finite")
    members = np.zeros((0, n_cams), dtype=np.int64)
    total, lo, hi = np.zeros(0), np.zeros(0), np.zeros(0)  # per set: sum, min and max of member times
    for cam, t in enumerate(times):
        order = np.argsort(t, kind="stable")
        t_sorted = t[order]
        matched = np.zeros(len(t), dtype=bool)
        if len(total) and len(t):
            count = (members >= 0).sum(axis=1)
            centre = total / count
            by_time = np.argsort(centre, kind="stable")
            nearest_set = by_time[_nearest(centre[by_time], t_sorted)]
            nearest_frame = _nearest(t_sorted, centre)
            frames = np.arange(len(t))
            mutual = nearest_frame[nearest_set] == frames
            span = np.maximum(hi[nearest_set], t_sorted) - np.minimum(lo[nearest_set], t_sorted)
            join = mutual & (span < tolerance_ms)
            s_join, f_join = nearest_set[join], frames[join]
            members[s_join, cam] = order[f_join]
            total[s_join] += t_sorted[f_join]
            lo[s_join] = np.minimum(lo[s_join], t_sorted[f_join])
            hi[s_join] = np.maximum(hi[s_join], t_sorted[f_join])
            matched[f_join] = True
        new = np.flatnonzero(~matched)
        rows = np.full((len(new), n_cams), -1, dtype=np.int64)
        rows[:, cam] = order[new]
        members = np.concatenate([members, rows])
        total, lo, hi = (np.concatenate([a, t_sorted[new]]) for a in (total, lo, hi))
    if not len(members):
        return members
    return members[np.argsort(total / (members >= 0).sum(axis=1), kind="stable")]


def _nearest(sorted_values: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Index into ``sorted_values`` of the value nearest each query (the earlier one on a tie)."""
    right = np.clip(np.searchsorted(sorted_values, queries), 1, len(sorted_values) - 1) if len(sorted_values) > 1 \
        else np.zeros(len(queries), dtype=np.int64)
    if len(sorted_values) == 1:
        return right
    left = right - 1
    return np.where(np.abs(queries - sorted_values[left]) <= np.abs(sorted_values[right] - queries), left, right)


def set_times(sets: np.ndarray, times_ms: list[np.ndarray], offsets_ms: np.ndarray | None = None) -> np.ndarray:
    """Mean capture time of each set on the common clock.

    Parameters
    ----------
    sets : ndarray, shape (n_sets, n_cameras), int
        Frame index per camera, -1 = none (`synchronise`).
    times_ms : list of ndarray, one per camera
        Capture times, each camera on its own clock, ms.
    offsets_ms : ndarray, shape (n_cameras,), optional
        Clock offset of each camera (`synchronise`), taken off its times; default 0.

    Returns
    -------
    ndarray, shape (n_sets,), ms
    """
    offsets = np.zeros(len(times_ms)) if offsets_ms is None else np.asarray(offsets_ms, dtype=np.float64)
    out = np.empty(len(sets))
    for s, row in enumerate(sets):
        out[s] = np.mean([times_ms[c][i] - offsets[c] for c, i in enumerate(row) if i >= 0])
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


def board_motion_px(corners: np.ndarray, times_ms: np.ndarray, window_ms: float) -> np.ndarray:
    """How far the board moved around each capture of one camera, from its neighbouring frames.

    Parameters
    ----------
    corners : ndarray, shape (F, P, 2), px
        The camera's detected corners per frame in board order, NaN where not found.
    times_ms : ndarray, shape (F,)
        Capture times of those frames.
    window_ms : float
        Only neighbours (the previous and the next frame in time) captured less than this far away
        count: stills taken seconds apart say nothing about motion during one exposure.

    Returns
    -------
    ndarray, shape (F,), px
        The largest displacement of a corner seen in both frames between each frame and either
        neighbour within the window; NaN where no neighbour within the window saw the board.
    """
    corners = np.asarray(corners, dtype=np.float64)
    times = np.asarray(times_ms, dtype=np.float64)
    out = np.full(len(times), np.nan)
    if len(times) < 2:
        return out
    order = np.argsort(times, kind="stable")
    c, t = corners[order], times[order]
    step = np.linalg.norm(np.diff(c, axis=0), axis=-1)  # (F - 1, P), NaN where a corner is missing
    with np.errstate(all="ignore"):
        jump = np.where(np.isfinite(step).any(axis=1), np.nanmax(np.where(np.isfinite(step), step, -np.inf), axis=1),
                        np.nan)
    jump[np.diff(t) >= window_ms] = np.nan
    both = np.stack([np.r_[np.nan, jump], np.r_[jump, np.nan]])
    with np.errstate(all="ignore"):
        motion = np.where(np.isfinite(both).any(axis=0), np.nanmax(np.where(np.isfinite(both), both, -np.inf), axis=0),
                          np.nan)
    out[order] = motion
    return out


def moving_sets(sets: np.ndarray, motion_px: list[np.ndarray], max_motion_px: float = 1.0) -> np.ndarray:
    """Sets in which some camera's board moved more than ``max_motion_px`` to a neighbouring frame.

    The cameras of a set expose at slightly different times (and a rolling shutter reads the rows at
    different times): on a moving board their views disagree by about the motion between frames,
    which no board pose can take up, so such sets are left out of the calibration.

    Parameters
    ----------
    sets : ndarray, shape (n_sets, n_cameras), int
        From `synchronise`.
    motion_px : list of ndarray, one per camera, shape (n_frames_c,)
        `board_motion_px` of each camera's frames (NaN: unknown, never rejects).
    max_motion_px : float
        Largest corner displacement between neighbouring frames that still counts as standing still.

    Returns
    -------
    ndarray of bool, shape (n_sets,)
    """
    out = np.zeros(len(sets), dtype=bool)
    for c, motion in enumerate(motion_px):
        frames = sets[:, c]
        has = frames >= 0
        out[has] |= np.nan_to_num(np.asarray(motion)[frames[has]], nan=0.0) > max_motion_px
    return out


#: Fewest corners a view must show, and share with a kept view, for `distinct_sets` to compare them.
MIN_DISTINCT_CORNERS = 4


def _least_change_px(kept: list[np.ndarray], view: np.ndarray) -> float:
    """Smallest mean displacement of ``view``'s corners (P, 2) from any kept view's same corners; inf if none
    shares `MIN_DISTINCT_CORNERS` corners with it."""
    if not kept:
        return np.inf
    moved = np.linalg.norm(np.stack(kept) - view, axis=-1)  # (K, P), NaN where either missed the corner
    shared = np.isfinite(moved).sum(axis=-1)
    mean = np.where(shared >= MIN_DISTINCT_CORNERS, np.nansum(moved, axis=-1) / np.maximum(shared, 1), np.inf)
    return float(mean.min())


def continuous_frames(times_ms: np.ndarray, window_ms: float) -> np.ndarray:
    """Frames of one camera captured less than ``window_ms`` from their previous or next frame.

    Continuous video (30 fps: 33 ms apart) has them; stills, and a video recorded at a few frames a second
    for calibration (caliscope's 6 fps: 167 ms), have none within the sync tolerance, the window that
    `board_motion_px` looks for motion in as well.

    Parameters
    ----------
    times_ms : ndarray, shape (F,)
    window_ms : float

    Returns
    -------
    ndarray of bool, shape (F,)
    """
    times = np.asarray(times_ms, dtype=np.float64)
    out = np.zeros(len(times), dtype=bool)
    if len(times) < 2:
        return out
    order = np.argsort(times, kind="stable")
    close = np.diff(times[order]) < window_ms
    out[order] = np.r_[False, close] | np.r_[close, False]
    return out


def distinct_sets(corners: np.ndarray, min_change_px: float = 10.0, droppable: np.ndarray | None = None) -> np.ndarray:
    """Sets that show the board somewhere new: a video's many near-identical frames reduced to the few
    that add a board pose.

    The rule, in time order: a set is kept when at least one camera sees the board in it (at least
    `MIN_DISTINCT_CORNERS` corners; partial views count) with its corners on average more than
    ``min_change_px`` from where the same corners were, in that camera, in every set kept so far (a view
    sharing fewer than `MIN_DISTINCT_CORNERS` corners with a kept one, and a camera's first view of the
    board, always count). The image-space displacement
    stands in for the pose change (no intrinsics are known before calibration): 10 px on a board of
    ~200 px is a turn of a few degrees or a shift of ~5 % of its size.

    Parameters
    ----------
    corners : ndarray, shape (C, S, P, 2), px
        NaN where a camera did not see a corner.
    min_change_px : float
    droppable : ndarray of bool, shape (S,), optional
        The sets the rule may leave out (default all); the others are kept whenever a camera sees the
        board, and later sets are compared with them like with any kept set.

    Returns
    -------
    ndarray of bool, shape (S,)
        True for the sets to keep; sets no camera saw are False.
    """
    corners = np.asarray(corners, dtype=np.float64)
    n_cam, n_sets = corners.shape[:2]
    droppable = np.ones(n_sets, dtype=bool) if droppable is None else np.asarray(droppable, dtype=bool)
    seen = np.isfinite(corners).all(axis=-1).sum(axis=-1) >= MIN_DISTINCT_CORNERS
    keep = np.zeros(n_sets, dtype=bool)
    kept: list[list[np.ndarray]] = [[] for _ in range(n_cam)]  # per camera, corners of its kept views
    for s in range(n_sets):
        cams = np.flatnonzero(seen[:, s])
        new = [c for c in cams if not droppable[s] or _least_change_px(kept[c], corners[c, s]) > min_change_px]
        if new:
            keep[s] = True
            for c in cams:
                kept[c].append(corners[c, s])
    return keep


def board_speed(corners: np.ndarray, times_ms: np.ndarray, window_ms: float) -> tuple[np.ndarray, np.ndarray]:
    """Board speed of one camera between consecutive frames: (times (n,), mean corner speed px/ms (n,)).

    Times are the midpoints of frame pairs less than ``window_ms`` apart that both saw the board; the
    speed is the mean corner displacement between them over their time difference.
    """
    order = np.argsort(np.asarray(times_ms, dtype=np.float64), kind="stable")
    c, t = np.asarray(corners, dtype=np.float64)[order], np.asarray(times_ms, dtype=np.float64)[order]
    dt = np.diff(t)
    with np.errstate(invalid="ignore"):
        step = np.nanmean(np.linalg.norm(np.diff(c, axis=0), axis=-1), axis=-1) \
            if np.isfinite(c).any() else np.full(len(dt), np.nan)
    ok = np.isfinite(step) & (dt > 0) & (dt < window_ms)
    return 0.5 * (t[1:] + t[:-1])[ok], step[ok] / dt[ok]


def estimate_clock_offset(reference: tuple[np.ndarray, np.ndarray], other: tuple[np.ndarray, np.ndarray],
                          max_offset_ms: float, resolution_ms: float = 1.0) -> float:
    """Clock offset of a camera against a reference camera from the board's motion both saw.

    The board starts, moves and stops at the same moments for every camera, though each sees its own
    image speeds: the offset is the shift that best correlates the two cameras' standardised
    log-speeds (`board_speed`) over their common time span, searched every 10 ``resolution_ms`` within
    +-``max_offset_ms``, then every ``resolution_ms`` around the best, refined by a parabola through
    the best three.

    Parameters
    ----------
    reference, other : (times (n,), speed (n,))
        `board_speed` of the reference camera and of the camera to place, ms and px/ms.
    max_offset_ms : float
    resolution_ms : float

    Returns
    -------
    float
        The offset in the convention of `synchronise` (``other``'s clock ahead: positive), ms; NaN
        when fewer than 10 speeds overlap at every shift or the motion never changes.
    """
    t_ref, v_ref = reference
    t_oth, v_oth = other
    if len(t_ref) < 10 or len(t_oth) < 10:
        return float("nan")
    order = np.argsort(t_oth)
    t_oth, s_oth = t_oth[order], np.log(v_oth[order] + 1e-4)
    s_ref = np.log(v_ref + 1e-4)
    def scores(shifts):
        out = np.full(len(shifts), -np.inf)
        for k, d in enumerate(shifts):
            at = t_ref + d  # the reference's moments on the other camera's clock
            inside = (at >= t_oth[0]) & (at <= t_oth[-1])
            if inside.sum() < 10:
                continue
            a, b = s_ref[inside], np.interp(at[inside], t_oth, s_oth)
            if a.std() > 0 and b.std() > 0:
                out[k] = float(np.mean((a - a.mean()) * (b - b.mean())) / (a.std() * b.std()))
        return out

    # coarse (10 steps) over the whole range, then every step around the best coarse shift
    coarse = np.arange(-max_offset_ms, max_offset_ms + 5 * resolution_ms, 10 * resolution_ms)
    rough = scores(coarse)
    if not np.isfinite(rough).any():
        return float("nan")
    shifts = coarse[np.argmax(rough)] + np.arange(-10, 11) * resolution_ms
    score = scores(shifts)
    best = int(np.argmax(score))
    if 0 < best < len(shifts) - 1 and np.isfinite(score[best - 1 : best + 2]).all():
        lo, mid, hi = score[best - 1 : best + 2]
        denom = lo - 2 * mid + hi
        if denom < 0:
            return float(shifts[best] + 0.5 * resolution_ms * (lo - hi) / denom)
    return float(shifts[best])
