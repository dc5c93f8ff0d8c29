"""Corner detection over a whole session, on any `concurrent.futures.Executor`, cached in ``SESSION/.cellkit``.

Cascade across cameras: every capture gets the cheap passes; the thorough passes run only on captures of
synchronised sets in which some other camera found the board (where they can pay off) and on close-ups. A
one-camera session's captures are each meant to show the board: they get the whole cascade at once.
Within a batch (a run of one camera's frames, mostly), a ChArUco camera's next frame tries first the pass
that found the board in its previous one (`cellkit.core.calib.detection.charuco.remembered_pass`).
"""

from __future__ import annotations

import math
import multiprocessing
import os
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import replace
from typing import Callable

import cv2
import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.detection.charuco import detect_charuco, diagnose_charuco, remembered_pass
from cellkit.core.calib.detection.board_search import candidate_boxes, looks_like_board
from cellkit.core.calib.detection.detect import (CHEAP_PASSES, CLOSEUP_PASSES, EXPECTED_PASSES, THOROUGH_PASSES, Detection,
                                                 detect_corners, diagnose_board)
from cellkit.core.errors import BoardError, InputError
from cellkit.core.calib.sync import (MIN_DISTINCT_CORNERS, board_motion_px, board_speed, continuous_frames,
                                     distinct_sets, moving_sets, set_times, synchronise)
from cellkit.io.calib.clocks import clock_offsets, estimate_offsets
from cellkit.io.calib.session_detections import SessionDetections, build_observations, frame_corners
from cellkit.io.calib.detection_cache import CACHE_NAME, DetectionCache, frame_key, summarize_detections, write_detections
from cellkit.io.images import load_gray, load_gray_many
from cellkit.io.paths import refuse_outside

Progress = Callable[[int, int], None]
__all__ = ["SessionDetections", "clock_offsets", "detect_session", "build_observations", "require_board_seen",
           "summarize_detections", "write_detections"]
_INLINE_BELOW = 8  # so few captures are detected in this process: starting a pool costs more


def _cheap(gray: np.ndarray, board: Board, first: str | None = None) -> tuple[Detection, list | None]:
    """The cheap cascade, also returning the ROI candidates it computed (None when it did not need them).

    A ChArUco board runs its whole cascade here (`cellkit.core.calib.detection.charuco`), ``first`` (a pass name)
    ahead of the others: it has no costly misses to defer.
    """
    if board.is_charuco:
        return detect_charuco(gray, board, first=first), None
    det = detect_corners(gray, board, passes=CHEAP_PASSES[:-1])  # the passes before the ROI pass need no candidates
    if det.found or det.thorough:  # thorough: a board the border cuts off, and no other grid seen
        return det, None
    boxes = candidate_boxes(gray, board.n_corners)
    return _keep_partial(det, detect_corners(gray, board, passes=CHEAP_PASSES[-1:], boxes=boxes)), boxes


def _keep_partial(before: Detection | None, after: Detection | None) -> Detection | None:
    """``after``, a later round of passes on the same image; when it too missed and ``before`` saw a board the
    border cuts off, that stays the reason."""
    if before is None or after is None or after.found or not before.partial:
        return after
    return replace(after, reason=before.reason)


def _detect_batch(items: list, board: Board) -> list[tuple]:
    """Worker: load and detect a batch of (frame, passes, boxes) items (passes None = the cheap cascade).

    Returns (Detection or None, (w, h) or None, error or None, candidate boxes or None) per item;
    unreadable images become error strings.
    """
    if multiprocessing.parent_process() is not None:
        cv2.setNumThreads(1)  # one process per core already; OpenCV's own threads would oversubscribe
    out = []
    first: dict[str, str | None] = {}  # per camera, the ChArUco pass that found its board last
    images = load_gray_many([frame for frame, _, _ in items])  # a video's frames decoded in order
    for (frame, passes, boxes), gray in zip(items, images):
        if isinstance(gray, InputError):
            out.append((None, None, str(gray), None))
            continue
        size = (int(gray.shape[1]), int(gray.shape[0]))
        try:
            if passes is None:
                det, candidates = _cheap(gray, board, first.get(frame.camera))
                first[frame.camera] = remembered_pass(first.get(frame.camera), det)
                out.append((det, size, None, candidates))
            else:
                out.append((detect_corners(gray, board, passes=passes, boxes=boxes), size, None, None))
        except cv2.error as exc:  # a decodable but pathological image must not stop the session
            out.append((None, size, f"{frame.path}: detection failed in OpenCV ({str(exc).strip()[:200]})", None))
    return out


