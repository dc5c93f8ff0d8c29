"""Run a pose estimator over images or videos and write ``KP/<camera>/<frame>.json`` on any executor.

Every frame's file is written as soon as it is computed, so a failure (a video that stops decoding)
loses nothing already done; ``resume`` skips frames whose file exists.
"""

from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path

import cv2

from cellkit.core.errors import InputError
from cellkit.core.people.estimators import MoveNet, detect_tracked
from cellkit.io.people.keypoints import frame_number, write_openpose_json

VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v"}
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}
CHUNK = 50


@dataclass(frozen=True)
class Source:
    """One camera's input: a video, or image files with their frame numbers."""

    camera: str
    video: Path | None = None
    images: tuple[tuple[int, Path], ...] = ()


def _images(folder: Path) -> tuple[tuple[int, Path], ...]:
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    try:
        return tuple((frame_number(p), p) for p in files)
    except InputError:  # names without frame numbers: number them in sorted order
        return tuple(enumerate(files))


def find_sources(root: str | Path) -> list[Source]:
    """Cameras in ``root``: a video or image file (camera = its stem); a folder of videos (one camera each),
    of camera sub-folders with images, or of images (camera = the folder name)."""
    root = Path(root)
    if root.is_file():
        if root.suffix.lower() in VIDEO_SUFFIXES:
            return [Source(root.stem, video=root)]
        if root.suffix.lower() in IMAGE_SUFFIXES:
            return [Source(root.stem, images=((0, root),))]
        raise InputError(f"{root}: not a video or image file ({', '.join(sorted(VIDEO_SUFFIXES | IMAGE_SUFFIXES))})")
    if not root.is_dir():
        raise InputError(f"{root}: input does not exist")
    sources = [Source(p.stem, video=p) for p in sorted(root.iterdir()) if p.suffix.lower() in VIDEO_SUFFIXES]
    sources += [Source(d.name, images=_images(d)) for d in sorted(root.iterdir()) if d.is_dir() and _images(d)]
    if not sources and _images(root):
        sources = [Source(root.name, images=_images(root))]
    if not sources:
        raise InputError(f"{root}: no videos, image folders or images found")
    return sources


def video_length(path: Path) -> int:
    """Frame count of a video; InputError naming the file when it cannot be opened."""
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise InputError(f"{path}: the video cannot be opened or decoded")
        n = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        ok, _ = capture.read()
        if not ok:
            raise InputError(f"{path}: the video cannot be opened or decoded")
        return n
    finally:
        capture.release()


_ESTIMATORS: dict = {}


def _estimator(model: str, folder, options: tuple):
    from cellkit.io.people.models import load_estimator

    key = (model, folder, options)
    if key not in _ESTIMATORS:  # once per worker process
        _ESTIMATORS[key] = load_estimator(model, folder, **dict(options))
    return _ESTIMATORS[key]


def _run_chunk(task) -> tuple[int, str | None]:
    """Estimate poses for frames of one source and write them; (frames written, error or None)."""
    model, folder, options, source, frames, out, resume, track = task
    estimator = _estimator(model, folder, options)
    done = 0
    target = Path(out) / source.camera
    previous = None        # the operator in the frame before, when tracking (a chunk starts from the whole view)

    def people(bgr):
        nonlocal previous
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if track is None:
            return estimator(rgb).keypoints
        det, previous = detect_tracked(estimator, rgb, previous, crop_size=track)
        return det.keypoints

    try:
        if source.video is not None:
            capture = cv2.VideoCapture(str(source.video))
            capture.set(cv2.CAP_PROP_POS_FRAMES, frames[0])
            for index in frames:
                ok, bgr = capture.read()
                if not ok:
                    raise InputError(f"{source.video}: cannot decode frame {index} of the video")
                path = target / f"{index:06d}.json"
                if not (resume and path.exists()):
                    write_openpose_json(path, people(bgr))
                else:
                    previous = None
                done += 1
            capture.release()
        else:
            for index, image in frames:
                path = target / f"{index:06d}.json"
                if not (resume and path.exists()):
                    bgr = cv2.imread(str(image), cv2.IMREAD_COLOR)
                    if bgr is None:
                        raise InputError(f"{image}: cannot decode the image")
                    write_openpose_json(path, people(bgr))
                else:
                    previous = None
                done += 1
    except InputError as exc:
        return done, str(exc)
    return done, None


def estimate_poses(root: str | Path, out: str | Path, model: str = "movenet", model_folder=None,
                   executor: Executor | None = None, progress=None, resume: bool = False, track: int | None = None,
                   **options) -> int:
    """Run ``model`` over every camera found in ``root``; write OpenPose JSON in the model's schema.

    Parameters
    ----------
    root : path
        See `find_sources`.
    out : path
        ``out/<camera>/<frame>.json`` (frame = video frame index, or the image's frame number).
    model : {"movenet", "movenet-int8", "blazepose"}
    executor : concurrent.futures.Executor, optional
        Chunks of frames run on it (each worker loads the model once); in-process when None.
    progress : callable (done, total), optional
    resume : bool
        Keep existing files instead of recomputing them.
    track : int, optional
        MoveNet only: look for the people only in a crop around the previous frame's operator, fed to the
        network at this longer side (px, e.g. 192; see `detect_tracked`), the whole view on a chunk's first
        frame and whenever the operator is lost. Such a frame's file lists only the people in the crop.
    options
        Passed to the estimator (e.g. ``input_size`` for MoveNet, ``max_people`` for BlazePose).

    Returns
    -------
    int
        Frames written or kept.

    Raises
    ------
    InputError
        After every chunk has run: the sources that failed (undecodable video, unreadable image), with the
        number of frames of each that were written before.
    """
    from cellkit.io.people.models import load_estimator

    first = load_estimator(model, model_folder, **options)   # fail early on a missing or wrong model
    if track is not None and not isinstance(first, MoveNet):
        raise InputError(f"tracking crops (track={track}) need MoveNet, not {model}")
    tasks, problems = [], []
    for source in find_sources(root):
        if source.video is not None:
            try:
                n = video_length(source.video)
            except InputError as exc:
                problems.append(str(exc))
                continue
            chunks = [list(range(s, min(s + CHUNK, n))) for s in range(0, n, CHUNK)]
        else:
            chunks = [list(source.images[s:s + CHUNK]) for s in range(0, len(source.images), CHUNK)]
        key = tuple(sorted(options.items()))
        tasks += [(model, model_folder, key, source, chunk, str(out), resume, track) for chunk in chunks if chunk]
    total = sum(len(t[4]) for t in tasks)
    results = executor.map(_run_chunk, tasks) if executor is not None else map(_run_chunk, tasks)
    written = 0
    for done, error in results:
        written += done
        if error:
            problems.append(f"{error} ({done} frames of that part written)")
        if progress is not None:
            progress(written, total)
    if problems:
        raise InputError(f"{len(problems)} input(s) failed, {written} frames written to {out}: " + "; ".join(problems))
    return written

