"""A review session: the session folder, its cached detections, the decision store, calibration runs.

Thin: it delegates to `cellkit.io.calib.session`, `cellkit.io.calib.detection`, `cellkit.core.calib.pipeline` and the
exporters, and keeps every file it touches inside the session folder (`cellkit.io.paths.refuse_outside`
decides which paths of the session may be read).
"""

from __future__ import annotations

import threading
import zipfile
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.errors import CellkitError, InputError
from cellkit.core.calib.observations import Observations
from cellkit.io.images import load_color
from cellkit.io.paths import refuse_outside
from cellkit.io.calib.session import Frame, Session, read_session
from cellkit.io.calib.store import DecisionStore, Decisions

EXPORTS_DIR = "exports"
RUNS_DIR = "runs"
RUN_ARRAYS = ("residuals", "outliers", "board_R", "board_t", "tree")


@dataclass(frozen=True)
class StoredRun:
    """What the review shows of a calibration read back from the session folder (the fields of
    `cellkit.core.calib.pipeline.CalibrationRun` the widgets use).

    Parameters
    ----------
    calibration : Calibration
    residuals : ndarray, shape (C, S, P, 2), px, or None
        None when a run's arrays cannot be read; for ``calibration.json`` (of ``cellkit calibrate``) they are
        computed on opening (`cellkit.io.calib.reprojection.reproject_calibration`).
    outliers : ndarray, shape (C, S, P), bool, or None
    board_R : ndarray, shape (S, 3, 3), or None
    board_t : ndarray, shape (S, 3), mm, or None
    tree : tuple of (str, str)
    run_id : int or None
        The store's run id; None for the session's ``calibration.json``.
    source : Path
        The calibration file it came from.
    """

    calibration: object
    residuals: np.ndarray | None
    outliers: np.ndarray | None
    board_R: np.ndarray | None
    board_t: np.ndarray | None
    tree: tuple
    run_id: int | None
    source: Path