def _run(items: list, board: Board, executor: Executor | None, progress: Progress | None,
         done: int, total: int) -> list:
    """Detect ``items`` [(frame, passes)] on ``executor``; results in item order."""
    if not items:
        return []
    if executor is None and len(items) < _INLINE_BELOW:
        results = []
        for item in items:
            results.extend(_detect_batch([item], board))
            done += 1
            if progress:
                progress(done, total)
        return results
    own = executor is None
    if own:
        # spawn, not fork: a forked child of a process that already ran OpenCV's thread pool can hang in it
        executor = ProcessPoolExecutor(max_workers=os.cpu_count() or 1, mp_context=multiprocessing.get_context("spawn"))
    workers = getattr(executor, "_max_workers", None) or os.cpu_count() or 1
    chunk = int(np.clip(math.ceil(len(items) / (4 * workers)), 1, 16))
    batches = [(start, items[start:start + chunk]) for start in range(0, len(items), chunk)]
    results: list = [None] * len(items)
    try:
        futures = {executor.submit(_detect_batch, batch, board): (start, len(batch)) for start, batch in batches}
        for future in as_completed(futures):
            start, n = futures[future]
            results[start:start + n] = future.result()
            done += n
            if progress:
                progress(done, total)
    finally:
        if own:
            executor.shutdown(wait=True, cancel_futures=True)
    return results


