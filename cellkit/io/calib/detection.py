"""Corner detection over a whole session, on any `concurrent.futures.Executor`, cached in ``SESSION/.cellkit``.

Cascade across cameras: every capture gets the cheap passes; the thorough passes run only on captures of
synchronised sets in which some other camera found the board (where they can pay off) and on close-ups.
"""

from __future__ import annotations

import math
import multiprocessing
import os
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.charuco import detect_charuco, diagnose_charuco
from cellkit.core.calib.board_search import candidate_boxes, looks_like_board
from cellkit.core.calib.detect import (CHEAP_PASSES, CLOSEUP_PASSES, THOROUGH_PASSES, Detection, detect_corners,
                                 diagnose_board)
from cellkit.core.errors import BoardError, InputError
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.sync import set_times, synchronise
from cellkit.io.calib.detection_cache import CACHE_NAME, DetectionCache, frame_key, summarize_detections, write_detections
from cellkit.io.images import load_gray
from cellkit.io.paths import refuse_outside

Progress = Callable[[int, int], None]
__all__ = ["SessionDetections", "detect_session", "build_observations", "require_board_seen",
           "summarize_detections", "write_detections"]
_INLINE_BELOW = 8  # so few captures are detected in this process: starting a pool costs more


@dataclass(frozen=True)
class SessionDetections:
    """Detections of every capture of a session.

    Parameters
    ----------
    board : Board
    cameras : tuple of str
    frames : dict of str -> tuple of Frame
        The session's synchronisation captures per camera (the order of ``detections``).
    detections : dict of str -> tuple of (Detection or None)
        Per camera per frame; None where the image could not be read (see ``errors``).
    errors : dict of (str, int) -> str
        (camera, frame index) -> why the capture could not be read; the view is flagged, the run goes on.
    closeups : dict of str -> tuple of (Detection or None)
        Per camera, aligned with ``Session.closeups``.
    closeup_errors : dict of (str, int) -> str
    image_sizes : dict of str -> (int, int)
        (width, height) per camera; absent for a camera none of whose images could be read.
    sets : ndarray, shape (n_sets, n_cameras), int
        Frame index of each camera in each synchronised set, -1 = no capture.
    set_times_ms : ndarray, shape (n_sets,)
    """

    board: Board
    cameras: tuple[str, ...]
    frames: dict
    detections: dict
    errors: dict
    closeups: dict
    closeup_errors: dict
    image_sizes: dict
    sets: np.ndarray
    set_times_ms: np.ndarray
    closeup_frames: dict = field(default_factory=dict)

    def n_found(self, camera: str) -> tuple[int, int]:
        """(synchronised captures, close-ups) of ``camera`` in which the board was found."""
        def count(items):
            return sum(1 for d in items if d is not None and d.found)
        return count(self.detections[camera]), count(self.closeups.get(camera, ()))


def _cheap(gray: np.ndarray, board: Board) -> tuple[Detection, list | None]:
    """The cheap cascade, also returning the ROI candidates it computed (None when it did not need them).

    A ChArUco board runs its whole cascade here (`cellkit.core.calib.charuco`): it has no costly misses to defer.
    """
    if board.is_charuco:
        return detect_charuco(gray, board), None
    det = detect_corners(gray, board, passes=CHEAP_PASSES[:1])  # the pyramid pass needs no candidates
    if det.found:
        return det, None
    boxes = candidate_boxes(gray, board.n_corners)
    return detect_corners(gray, board, passes=CHEAP_PASSES[1:], boxes=boxes), boxes