@dataclass
class ReviewSession:
    """Everything the calibration review app works on for one session folder.

    Attributes
    ----------
    session : Session
    board : Board
    detections : cellkit.io.calib.detection.SessionDetections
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
    _reprojected: dict = field(default_factory=dict, repr=False)  # calibration.json's residuals, per version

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
            Where detection runs (see `cellkit.io.calib.detection.detect_session`).
        progress : callable(done, total), optional
            Detection progress.

        Raises
        ------
        InputError
            The folder is not a readable session, or it names no board.
        """
        from cellkit.io.calib.detection import build_observations, detect_session

        session = read_session(root)
        if session.board is None:
            raise InputError(f"{session.root / 'cellkit.toml'}: no [board] given (cols, rows, square_mm)")
        detections = detect_session(session, session.board, executor=executor, progress=progress)
        observations = build_observations(detections)
        quality, flags = view_tables(session, detections)
        review = cls(session, session.board, detections, observations, quality, flags,
                     DecisionStore.for_session(session.root))
        review.latest_run()  # a calibration.json alone has its residuals computed now, not on the first page
        return review

    def missing(self) -> dict:
        """{(camera, set index): reason} for the synchronised sets that hold no capture of the camera."""
        sets = np.asarray(self.detections.sets)
        tol = self.session.sync_tolerance_ms
        return {(cam, int(s)): f"no {cam} capture within {tol:g} ms of set {s}"
                for c, cam in enumerate(self.session.cameras) for s in np.flatnonzero(sets[:, c] < 0)}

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
        refused = refuse_outside(frame.path, self.root)
        if refused:
            raise InputError(refused)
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

        Cameras with depth frames have their depth camera refined with the rig (`cellkit.io.sensors.depth_rig`).
        The depth and hand-eye results of the calibration it replaces (the newest run, else ``calibration.json``)
        are not dropped: what cannot be re-run is kept and marked stale
        (`cellkit.io.sensors.sensor_refresh.refresh_sensors`).

        Returns
        -------
        cellkit.core.calib.pipeline.CalibrationRun
        """
        import dataclasses

        from cellkit.core.calib.pipeline import calibrate_rig
        from cellkit.io.calib.lens_config import lens_models
        from cellkit.io.calibration_file import write_calibration
        from cellkit.io.sensors.depth import read_depth_cameras
        from cellkit.io.sensors.depth_rig import RigDepth
        from cellkit.io.sensors.sensor_refresh import refresh_sensors

        decisions = self.store.decisions() if decisions is None else decisions
        reference = decisions.reference or self.session.reference
        previous, _ = self.latest_run()
        try:
            depth = RigDepth(self.session, self.board, self.detections) if read_depth_cameras(self.session) else None
        except CellkitError:  # a broken [depth] setup: refresh_sensors keeps the earlier results and says why
            depth = None
        run = calibrate_rig(decisions.apply(self.observations), self.board, method=method, reference=reference,
                            disabled_pairs=frozenset(decisions.disabled_edges), factory=self.session.factory,
                            progress=progress, lens=lens_models(self.session), point_sensors=depth)
        if depth is not None:  # the depth cameras refined with the rig
            run = dataclasses.replace(run, calibration=dataclasses.replace(run.calibration, depth=depth.results(
                run.sensors, run.calibration.cameras, run.board_R, run.board_t)))
        made_by = ("no earlier calibration" if previous is None else "calibration.json" if previous.run_id is None
                   else f"run {previous.run_id}")
        run = dataclasses.replace(run, calibration=refresh_sensors(
            run.calibration, None if previous is None else previous.calibration, self.session, self.board,
            self.detections, made_by=made_by))
        metrics = dict(run.calibration.metrics)
        metrics["disabled_pairs"] = sorted(list(p) for p in decisions.disabled_edges)
        metrics["reference"] = run.calibration.reference
        metrics["n_rejected_sets"] = len(decisions.rejected_sets)
        metrics["n_rejected_views"] = len(decisions.rejected_views)
        run_id = self.store.record_run(method, metrics)
        json_path = self._run_path(run_id)
        write_run_arrays(run, json_path.with_suffix(".npz"))  # before the JSON: a run with a JSON is whole
        write_calibration(run.calibration, json_path)
        return run

    def _run_path(self, run_id: int) -> Path:
        return self.root / ".cellkit" / RUNS_DIR / f"{run_id:04d}.json"

    def run_complete(self, run_id: int | None) -> bool:
        """True when run ``run_id``'s files are written (its JSON is written last)."""
        return run_id is not None and self._run_path(run_id).is_file()

    def latest_run(self) -> tuple[StoredRun | None, str]:
        """The newest stored calibration run, or else the session's ``calibration.json``.

        Returns
        -------
        run : StoredRun or None
            None when there is nothing to show, or it cannot be read.
        note : str
            "" when all is well; otherwise what is missing or unreadable, in words for the page.
        """
        from cellkit.io.calibration_file import read_calibration

        runs = self.store.runs()
        if runs:
            run_id = int(runs[-1]["id"])
            path = self._run_path(run_id)
            try:
                _require_inside(path, self.root)
                calibration = read_calibration(path)
            except (InputError, OSError, ValueError) as exc:
                return None, f"The last calibration (run {run_id}) cannot be read ({exc}); calibrate again."
            try:
                _require_inside(path.with_suffix(".npz"), self.root)
                arrays = read_run_arrays(path.with_suffix(".npz"), self.observations.corners.shape)
            except (InputError, OSError, ValueError) as exc:
                return (_stored(calibration, {}, run_id, path),
                        f"Run {run_id}: its residuals cannot be read ({exc}); calibrate again to see them.")
            return _stored(calibration, arrays, run_id, path), ""
        path = self.root / "calibration.json"
        refused = refuse_outside(path, self.root)
        if refused:
            return None, f"{refused}; calibrate to make a new one."
        if not path.is_file():
            return None, ""
        try:
            calibration = read_calibration(path)
        except (InputError, OSError, ValueError) as exc:
            return None, f"calibration.json cannot be read ({exc}); calibrate to make a new one."
        if sorted(calibration.names) != sorted(self.observations.cameras):
            return None, (f"calibration.json names cameras {', '.join(calibration.names)}, not this session's "
                          f"{', '.join(self.observations.cameras)}; calibrate to make a new one.")
        from cellkit.io.calib.reprojection import reproject_file

        arrays = reproject_file(calibration, self.observations, self.board, path, self._reprojected, self._lock)
        return _stored(calibration, arrays, None, path), (
            "Showing calibration.json (from cellkit calibrate). Its residuals were computed on opening: the "
            "detected corners reprojected with its cameras and each set's board pose fitted to them (PnP).")

    def export(self, calibration, fmt: str) -> list[Path]:
        """Write ``calibration`` as ``fmt`` ("cellkit" or an exporter format) under ``SESSION/.cellkit/exports``."""
        return _write_export(calibration, fmt, self.root / ".cellkit" / EXPORTS_DIR)

    @staticmethod
    def export_file(calibration, fmt: str) -> tuple[str, bytes]:
        """``calibration`` as ``fmt``, for a download: (file name, contents); formats that write several files
        (ROS) come as one ``.zip``. Nothing is written to the session.

        Raises CellkitError when the format cannot hold the calibration (e.g. Kalibr and rational lenses).
        """
        import io
        import tempfile

        with tempfile.TemporaryDirectory(prefix="cellkit-export-") as tmp:
            paths = sorted(_write_export(calibration, fmt, Path(tmp)))
            if len(paths) == 1:
                return paths[0].name, paths[0].read_bytes()
            buffer = io.BytesIO()
            with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
                for p in paths:
                    archive.write(p, p.relative_to(tmp))
            return f"calibration_{fmt}.zip", buffer.getvalue()