def detect_session(session, board: Board, *, executor: Executor | None = None, progress: Progress | None = None,
                   cache: bool = True, clock_offsets_ms: dict | None = None,
                   max_motion_px: float = 1.0, min_change_px: float = 10.0) -> SessionDetections:
    """Detect the board in every capture of a session.

    Parameters
    ----------
    session : cellkit.io.calib.session.Session
    board : Board
        Must be unambiguous (one odd and one even inner dimension).
    executor : concurrent.futures.Executor, optional
        Where images are loaded and detected, in batches; default a local ProcessPoolExecutor with one
        worker per core. A ``dask.distributed.Client(...).get_executor()`` works as well.
    progress : callable(done, total), optional
        Called as batches finish; ``total`` grows once when the thorough pass is scheduled.
    cache : bool
        Reuse and update ``SESSION/.cellkit/detections.json`` (keyed by file path, size, mtime and board
        size); a corrupt cache is ignored and rebuilt, one behind a link outside the session is not used.

    Returns
    -------
    SessionDetections
        A capture that is (or lies behind) a link pointing outside ``session.root``, or a broken one, is
        never opened: it is flagged like an unreadable image, with the message of `refuse_outside`.

    Raises
    ------
    BoardError
        The board is ambiguous.
    InputError
        A camera's images have different sizes (the message names the camera and files); the detections
        are cached before raising, so nothing computed is lost.
    clock_offsets_ms : dict of str -> float or "estimate", optional
        Per-camera clock offsets over those of ``cellkit.toml`` (`clock_offsets`); "estimate" ones
        are found from the board's motion in the cheap pass (`estimate_offsets`).
    max_motion_px : float
        Sets where a camera's board moved more than this to a neighbouring frame captured within the
        sync tolerance are marked ``moving`` (continuous video; stills have no such neighbours).
    min_change_px : float
        In sessions with videos, sets whose board moved less than this (mean corner displacement in
        every camera) from all sets kept before them are marked ``redundant``; only sets with a frame
        captured within the sync tolerance of its camera's previous or next frame (continuous video,
        `continuous_frames`) can be.
    """
    board.require_orderable()
    cams = tuple(session.cameras)
    offsets = clock_offsets(session, clock_offsets_ms)  # a bad offset is refused before any work
    views = [("frames", c, i, f) for c in cams for i, f in enumerate(session.frames[c])]
    views += [("closeups", c, i, f) for c in cams for i, f in enumerate(session.closeups.get(c, ()))]
    cache = cache and refuse_outside(session.state_dir / CACHE_NAME, session.root) is None
    store = DetectionCache.open(session.state_dir, enabled=cache)
    results: dict[tuple[str, str, int], tuple] = {}
    keys = {}
    for kind, cam, i, frame in views:
        refused = refuse_outside(frame.path, session.root)
        if refused:  # the session reader skips these; a Session made otherwise must not reach outside either
            results[(kind, cam, i)] = (None, None, refused)
            keys[(kind, cam, i)] = None
            continue
        keys[(kind, cam, i)] = key = frame_key(frame, board, session.root)
        hit = store.get(key) if key is not None else None
        if hit is not None:
            results[(kind, cam, i)] = hit
    todo = [v for v in views if (v[0], v[1], v[2]) not in results]
    total = len(todo)
    if progress:
        progress(0, total)
    candidates = {}  # ROI candidates of this run's cheap pass: the thorough pass reuses them
    # one camera alone: each of its captures is meant to show the board, so the whole cascade runs at once
    first = EXPECTED_PASSES if len(cams) == 1 and not board.is_charuco else None
    for v, res in zip(todo, _run([(v[3], first if v[0] == "frames" else None, None) for v in todo], board, executor,
                                 progress, 0, total)):
        results[(v[0], v[1], v[2])] = res[:3]
        candidates[(v[0], v[1], v[2])] = res[3]
    done = total

    times = [np.array([f.time_ms for f in session.frames[c]], dtype=np.float64) for c in cams]
    if not all(np.isfinite(list(offsets.values()))):  # "estimate": from the board's motion in the cheap pass
        speeds = {}
        for cam, t in zip(cams, times):
            dets = [results[("frames", cam, i)][0] for i in range(len(t))]
            corners = np.array([d.corners if d is not None and d.found else np.full((board.n_corners, 2), np.nan)
                                for d in dets]).reshape(-1, board.n_corners, 2)
            speeds[cam] = board_speed(corners, t, session.sync_tolerance_ms)
        offsets = estimate_offsets(offsets, speeds, str(session.root / "cellkit.toml"))
    sets = synchronise(times, session.sync_tolerance_ms, np.array([offsets[c] for c in cams]))

    def missed(kind, cam, i):
        det, _, error = results[(kind, cam, i)]
        return error is None and det is not None and not det.found and not det.thorough

    retry = [("closeups", c, i) for c in cams for i in range(len(session.closeups.get(c, ()))) if missed("closeups", c, i)]
    found = np.zeros(sets.shape, bool)
    for s, row in enumerate(sets):
        for c, i in enumerate(row):
            det = results[("frames", cams[c], int(i))][0] if i >= 0 else None
            found[s, c] = det is not None and det.found
    for s, row in enumerate(sets):
        if found[s].any() or len(cams) == 1:  # one camera alone: each of its captures is meant to show the board
            retry += [("frames", cams[c], int(i)) for c, i in enumerate(row)
                      if i >= 0 and not found[s, c] and missed("frames", cams[c], int(i))]
    # the SB retry works on the ROI candidates: none board-like, only the full-image attempts are left
    full_only = {r for r in retry if r[0] == "frames" and candidates.get(r) is not None
                 and not any(looks_like_board(box) for box in candidates[r])}
    if retry:
        frames_of = {"frames": session.frames, "closeups": session.closeups}
        passes = {r: CLOSEUP_PASSES if r[0] == "closeups" else THOROUGH_PASSES[:1] if r in full_only else THOROUGH_PASSES
                  for r in retry}
        items = [(frames_of[k][c][i], passes[(k, c, i)], candidates.get((k, c, i))) for k, c, i in retry]
        total += len(items)
        for r, res in zip(retry, _run(items, board, executor, progress, done, total)):
            results[r] = (_keep_partial(results[r][0], res[0]), *res[1:3])
    if progress:
        progress(total, total)

    for view, key in keys.items():
        if key is not None:
            store.put(key, *results[view])
    store.save()
    found = _assemble(session, board, cams, results, sets, set_times(sets, times, [offsets[c] for c in cams]))
    motion = [board_motion_px(frame_corners(found, cam), t, session.sync_tolerance_ms) for cam, t in zip(cams, times)]
    moving = moving_sets(sets, motion, max_motion_px)
    redundant = np.zeros(len(sets), dtype=bool)
    if any(f.video_index is not None for cam in cams for f in session.frames[cam]):
        corners = build_observations(replace(found, moving=moving), keep_all=False).corners
        seen = (np.isfinite(corners).all(axis=-1).sum(axis=-1) >= MIN_DISTINCT_CORNERS).any(axis=0)
        # only continuous video repeats itself: frames farther apart than the sync tolerance are stills
        # (a 6 fps calibration recording), each kept, as `moving` finds no motion between them either
        continuous = [continuous_frames(t, session.sync_tolerance_ms) for t in times]
        droppable = np.array([any(i >= 0 and continuous[c][i] for c, i in enumerate(row)) for row in sets], dtype=bool)
        redundant = ~distinct_sets(corners, min_change_px, droppable) & ~moving & seen
    return replace(found, moving=moving, redundant=redundant, clock_offsets_ms=offsets)


