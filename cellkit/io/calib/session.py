"""Reading a capture session folder (layout: README.md, "A session on disk")."""

from __future__ import annotations

import csv
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import cv2

from cellkit.core.calib.board import Board
from cellkit.core.errors import BoardError, InputError
from cellkit.io.calib.factory_config import factory_from
from cellkit.io.images import IMAGE_SUFFIXES, VIDEO_SUFFIXES
from cellkit.io.paths import refuse_outside

CONFIG_NAME = "cellkit.toml"
RESERVED_DIRS = frozenset({"intrinsics", ".cellkit", "calibration", "KP"})


@dataclass(frozen=True)
class Frame:
    """One capture of one camera: an image file, or frame ``video_index`` of a video file."""

    camera: str
    time_ms: float
    path: Path
    video_index: int | None = None

    @property
    def label(self) -> str:
        """Short human name: the file name, with the frame number for videos."""
        return self.path.name if self.video_index is None else f"{self.path.name}#{self.video_index}"


@dataclass(frozen=True)
class Session:
    """A capture session on disk.

    Parameters
    ----------
    root : Path
    cameras : tuple of str
        Camera names in rig order.
    frames : dict of str -> tuple of Frame
        Synchronisation captures per camera, sorted by time.
    closeups : dict of str -> tuple of Frame
        Optional close-up captures per camera for intrinsics (``intrinsics/<cam>/``); time is NaN.
    board : Board or None
        From ``cellkit.toml`` when given there.
    reference : str or None
    sync_tolerance_ms : float
    factory : dict of str -> (K (3, 3), dist (n,))
        Factory intrinsics per camera from ``cellkit.toml``, ``dist`` in the camera's lens model of
        ``[lens]`` there (5 coefficients for radtan, 8 rational, 4 fisheye).
    warnings : tuple of str
        Things worth telling the user that did not stop reading (ignored files, links that point
        outside the session folder or to nothing: those are never read).
    """

    root: Path
    cameras: tuple[str, ...]
    frames: dict
    closeups: dict = field(default_factory=dict)
    board: Board | None = None
    reference: str | None = None
    sync_tolerance_ms: float = 60.0
    factory: dict = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    @property
    def state_dir(self) -> Path:
        """``SESSION/.cellkit``: caches and the decision store live here."""
        return self.root / ".cellkit"


def read_config(root: Path, warnings: list[str] | None = None) -> dict:
    """Parse ``SESSION/cellkit.toml``.

    Parameters
    ----------
    root : Path
        The session folder.
    warnings : list of str, optional
        Where to say that the file is a link outside the session (or a broken one) and is not read;
        without it that is an InputError.

    Returns
    -------
    dict
        Empty when the file is absent or not read.

    Raises
    ------
    InputError
        Malformed TOML (naming the file), or a refused link when ``warnings`` is None.
    """
    path = root / CONFIG_NAME
    problem = refuse_outside(path, root)
    if problem:
        if warnings is None:
            raise InputError(problem)
        warnings.append(problem)
        return {}
    if not path.exists():
        return {}
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None


def _board_from(config: dict, path: Path) -> Board | None:
    """``[board]``: ``type = "checkerboard"`` (default; cols, rows = inner corners, square_mm) or
    ``type = "charuco"`` (columns, rows = squares, square_mm, marker_mm or marker_ratio, dictionary,
    legacy_pattern, inverted)."""
    spec = config.get("board")
    if not spec:
        return None
    kind = spec.get("type", "checkerboard")
    try:
        if kind == "charuco":
            ratio = spec.get("marker_ratio")
            marker = spec.get("marker_mm")
            return Board.charuco(int(spec["columns"]), int(spec["rows"]), float(spec["square_mm"]),
                                 marker_mm=None if marker is None else float(marker),
                                 marker_ratio=None if ratio is None else float(ratio),
                                 dictionary=str(spec.get("dictionary", "DICT_4X4_50")),
                                 legacy_pattern=bool(spec.get("legacy_pattern", False)),
                                 inverted=bool(spec.get("inverted", False)))
        if kind != "checkerboard":
            raise InputError(f"{path}: [board] type must be \"checkerboard\" or \"charuco\", got {kind!r}")
        return Board(int(spec["cols"]), int(spec["rows"]), float(spec["square_mm"]))
    except BoardError as exc:
        raise InputError(f"{path}: [board] {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        need = ("integer columns, rows (squares) and a number square_mm" if kind == "charuco"
                else "integer cols, rows and a number square_mm")
        raise InputError(f"{path}: [board] needs {need} ({exc})") from None