def _write_export(calibration, fmt: str, out: Path) -> list[Path]:
    from cellkit.io.calibration_file import write_calibration
    from cellkit.io.exporters import export_calibration

    out.mkdir(parents=True, exist_ok=True)  # the exporters name the file inside an existing folder
    if fmt == "cellkit":
        return [write_calibration(calibration, out / "calibration.json")]
    return [Path(p) for p in export_calibration(calibration, fmt, out / fmt if fmt == "ros" else out)]


def write_run_arrays(run, path: str | Path) -> Path:
    """Write what the review needs of a `CalibrationRun` beyond its calibration, atomically, as ``.npz``.

    Parameters
    ----------
    run : CalibrationRun
        Its residuals (C, S, P, 2) px, outliers (C, S, P) bool, board_R (S, 3, 3), board_t (S, 3) mm
        and tree ((parent, child), ...) are written.
    path : path-like
        Destination ending in ``.npz``; replaced only once the new file is complete.
    """
    from cellkit.io.writing import replacing

    path = Path(path)
    tree = np.array([[str(a), str(b)] for a, b in run.tree], dtype=str).reshape(-1, 2)
    with replacing(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, residuals=np.asarray(run.residuals, float), outliers=np.asarray(run.outliers, bool),
                            board_R=np.asarray(run.board_R, float), board_t=np.asarray(run.board_t, float), tree=tree)
    return path


def read_run_arrays(path: str | Path, corners_shape: tuple[int, ...]) -> dict:
    """Read `write_run_arrays` output and check it fits observations of shape ``corners_shape`` (C, S, P, 2).

    Raises
    ------
    InputError
        The file is missing, not an ``.npz``, lacks an array or has the wrong shapes.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: missing")
    C, S, P, _ = corners_shape
    expected = dict(residuals=(C, S, P, 2), outliers=(C, S, P), board_R=(S, 3, 3), board_t=(S, 3))
    try:
        with open(path, "rb") as f:  # our handle: np.load leaks its own when the zip is broken
            data = np.load(f, allow_pickle=False)
            if not hasattr(data, "files"):
                raise ValueError("a single array, not an .npz archive")
            arrays = {k: data[k] for k in RUN_ARRAYS}
    except (KeyError, ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(f"{path}: not a readable run file ({exc})") from None
    for key, shape in expected.items():
        if arrays[key].shape != shape:
            raise InputError(f"{path}: {key} has shape {arrays[key].shape}, this session needs {shape}")
    if arrays["tree"].ndim != 2 or arrays["tree"].shape[1:] != (2,):
        raise InputError(f"{path}: tree has shape {arrays['tree'].shape}, needs (n, 2)")
    return arrays


def _stored(calibration, arrays: dict, run_id: int | None, source: Path) -> StoredRun:
    tree = arrays.get("tree")
    if tree is None:  # a calibration file alone: the metrics may still name the tree
        tree = calibration.metrics.get("tree") or ()
    return StoredRun(calibration, arrays.get("residuals"), arrays.get("outliers"), arrays.get("board_R"),
                     arrays.get("board_t"), tuple(tuple(str(x) for x in e) for e in tree), run_id, source)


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


def _require_inside(path: Path, root: Path) -> None:
    """InputError (with the message of `refuse_outside`) when ``path`` may not be read as part of ``root``."""
    refused = refuse_outside(path, root)
    if refused:
        raise InputError(refused)
