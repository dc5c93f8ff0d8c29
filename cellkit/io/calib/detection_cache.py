"""Detections on disk: the per-session cache (``SESSION/.cellkit/detections.json``) and the JSON export."""

from __future__ import annotations

import json
import os
import re
from dataclasses import asdict
from pathlib import Path

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.detection.detect import Detection, ViewQuality
from cellkit.io.calib.session_detections import UNUSED_REASONS

# Bump when detection results change, so stale caches are rebuilt instead of trusted.
CACHE_FORMAT = "cellkit.detection_cache/7"  # 7: steep boards grown, a one-camera cascade without "full"
CACHE_NAME = "detections.json"
EXPORT_FORMAT = "cellkit.detections/1"


def frame_key(frame, board: Board, root: Path | None = None) -> str | None:
    """Cache key of one capture: board size, file path, video frame, file size and mtime; None if unreadable.

    The path is relative to the session folder ``root`` when given and the file lies inside it, so a
    session moved or copied with its times kept (``mv``, ``cp -a``, rsync -a) is not detected again.
    """
    try:
        st = os.stat(frame.path)
    except OSError:
        return None
    spec = f"{board.cols}x{board.rows}" + (f"|charuco:{board.dictionary}:{board.marker_mm:g}:{board.legacy_pattern:d}:"
                                           f"{board.inverted:d}" if board.is_charuco else "")
    path = Path(frame.path).resolve()
    if root is not None and path.is_relative_to(Path(root).resolve()):
        path = path.relative_to(Path(root).resolve())
    return (f"{spec}|{path.as_posix()}|{frame.video_index}|"
            f"{st.st_size}|{st.st_mtime_ns}")


def _encode(det: Detection | None, size, error: str | None) -> dict:
    entry: dict = {"size": list(size) if size is not None else None, "error": error}
    if det is not None:
        entry["pass"] = det.pass_name
        entry["thorough"] = det.thorough
        entry["reason"] = det.reason
        entry["corners"] = det.corners.tolist() if det.found else None
        entry["quality"] = asdict(det.quality) if det.quality is not None else None
    return entry


def _decode(entry: dict, n_points: int) -> tuple:
    size = tuple(int(v) for v in entry["size"]) if entry.get("size") is not None else None
    error = entry.get("error")
    if "pass" not in entry:
        return None, size, str(error)
    corners = entry.get("corners")
    quality = entry.get("quality")
    if corners is not None:
        corners = np.asarray(corners, dtype=np.float64)
        if corners.shape != (n_points, 2) or not np.isfinite(corners).any() or quality is None:
            raise ValueError("bad corners")
        q = dict(quality)
        q["coverage_cell"] = tuple(int(v) for v in q["coverage_cell"])
        quality = ViewQuality(**q)
    det = Detection(corners, quality if corners is not None else None, str(entry["pass"]), bool(entry["thorough"]),
                    str(entry.get("reason", "")))
    return det, size, error


class DetectionCache:
    """Detection results keyed by `frame_key`, read once and written back atomically."""

    def __init__(self, path: Path | None, entries: dict):
        self._path = path
        self._entries = entries
        self._dirty = False

    @classmethod
    def open(cls, state_dir: Path, *, enabled: bool = True) -> "DetectionCache":
        """Load ``state_dir/detections.json``; a missing, corrupt or outdated file gives an empty cache."""
        if not enabled:
            return cls(None, {})
        path = Path(state_dir) / CACHE_NAME
        try:
            data = json.loads(path.read_text())
            entries = data["entries"] if data.get("format") == CACHE_FORMAT else {}
            if not isinstance(entries, dict):
                entries = {}
        except (OSError, ValueError, TypeError, KeyError, AttributeError):
            entries = {}
        return cls(path, entries)

    def get(self, key: str) -> tuple | None:
        """(Detection or None, (w, h) or None, error or None) for ``key``, or None when not cached."""
        entry = self._entries.get(key)
        if entry is None:
            return None
        n_points = int(key.split("|", 1)[0].split("x")[0]) * int(key.split("|", 1)[0].split("x")[1])
        try:
            return _decode(entry, n_points)
        except (ValueError, TypeError, KeyError, AttributeError):
            return None  # a damaged entry is detected again

    def put(self, key: str, det: Detection | None, size, error: str | None) -> None:
        entry = _encode(det, size, error)
        if self._entries.get(key) != entry:
            self._entries[key] = entry
            self._dirty = True

    def save(self) -> None:
        """Write the cache if anything changed; a read-only session folder just goes uncached."""
        if self._path is None or not self._dirty:
            return
        tmp = self._path.with_name(self._path.name + f".tmp{os.getpid()}")
        try:
            self._path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps({"format": CACHE_FORMAT, "entries": self._entries}))
            os.replace(tmp, self._path)
            self._dirty = False
        except OSError:
            tmp.unlink(missing_ok=True)