def _timestamps_csv(folder: Path, root: Path, warnings: list[str]) -> dict[str, float]:
    path = folder / "timestamps.csv"
    problem = refuse_outside(path, root)
    if problem:
        warnings.append(problem)
        return {}
    if not path.exists():
        return {}
    times = {}
    with path.open(newline="") as handle:
        for row in csv.DictReader(handle):
            try:
                times[row["file"]] = float(row["time_ms"])
            except (KeyError, TypeError, ValueError):
                raise InputError(f"{path}: needs columns file,time_ms with numeric times") from None
    return times


def _image_frames(camera: str, folder: Path, root: Path, warnings: list[str]) -> tuple[Frame, ...]:
    csv_times = _timestamps_csv(folder, root, warnings)
    frames, refused = [], []
    for path in sorted(folder.iterdir()):
        if path.name.startswith(".") or path.name == "timestamps.csv":
            continue
        problem = refuse_outside(path, root)
        if problem:
            refused.append(problem)
            continue
        if path.is_dir():
            continue
        if path.suffix.lower() not in IMAGE_SUFFIXES:
            warnings.append(f"{path}: ignored (not an image file: expected {', '.join(sorted(IMAGE_SUFFIXES))})")
            continue
        if path.name in csv_times:
            time_ms = csv_times[path.name]
        else:
            try:
                time_ms = float(int(path.stem))
            except ValueError:
                raise InputError(
                    f"{path}: the file stem must be the capture time in integer milliseconds "
                    "(e.g. 1702560000123.png), or list the file in a timestamps.csv beside it"
                ) from None
        frames.append(Frame(camera, time_ms, path))
    if not frames:
        raise InputError(f"{folder}: camera folder '{camera}' holds no images"
                         + "".join(f"; {why}" for why in refused[:3]))
    warnings.extend(refused)
    return tuple(sorted(frames, key=lambda f: f.time_ms))


VIDEO_TIMES_NAME = "timestamps.csv"


def _video_times(root: Path, warnings: list[str]) -> dict[str, dict[int, float]]:
    """Per-frame capture times of the videos from ``SESSION/timestamps.csv`` (columns camera,frame,time_ms;
    frame = index in the camera's video), {camera: {frame: time_ms}}; empty when there is no such file."""
    path = root / VIDEO_TIMES_NAME
    problem = refuse_outside(path, root)
    if problem:
        warnings.append(problem)
        return {}
    if not path.is_file():
        return {}
    times: dict[str, dict[int, float]] = {}
    with path.open(newline="") as handle:
        for line, row in enumerate(csv.DictReader(handle), start=2):
            try:
                time_ms = float(row["time_ms"])
                times.setdefault(str(row["camera"]), {})[int(row["frame"])] = time_ms
            except (KeyError, TypeError, ValueError):
                raise InputError(f"{path}: line {line}: needs columns camera,frame,time_ms with an integer frame "
                                 "and a numeric time") from None
            if not math.isfinite(time_ms):
                raise InputError(f"{path}: line {line}: time_ms is not a finite number")
    return times


def _video_frames(camera: str, path: Path, times: dict[int, float] | None = None) -> tuple[Frame, ...]:
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise InputError(f"{path}: the video of camera '{camera}' cannot be opened or decoded")
        count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = capture.get(cv2.CAP_PROP_FPS) or 30.0
    finally:
        capture.release()
    if count <= 0:
        raise InputError(f"{path}: the video of camera '{camera}' has no frames")
    if times:
        # per-frame times from timestamps.csv: webcams drift and drop frames, a constant rate does not hold
        beyond = sorted(i for i in times if not 0 <= i < count)
        if beyond:
            raise InputError(f"{path.parent / VIDEO_TIMES_NAME}: camera '{camera}' lists frames {beyond[:5]} but "
                             f"its video {path.name} has {count} frames")
        return tuple(sorted((Frame(camera, t, path, i) for i, t in times.items()), key=lambda f: f.time_ms))
    # Without timestamps.csv videos are synchronised by frame index: time = index * period.
    period = 1000.0 / fps if math.isfinite(fps) and fps > 0 else 1000.0 / 30.0
    return tuple(Frame(camera, i * period, path, i) for i in range(count))


