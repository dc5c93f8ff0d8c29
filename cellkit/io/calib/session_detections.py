"""What detection found in a session (`SessionDetections`) and the corner arrays calibration works on."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.sync import set_times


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
        Mean capture time of each set, ms, on the common clock (``clock_offsets_ms`` taken off).
    moving : ndarray of bool, shape (n_sets,)
        Sets in which some camera's board moved more than ``max_motion_px`` to a neighbouring frame
        (`cellkit.core.calib.sync.moving_sets`); `build_observations` leaves them out.
    clock_offsets_ms : dict of str -> float
        The clock offset each camera's times were corrected by before synchronising.
    redundant : ndarray of bool, shape (n_sets,)
        In sessions with videos, sets of continuous video (`cellkit.core.calib.sync.continuous_frames`)
        that show no board pose new against the sets kept before them (`cellkit.core.calib.sync.
        distinct_sets`, ``min_change_px``); `build_observations` leaves them out. All False for sessions
        of stills and for videos whose frames lie farther apart than the sync tolerance.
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
    moving: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    clock_offsets_ms: dict = field(default_factory=dict)
    redundant: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def n_found(self, camera: str) -> tuple[int, int]:
        """(synchronised captures, close-ups) of ``camera`` in which the board was found."""
        def count(items):
            return sum(1 for d in items if d is not None and d.found)
        return count(self.detections[camera]), count(self.closeups.get(camera, ()))


#: Why `build_observations` leaves a set out, by the `SessionDetections` flag that marks it.
UNUSED_REASONS = {"moving": "board moving", "redundant": "no new pose"}


def unused_views(detections: SessionDetections) -> dict[tuple[str, int], str]:
    """{(camera, set index): reason} for the views whose board was found but whose set calibration
    leaves out (``moving``: "board moving", ``redundant``: "no new pose")."""
    out = {}
    for flag, reason in UNUSED_REASONS.items():
        marked = np.asarray(getattr(detections, flag), dtype=bool)
        for s in np.flatnonzero(marked):
            for c, cam in enumerate(detections.cameras):
                i = int(detections.sets[s, c])
                det = detections.detections[cam][i] if i >= 0 else None
                if det is not None and det.found:
                    out.setdefault((cam, int(s)), reason)
    return out


def missed_views(detections: SessionDetections) -> dict[tuple[str, int], str]:
    """{(camera, set index): why the board was not found} for the captures of the synchronised sets in which
    detection found no board (`cellkit.core.calib.detection.detect.Detection.reason`)."""
    out = {}
    for s, row in enumerate(np.asarray(detections.sets)):
        for c, cam in enumerate(detections.cameras):
            det = detections.detections[cam][int(row[c])] if row[c] >= 0 else None
            if det is not None and not det.found and det.reason:
                out[(cam, s)] = det.reason
    return out


def frame_corners(detections: SessionDetections, camera: str) -> np.ndarray:
    """Corners (n_frames, P, 2) of every synchronisation capture of ``camera``, NaN where not found."""
    n_points = detections.board.n_corners
    return np.array([d.corners if d is not None and d.found else np.full((n_points, 2), np.nan)
                     for d in detections.detections[camera]]).reshape(-1, n_points, 2)


def build_observations(detections: SessionDetections, sets: np.ndarray | None = None,
                       keep_all: bool = False) -> Observations:
    """The corner array every calibration step works on.

    Parameters
    ----------
    detections : SessionDetections
    sets : ndarray, shape (n_sets, n_cameras), int, optional
        Synchronised sets (frame index per camera, -1 = none); default ``detections.sets``.
    keep_all : bool
        Keep the sets marked ``detections.moving`` or ``detections.redundant`` (only with the default
        ``sets``); by default they are unseen: views of a moving board taken at slightly different
        times disagree, and a video's repeats of one board pose add time, not information.

    Returns
    -------
    Observations
        corners (n_cameras, n_sets, n_points, 2) with NaN where unseen or unreadable, the mean capture time
        of each set on the common clock (``clock_offsets_ms`` taken off), and per-camera close-ups
        (n_views, n_points, 2) aligned with the session's close-ups (NaN rows where the board was not found).
    """
    moving = None
    if sets is None and not keep_all and len(detections.moving):
        moving = detections.moving | (detections.redundant if len(detections.redundant) else False)
    sets = np.asarray(detections.sets if sets is None else sets)
    cams = detections.cameras
    n_points = detections.board.n_corners
    corners = np.full((len(cams), len(sets), n_points, 2), np.nan)
    for c, cam in enumerate(cams):
        for s, i in enumerate(sets[:, c]):
            det = detections.detections[cam][i] if i >= 0 else None
            if det is not None and det.found and not (moving is not None and moving[s]):
                corners[c, s] = det.corners
    times = [np.array([f.time_ms for f in detections.frames[c]], dtype=np.float64) for c in cams]
    offsets = np.array([detections.clock_offsets_ms.get(c, 0.0) for c in cams])
    closeups = {}
    for cam in cams:
        views = detections.closeups.get(cam, ())
        if views:
            closeups[cam] = np.stack([d.corners if d is not None and d.found else np.full((n_points, 2), np.nan)
                                      for d in views])
    sizes = tuple(tuple(detections.image_sizes.get(cam, (0, 0))) for cam in cams)
    return Observations(cams, sizes, corners, set_times(sets, times, offsets), closeups)