def _view_record(frame, det: Detection | None, error: str | None) -> dict:
    return {"file": str(frame.path), "video_index": frame.video_index,
            "time_ms": None if not np.isfinite(frame.time_ms) else float(frame.time_ms),
            "found": bool(det is not None and det.found), "pass": det.pass_name if det is not None else None,
            "reason": (det.reason or None) if det is not None else None,
            "corners": det.corners.tolist() if det is not None and det.found else None,
            "quality": asdict(det.quality) if det is not None and det.quality is not None else None,
            "error": error}


def write_detections(detections, path: str | Path) -> Path:
    """Write a session's detections as JSON (``"format": "cellkit.detections/1"``).

    Parameters
    ----------
    detections : cellkit.io.calib.detection.SessionDetections
    path : path-like

    Returns
    -------
    Path
        The file written: board, cameras, image sizes, synchronised sets with their times on the common
        clock, the clock offsets (ms) taken off each camera's times, the sets calibration leaves out
        (``moving_sets``: the board moved; ``redundant_sets``: no new board pose), and per camera per
        capture the file, time (the camera's own clock), corners (pixels, board order) or null, the pass
        that found them, quality and error.
    """
    b = detections.board
    doc = {
        "format": EXPORT_FORMAT,
        "board": {"inner_cols": b.cols, "inner_rows": b.rows, "square_mm": b.square_mm},
        "cameras": list(detections.cameras),
        "image_sizes": {c: list(s) for c, s in detections.image_sizes.items()},
        "sets": np.asarray(detections.sets).tolist(),
        "set_times_ms": np.asarray(detections.set_times_ms).tolist(),
        "clock_offsets_ms": {c: float(detections.clock_offsets_ms.get(c, 0.0)) for c in detections.cameras},
        **{f"{flag}_sets": np.flatnonzero(np.asarray(getattr(detections, flag), dtype=bool)).tolist()
           for flag in UNUSED_REASONS},
        "views": {c: [_view_record(f, d, detections.errors.get((c, i)))
                      for i, (f, d) in enumerate(zip(detections.frames[c], detections.detections[c]))]
                  for c in detections.cameras},
        "closeups": {c: [_view_record(f, d, detections.closeup_errors.get((c, i)))
                         for i, (f, d) in enumerate(zip(detections.closeup_frames.get(c, ()), dets))]
                     for c, dets in detections.closeups.items() if dets},
    }
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1))
    return out


def _miss_reasons(detections, cam: str) -> list[tuple[str, int]]:
    """(reason, count) of a camera's captures and close-ups where the board was not found, commonest first;
    a reason's closing details in brackets (the passes tried, how many corners a cut-off board showed) are
    left out so that those misses count as one reason."""
    counts: dict[str, int] = {}
    for det in list(detections.detections[cam]) + list(detections.closeups.get(cam, ())):
        if det is not None and not det.found:
            why = re.sub(r" \([^()]*\)$", "", det.reason or "not found")
            counts[why] = counts.get(why, 0) + 1
    return sorted(counts.items(), key=lambda kv: -kv[1])


def summarize_detections(detections) -> str:
    """A few lines for people: per camera how many captures and close-ups show the board, and what failed."""
    b = detections.board
    lines = [f"board {b.cols} x {b.rows} ({b.square_mm:g} mm squares), {len(detections.cameras)} cameras, "
             f"{len(detections.sets)} synchronised sets"]
    for cam in detections.cameras:
        n_frames, n_close = detections.n_found(cam)
        size = detections.image_sizes.get(cam)
        text = f"  {cam}: board in {n_frames} / {len(detections.frames[cam])} captures"
        if detections.closeups.get(cam):
            text += f", {n_close} / {len(detections.closeups[cam])} close-ups"
        text += f", {size[0]} x {size[1]} px" if size else ", no readable image"
        lines.append(text)
        lines += [f"    {n} not found: {why}" for why, n in _miss_reasons(detections, cam)]
    errors = list(detections.errors.values()) + list(detections.closeup_errors.values())
    for message in errors[:10]:
        lines.append(f"  unreadable: {message}")
    if len(errors) > 10:
        lines.append(f"  ... and {len(errors) - 10} more unreadable images")
    return "\n".join(lines)