def _discover_cameras(root: Path, warnings: list[str]) -> tuple[dict[str, Path], dict[str, str]]:
    """Camera sources in ``root`` by name, and the refused links (name -> why) that would have been one."""
    found, refused = {}, {}
    for path in sorted(root.iterdir()):
        if path.name.startswith(".") or path.name in RESERVED_DIRS:
            continue
        problem = refuse_outside(path, root)
        if problem:  # a folder, a video or a broken link: what would have been a camera (stat only)
            video = path.suffix.lower() in VIDEO_SUFFIXES and not path.is_dir()
            if video or path.is_dir() or not path.exists():
                warnings.append(problem)
                refused[path.stem if video else path.name] = problem
            continue
        if path.is_dir() and any(p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir()):
            found[path.name] = path
        elif path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES:
            found[path.stem] = path
    return found, refused


def read_session(root: str | Path) -> Session:
    """Read a session folder.

    Parameters
    ----------
    root : path-like
        ``SESSION/`` with optional ``cellkit.toml``, optional ``intrinsics/<cam>/*``, and per camera
        either a folder ``<cam>/`` of images named by capture time (ms) or a video ``<cam>.mp4``.
        Video frames take their capture times from ``SESSION/timestamps.csv`` (camera,frame,time_ms)
        when it exists (only the frames it lists are used), else index / frame rate.

    Returns
    -------
    Session
        Nothing outside the session folder is read: a file or folder that is a link pointing outside it
        (or to nothing) is skipped with a warning naming the link and its target (`refuse_outside`).

    Raises
    ------
    InputError
        Missing folder, malformed ``cellkit.toml``, a camera named there without captures, an empty
        camera folder, file stems that are not times; each message names the path.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: the session folder does not exist")
    warnings: list[str] = []
    config = read_config(root, warnings)
    config_path = root / CONFIG_NAME
    rig = config.get("rig", {})
    discovered, refused = _discover_cameras(root, warnings)
    names = list(rig.get("cameras") or discovered)
    if not names:
        raise InputError(f"{root}: no camera folders with images and no videos found"
                         + "".join(f"; {why}" for why in refused.values()))
    frames = {}
    video_times = _video_times(root, warnings)
    for name in names:
        source = discovered.get(name)
        if source is None:
            if name in refused:
                raise InputError(f"{config_path}: camera '{name}' is listed but {refused[name]}")
            folder = root / name
            if folder.is_dir():
                raise InputError(f"{folder}: camera folder '{name}' holds no images")
            raise InputError(f"{config_path}: camera '{name}' is listed but {folder} does not exist")
        frames[name] = (_video_frames(name, source, video_times.get(name)) if source.is_file()
                        else _image_frames(name, source, root, warnings))
    for path in sorted(root.iterdir()):
        if (path.is_dir() and path.name not in discovered and path.name not in names and path.name not in refused
                and not path.name.startswith(".") and path.name not in RESERVED_DIRS):
            warnings.append(f"{path}: ignored (the folder holds no images, so it is not used as a camera)")
    closeups = {}
    for name in names:
        folder = root / "intrinsics" / name
        problem = refuse_outside(folder, root)
        if problem:
            warnings.append(problem)
        elif folder.is_dir():
            paths = []
            for p in sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES):
                problem = refuse_outside(p, root)
                if problem:
                    warnings.append(problem)
                else:
                    paths.append(p)
            closeups[name] = tuple(Frame(name, float("nan"), p) for p in paths)
    reference = rig.get("reference")
    if reference is not None and reference not in names:
        raise InputError(f"{config_path}: reference camera '{reference}' is not one of {', '.join(names)}")
    tolerance = float(rig.get("sync_tolerance_ms", 60.0))
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise InputError(f"{config_path}: sync_tolerance_ms must be a positive number")
    return Session(
        root=root,
        cameras=tuple(names),
        frames=frames,
        closeups=closeups,
        board=_board_from(config, config_path),
        reference=reference,
        sync_tolerance_ms=tolerance,
        factory=factory_from(config, config_path),
        warnings=tuple(dict.fromkeys(warnings)),  # a link above several paths is named once
    )