def _assemble(session, board, cams, results, sets, times_ms) -> SessionDetections:
    detections, errors, closeups, closeup_errors, sizes = {}, {}, {}, {}, {}
    for cam in cams:
        seen_sizes: dict[tuple[int, int], list[str]] = {}
        for kind, frames, dets, errs in (("frames", session.frames[cam], detections, errors),
                                          ("closeups", session.closeups.get(cam, ()), closeups, closeup_errors)):
            row = []
            for i, frame in enumerate(frames):
                det, size, error = results[(kind, cam, i)]
                row.append(det)
                if error is not None:
                    errs[(cam, i)] = error
                if size is not None:
                    seen_sizes.setdefault(tuple(size), []).append(frame.label)
            dets[cam] = tuple(row)
        if len(seen_sizes) > 1:
            parts = "; ".join(f"{w} x {h}: {', '.join(names[:3])}{' ...' if len(names) > 3 else ''}"
                              for (w, h), names in sorted(seen_sizes.items(), key=lambda kv: -len(kv[1])))
            raise InputError(f"camera {cam}: images of different sizes in one camera ({parts}); "
                             "each camera must deliver one image size")
        if seen_sizes:
            sizes[cam] = next(iter(seen_sizes))
    return SessionDetections(board, cams, dict(session.frames), detections, errors, closeups, closeup_errors,
                             sizes, sets, times_ms, dict(session.closeups))


def require_board_seen(detections: SessionDetections, board: Board | None = None, *,
                       only_with_hint: bool = False) -> None:
    """Raise `BoardError` naming every camera that never found the board, with a hint when a different
    board size is visible in its images (e.g. ``--board`` given as 7x4 for a 9 x 6 board).

    With ``only_with_hint``, raise only when some camera's images show another board size (a wrong
    ``--board``); images without any board are then no error.
    """
    board = board or detections.board
    problems, hinted = [], False
    for cam in detections.cameras:
        n_frames, n_close = detections.n_found(cam)
        if n_frames + n_close:
            continue
        frames = list(detections.frames[cam]) + list(detections.closeup_frames.get(cam, ()))
        flagged = ([detections.frames[cam][i] for (c, i) in detections.errors if c == cam]
                   + [detections.closeup_frames[cam][i] for (c, i) in detections.closeup_errors
                      if c == cam and cam in detections.closeup_frames])
        flagged_ids = {(f.path, f.video_index) for f in flagged}  # an unreadable or refused view gives no hint
        readable = [f for f in frames if (f.path, f.video_index) not in flagged_ids]
        hint = None
        for frame in readable[:: max(len(readable) // 3, 1)][:3]:  # a few images spread over the capture
            try:
                gray = load_gray(frame)
                hint = diagnose_charuco(gray, board) if board.is_charuco else diagnose_board(gray, board)
            except InputError:
                continue
            if hint:
                break
        where = frames[0].path.parent if frames else "(no images)"
        what = board.describe() if board.is_charuco else f"{board.cols} x {board.rows}"
        problems.append(f"camera {cam}: the {what} board was never found in its "
                        f"{len(frames)} images ({where})" + (f"; {hint}" if hint else ""))
        hinted = hinted or bool(hint)
    if problems and (hinted or not only_with_hint):
        raise BoardError("; ".join(problems))
