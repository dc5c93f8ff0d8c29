"""A review session: the session folder, its cached detections, the decision store, calibration runs.

Thin: it delegates to `cellkit.io.session`, `cellkit.io.detection`, `cellkit.core.pipeline` and the
exporters, and keeps every file it touches inside the session folder.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cellkit.core.board import Board
from cellkit.core.errors import InputError
from cellkit.core.observations import Observations
from cellkit.io.images import load_color
from cellkit.io.session import Frame, Session, read_session
from cellkit.io.store import DecisionStore, Decisions

EXPORTS_DIR = "exports"


@dataclass
class ReviewSession:
    """Everything the calibration review app works on for one session folder.

    Attributes
    ----------
    session : Session
    board : Board
    detections : cellkit.io.detection.SessionDetections
    observations : Observations
        Corners (C, S, P, 2) of every synchronised set, before any decision.
    quality : dict of (str, int) -> ViewQuality
        Per (camera, set) for the views where the board was found.
    flags : dict of (str, int) -> str
        Views whose image could not be read, with the reason.
    store : DecisionStore
        ``SESSION/.cellkit/cellkit.db``.
    """

    session: Session
    board: Board
    detections: object
    observations: Observations
    quality: dict
    flags: dict
    store: DecisionStore
    _images: OrderedDict = field(default_factory=OrderedDict, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def root(self) -> Path:
        return self.session.root

    @classmethod
    def open(cls, root: str | Path, *, executor: Executor | None = None,
             progress: Callable[[int, int], None] | None = None) -> "ReviewSession":
        """Read the session, detect corners (cached in ``SESSION/.cellkit``) and open the store.

        Parameters
        ----------
        root : path-like
            The session folder.
        executor : concurrent.futures.Executor, optional
            Where detection runs (see `cellkit.io.detection.detect_session`).
        progress : callable(done, total), optional
            Detection progress.

        Raises
        ------
        InputError
            The folder is not a readable session, or it names no board.
        """
        from cellkit.io.detection import build_observations, detect_session

        session = read_session(root)
        if session.board is None:
            raise InputError(f"{session.root / 'cellkit.toml'}: no [board] given (cols, rows, square_mm)")
        detections = detect_session(session, session.board, executor=executor, progress=progress)
        observations = build_observations(detections)
        quality, flags = view_tables(session, detections)
        return cls(session, session.board, detections, observations, quality, flags,
                   DecisionStore.for_session(session.root))

    # ---- images ----
    def frame(self, camera: str, set_index: int) -> Frame:
        """The capture of ``camera`` in synchronised set ``set_index``; LookupError when it has none."""
        c = self.session.cameras.index(camera)
        i = int(np.asarray(self.detections.sets)[set_index, c])
        if i < 0:
            raise LookupError(f"camera {camera} has no capture in set {set_index}")
        return self.session.frames[camera][i]

    def image(self, camera: str, set_index: int) -> np.ndarray:
        """RGB (H, W, 3) uint8 of a view, from a small cache shared by the widgets.

        Raises LookupError when the camera has no capture in that set, InputError when the file is
        unreadable or lies outside the session folder.
        """
        key = (camera, int(set_index))
        with self._lock:
            if key in self._images:
                self._images.move_to_end(key)
                return self._images[key]
        frame = self.frame(camera, set_index)
        if not _inside(frame.path, self.root):
            raise InputError(f"{frame.path}: outside the session folder {self.root}; not read")
        image = load_color(frame)
        with self._lock:
            self._images[key] = image
            while len(self._images) > 48:
                self._images.popitem(last=False)
        return image

    # ---- calibration ----
    def calibrate(self, decisions: Decisions | None = None, *, method: str = "ba",
                  progress: Callable[[str, float], None] | None = None):
        """Calibrate with ``decisions`` applied (default: the stored ones) and record the run.

        Returns
        -------
        cellkit.core.pipeline.CalibrationRun
        """
        from cellkit.core.pipeline import calibrate_rig
        from cellkit.io.calibration_file import write_calibration

        decisions = self.store.decisions() if decisions is None else decisions
        reference = decisions.reference or self.session.reference
        run = calibrate_rig(decisions.apply(self.observations), self.board, method=method, reference=reference,
                            disabled_pairs=frozenset(decisions.disabled_edges), factory=self.session.factory,
                            progress=progress)
        metrics = dict(run.calibration.metrics)
        metrics["disabled_pairs"] = sorted(list(p) for p in decisions.disabled_edges)
        metrics["reference"] = run.calibration.reference
        metrics["n_rejected_sets"] = len(decisions.rejected_sets)
        metrics["n_rejected_views"] = len(decisions.rejected_views)
        run_id = self.store.record_run(method, metrics)
        write_calibration(run.calibration, self.root / ".cellkit" / "runs" / f"{run_id:04d}.json")
        return run

    def export(self, calibration, fmt: str) -> list[Path]:
        """Write ``calibration`` as ``fmt`` ("cellkit" or an exporter format) under ``SESSION/.cellkit/exports``."""
        from cellkit.io.calibration_file import write_calibration
        from cellkit.io.exporters import export_calibration

        out = self.root / ".cellkit" / EXPORTS_DIR
        out.mkdir(parents=True, exist_ok=True)  # the exporters name the file inside an existing folder
        if fmt == "cellkit":
            return [write_calibration(calibration, out / "calibration.json")]
        target = out / fmt if fmt == "ros" else out
        return [Path(p) for p in export_calibration(calibration, fmt, target)]


def view_tables(session: Session, detections) -> tuple[dict, dict]:
    """Quality and failure messages per (camera, set index) from a session's detections."""
    sets = np.asarray(detections.sets)
    quality, flags = {}, {}
    for c, cam in enumerate(session.cameras):
        results = detections.detections[cam]
        errors = getattr(detections, "errors", {}) or {}
        for s, i in enumerate(sets[:, c]):
            if i < 0:
                continue
            det = results[i]
            message = errors.get((cam, int(i)))
            if message:
                flags[(cam, s)] = message
            elif det is not None and getattr(det, "quality", None) is not None:
                quality[(cam, s)] = det.quality
    return quality, flags


def _inside(path: Path, root: Path) -> bool:
    try:
        return Path(path).resolve().is_relative_to(Path(root).resolve())
    except OSError:
        return False