def _detect_batch(items: list, board: Board) -> list[tuple]:
    """Worker: load and detect a batch of (frame, passes, boxes) items (passes None = the cheap cascade).

    Returns (Detection or None, (w, h) or None, error or None, candidate boxes or None) per item;
    unreadable images become error strings.
    """
    if multiprocessing.parent_process() is not None:
        cv2.setNumThreads(1)  # one process per core already; OpenCV's own threads would oversubscribe
    out = []
    for frame, passes, boxes in items:
        try:
            gray = load_gray(frame)
        except InputError as exc:
            out.append((None, None, str(exc), None))
            continue
        size = (int(gray.shape[1]), int(gray.shape[0]))
        try:
            if passes is None:
                det, candidates = _cheap(gray, board)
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
                   cache: bool = True) -> SessionDetections:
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
    """
    board.require_unambiguous()
    cams = tuple(session.cameras)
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
        keys[(kind, cam, i)] = key = frame_key(frame, board)
        hit = store.get(key) if key is not None else None
        if hit is not None:
            results[(kind, cam, i)] = hit
    todo = [v for v in views if (v[0], v[1], v[2]) not in results]
    total = len(todo)
    if progress:
        progress(0, total)
    candidates = {}  # ROI candidates of this run's cheap pass: the thorough pass reuses them
    for v, res in zip(todo, _run([(v[3], None, None) for v in todo], board, executor, progress, 0, total)):
        results[(v[0], v[1], v[2])] = res[:3]
        candidates[(v[0], v[1], v[2])] = res[3]
    done = total

    times = [np.array([f.time_ms for f in session.frames[c]], dtype=np.float64) for c in cams]
    sets = synchronise(times, session.sync_tolerance_ms)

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
        if found[s].any():
            retry += [("frames", cams[c], int(i)) for c, i in enumerate(row)
                      if i >= 0 and not found[s, c] and missed("frames", cams[c], int(i))]
    # the thorough pass for synchronised captures works on the ROI candidates: none board-like, nothing to try
    for r in [r for r in retry if r[0] == "frames" and candidates.get(r) is not None
              and not any(looks_like_board(box) for box in candidates[r])]:
        _, size, _ = results[r]
        results[r] = (Detection(None, None, "", True), size, None)
        retry.remove(r)
    if retry:
        frames_of = {"frames": session.frames, "closeups": session.closeups}
        items = [(frames_of[k][c][i], CLOSEUP_PASSES if k == "closeups" else THOROUGH_PASSES, candidates.get((k, c, i)))
                 for k, c, i in retry]
        total += len(items)
        for r, res in zip(retry, _run(items, board, executor, progress, done, total)):
            results[r] = res[:3]
    if progress:
        progress(total, total)

    for view, key in keys.items():
        if key is not None:
            store.put(key, *results[view])
    store.save()
    return _assemble(session, board, cams, results, sets, times)


def _assemble(session, board, cams, results, sets, times) -> SessionDetections:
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
                             sizes, sets, set_times(sets, times), dict(session.closeups))


def build_observations(detections: SessionDetections, sets: np.ndarray | None = None) -> Observations:
    """The corner array every calibration step works on.

    Parameters
    ----------
    detections : SessionDetections
    sets : ndarray, shape (n_sets, n_cameras), int, optional
        Synchronised sets (frame index per camera, -1 = none); default ``detections.sets``.

    Returns
    -------
    Observations
        corners (n_cameras, n_sets, n_points, 2) with NaN where unseen or unreadable, the mean capture time
        of each set, and per-camera close-ups (n_views, n_points, 2) aligned with the session's close-ups
        (NaN rows where the board was not found).
    """
    sets = np.asarray(detections.sets if sets is None else sets)
    cams = detections.cameras
    n_points = detections.board.n_corners
    corners = np.full((len(cams), len(sets), n_points, 2), np.nan)
    for c, cam in enumerate(cams):
        for s, i in enumerate(sets[:, c]):
            det = detections.detections[cam][i] if i >= 0 else None
            if det is not None and det.found:
                corners[c, s] = det.corners
    times = [np.array([f.time_ms for f in detections.frames[c]], dtype=np.float64) for c in cams]
    closeups = {}
    for cam in cams:
        views = detections.closeups.get(cam, ())
        if views:
            closeups[cam] = np.stack([d.corners if d is not None and d.found else np.full((n_points, 2), np.nan)
                                      for d in views])
    sizes = tuple(tuple(detections.image_sizes.get(cam, (0, 0))) for cam in cams)
    return Observations(cams, sizes, corners, set_times(sets, times), closeups)


def require_board_seen(detections: SessionDetections, board: Board | None = None) -> None:
    """Raise `BoardError` naming every camera that never found the board, with a hint when a different
    board size is visible in its images (e.g. ``--board`` given as 7x4 for a 9 x 6 board).
    """
    board = board or detections.board
    problems = []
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
    if problems:
        raise BoardError("; ".join(problems))
