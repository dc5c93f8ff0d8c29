"""Reading images and video frames, with errors that name the file and what is wrong."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from cellkit.core.errors import InputError

IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"})
VIDEO_SUFFIXES = frozenset({".mp4", ".avi", ".mov", ".mkv"})

_SIGNATURES = {
    ".png": b"\x89PNG\r\n\x1a\n",
    ".jpg": b"\xff\xd8",
    ".jpeg": b"\xff\xd8",
}


def _check_complete(path: Path, data: bytes) -> None:
    """Refuse empty, mislabelled or truncated files that OpenCV would decode silently or half."""
    if not data:
        raise InputError(f"{path}: the file is empty")
    suffix = path.suffix.lower()
    signature = _SIGNATURES.get(suffix)
    if signature is not None and not data.startswith(signature):
        raise InputError(f"{path}: not a {suffix[1:].upper()} image (wrong file signature)")
    if suffix == ".png" and b"IEND" not in data[-16:]:
        raise InputError(f"{path}: truncated PNG (no IEND chunk at the end)")
    if suffix in (".jpg", ".jpeg") and b"\xff\xd9" not in data[-64:]:
        raise InputError(f"{path}: truncated JPEG (no end-of-image marker)")


def _decode(path: Path, flags: int) -> np.ndarray:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: the image file does not exist") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the file ({exc.strerror})") from None
    _check_complete(path, data)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if image is None:
        raise InputError(f"{path}: OpenCV cannot decode this file as an image")
    return image


def read_video_frame(path: Path, index: int, *, color: bool) -> np.ndarray:
    """Frame ``index`` of a video file; InputError naming the file when it cannot be decoded."""
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise InputError(f"{path}: the video cannot be opened or decoded")
        capture.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, frame = capture.read()
    finally:
        capture.release()
    if not ok or frame is None:
        raise InputError(f"{path}: cannot decode frame {index} of the video")
    return frame if color else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)


#: A gap (frames) past which `read_video_frames` seeks instead of decoding its way there.
SEEK_GAP = 64


def read_video_frames(path: Path, indices, *, color: bool):
    """Frames ``indices`` of one video, decoded in order: one open, at most a seek per long gap.

    Seeking costs a decode from the previous keyframe for every frame (60 ms a frame against 2.7 ms
    decoding in order, measured on 1080p H.264: ``benchmarks/video_decode.py``); frames up to `SEEK_GAP`
    apart are reached by grabbing (decoded, not converted) the ones in between.

    Parameters
    ----------
    path : Path
    indices : iterable of int
        Frame indices in any order; each is yielded once, in increasing order.
    color : bool
        BGR (H, W, 3) when True, grey (H, W) otherwise, uint8.

    Yields
    ------
    (int, ndarray or InputError)
        The frame, or the error naming the file and frame where it cannot be decoded (the frames
        after it are still tried).
    """
    wanted = sorted({int(i) for i in indices})
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            error = InputError(f"{path}: the video cannot be opened or decoded")
            for index in wanted:
                yield index, error
            return
        position = 0  # index of the frame the next read() returns
        for index in wanted:
            if index < position or index - position > SEEK_GAP:
                capture.set(cv2.CAP_PROP_POS_FRAMES, index)
                position = index
            ok = True
            while ok and position < index:
                ok = capture.grab()
                position += 1
            ok, frame = capture.read() if ok else (False, None)
            position += 1
            if not ok or frame is None:
                yield index, InputError(f"{path}: cannot decode frame {index} of the video")
                capture.set(cv2.CAP_PROP_POS_FRAMES, index + 1)
                continue
            yield index, frame if color else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    finally:
        capture.release()


def load_gray_many(frames):
    """`load_gray` of every frame of a sequence, video frames decoded in order (`read_video_frames`).

    Parameters
    ----------
    frames : sequence of cellkit.io.calib.session.Frame or path-like

    Returns
    -------
    list of (ndarray (H, W) uint8 or InputError)
        In the order of ``frames``.
    """
    out: list = [None] * len(frames)
    videos: dict[Path, list[tuple[int, int]]] = {}
    for k, frame in enumerate(frames):
        path, video_index = _source(frame)
        if video_index is None:
            try:
                out[k] = load_gray(frame)
            except InputError as exc:
                out[k] = exc
        else:
            videos.setdefault(path, []).append((video_index, k))
    for path, wanted in videos.items():
        slots: dict[int, list[int]] = {}
        for index, k in wanted:
            slots.setdefault(index, []).append(k)
        for index, image in read_video_frames(path, slots, color=False):
            for k in slots[index]:
                out[k] = image
    return out


def _source(frame_or_path) -> tuple[Path, int | None]:
    if isinstance(frame_or_path, (str, Path)):
        return Path(frame_or_path), None
    return Path(frame_or_path.path), frame_or_path.video_index


def load_gray(frame_or_path) -> np.ndarray:
    """Load one capture as 8-bit grey.

    Parameters
    ----------
    frame_or_path : cellkit.io.calib.session.Frame or path-like
        A frame of a session (image file or video frame) or an image path.

    Returns
    -------
    ndarray, shape (H, W), uint8

    Raises
    ------
    InputError
        Missing, empty, truncated, mislabelled or undecodable file; the message names it.
    """
    path, video_index = _source(frame_or_path)
    if video_index is not None:
        return read_video_frame(path, video_index, color=False)
    image = _decode(path, cv2.IMREAD_UNCHANGED)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if image.dtype != np.uint8:
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(float(image.max()), 1.0))
    return image


def load_color(frame_or_path) -> np.ndarray:
    """Load one capture as 8-bit RGB, shape (H, W, 3); same errors as `load_gray`."""
    path, video_index = _source(frame_or_path)
    if video_index is not None:
        bgr = read_video_frame(path, video_index, color=True)
    else:
        bgr = _decode(path, cv2.IMREAD_COLOR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


_REDUCED = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}


def load_color_reduced(path, factor: int) -> np.ndarray:
    """Load an image file as 8-bit RGB at 1/``factor`` (1, 2, 4 or 8) of its size per side, which a JPEG
    decodes several times faster; same errors as `load_color`."""
    if factor not in (1, *_REDUCED):
        raise ValueError(f"factor must be 1, 2, 4 or 8, got {factor}")
    bgr = _decode(Path(path), _REDUCED.get(factor, cv2.IMREAD_COLOR))
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def image_size(frame_or_path) -> tuple[int, int]:
    """(width, height) of a capture without keeping the pixels around."""
    gray = load_gray(frame_or_path)
    return int(gray.shape[1]), int(gray.shape[0])
