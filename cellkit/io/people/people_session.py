"""A people session on disk: keypoints, optional images or videos, a calibration, zones and labels.

Layout (README, "A people session on disk")::

    SESSION/
      KP/<cam>/<frame>.json     OpenPose JSON per camera and frame (Pose2Sim's pose-associated/<cam>_json
                                or pose/<cam>_json are read too)
      <cam>/<frame>.png|jpg     optional images (or images/<cam>/...), the file stem ends in the frame number; or
      <cam>.mp4 | videos/<cam>.mp4   optional video per camera, frame number = index in the video
      calibration.json          optional: cellkit.calibration/1, a Pose2Sim .toml or a Qualisys .qca.txt
                                (in SESSION/ or SESSION/calibration/)
      zones.json                optional: zone -> cameras
      labels.csv                optional: frame,user,zone

Nothing outside SESSION is read unless named explicitly (``calibration=``): a link pointing outside it is
skipped with a warning naming it (`cellkit.io.paths.refuse_outside`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from cellkit.core.calib.calibration import Calibration, CameraModel
from cellkit.core.errors import CellkitError, InputError
from cellkit.core.people.camera_pairing import BY_NAME, CameraPairing, pair_cameras
from cellkit.io.images import IMAGE_SUFFIXES, VIDEO_SUFFIXES, load_color, load_color_reduced
from cellkit.io.people.keypoints import (PeopleFolder, camera_name, frame_number, read_keypoint_folder, read_labels,
                                  read_zone_map)
from cellkit.io.paths import refuse_outside

KEYPOINT_DIRS = ("KP", "pose-associated", "pose")


@dataclass(frozen=True)
class Media:
    """Where a camera's pictures are: image files by frame number, or one video (frame = index)."""

    images: dict = field(default_factory=dict)  # frame -> Path
    video: Path | None = None
    video_frames: int = 0

    def has(self, frame: int) -> bool:
        return frame in self.images if self.video is None else 0 <= frame < self.video_frames


class _VideoReader:
    """One open capture per video, read forward when the next frame is asked for (seeking is slow)."""

    def __init__(self, path: Path):
        self.path, self._lock, self._capture, self._next = path, threading.Lock(), None, -1

    def frame(self, index: int) -> np.ndarray:
        with self._lock:
            if self._capture is None:
                self._capture = cv2.VideoCapture(str(self.path))
                if not self._capture.isOpened():
                    self._capture = None
                    raise InputError(f"{self.path}: the video cannot be opened or decoded")
                self._next = 0
            if index != self._next:
                self._capture.set(cv2.CAP_PROP_POS_FRAMES, index)
            ok, bgr = self._capture.read()
            self._next = index + 1 if ok else -1
        if not ok or bgr is None:
            raise InputError(f"{self.path}: cannot decode frame {index} of the video")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


@dataclass(frozen=True)
class PeopleSession:
    """Everything read from a people session folder.

    Parameters
    ----------
    root : Path
    keypoints : PeopleFolder
        Every person per camera and frame (``keypoints.cameras`` and ``.frames`` order everything else).
    calibration : Calibration or None
    calibration_path : Path or None
    pairing : CameraPairing or None
        Keypoint camera -> calibration camera (`cellkit.core.people.camera_pairing`); None without a
        calibration or when the cameras cannot be paired (then a warning says why).
    zone_map : dict zone -> tuple of camera names, or None
    labels : dict frame -> (user, zone), or None
    media : dict camera -> Media
        Cameras with images or a video.
    image_sizes : dict camera -> (width, height)
        From the calibration, else the first image or video frame, else the keypoints' extent.
    warnings : tuple of str
        What was skipped or could not be used, each naming the file.
    """

    root: Path
    keypoints: PeopleFolder
    calibration: Calibration | None = None
    calibration_path: Path | None = None
    pairing: CameraPairing | None = None
    zone_map: dict | None = None
    labels: dict | None = None
    media: dict = field(default_factory=dict)
    image_sizes: dict = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    _readers: dict = field(default_factory=dict, repr=False, compare=False)
    _widths: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def cameras(self) -> tuple[str, ...]:
        return self.keypoints.cameras

    @property
    def frames(self) -> tuple[int, ...]:
        return self.keypoints.frames

    @property
    def camera_models(self) -> tuple[CameraModel, ...] | None:
        """The calibrated camera of every keypoint camera (keypoint order), or None."""
        if self.pairing is None:
            return None
        return tuple(self.calibration.camera(name) for name in self.pairing.calibration_names)

    def labelled(self) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Labelled cameras (F, C) bool, labelled frames (F,) bool and the user of every frame ('' if none)."""
        F, C = len(self.frames), len(self.cameras)
        out, has = np.zeros((F, C), dtype=bool), np.zeros(F, dtype=bool)
        users = [""] * F
        if self.labels is None or self.zone_map is None:
            return out, has, users
        zmap = {str(z): set(cams) for z, cams in self.zone_map.items()}
        for i, frame in enumerate(self.frames):
            if frame in self.labels:
                user, zone = self.labels[frame]
                has[i], users[i] = True, user
                out[i] = [c in zmap[zone] for c in self.cameras]
        return out, has, users

    def image(self, camera: str, frame: int) -> np.ndarray | None:
        """The RGB picture (H, W, 3) of ``camera`` at ``frame``; None when the session has none.

        Raises
        ------
        InputError
            The image or video frame exists but cannot be decoded (the message names the file).
        """
        return read_media(self.media, self._readers, camera, frame)

    def picture(self, camera: str, frame: int, width: int) -> tuple[np.ndarray | None, float]:
        """The picture for a view ``width`` px wide: image files decoded at 1/2, 1/4 or 1/8 of their size when
        that stays at least ``width`` px wide (JPEG decodes several times faster so), videos at full size.

        Returns
        -------
        rgb : ndarray (h, w, 3) or None
            None when the session has no picture of ``camera`` at ``frame``.
        scale : float
            Pixels of ``rgb`` per image pixel (keypoints are in image pixels).

        Raises
        ------
        InputError
            As `image`.
        """
        media = self.media.get(camera)
        if media is None or media.video is not None or not media.has(frame):
            rgb = self.image(camera, frame)
            return rgb, 1.0
        full = self._widths.get(camera)
        if full is None:  # the camera's image width, from one full decode
            rgb = load_color(media.images[frame])
            self._widths[camera] = rgb.shape[1]
            return rgb, 1.0
        factor = next((f for f in (8, 4, 2) if full // f >= width), 1)
        rgb = load_color_reduced(media.images[frame], factor)
        return rgb, rgb.shape[1] / full


def read_media(media: dict, readers: dict, camera: str, frame: int) -> np.ndarray | None:
    """The RGB picture (H, W, 3) of ``camera`` at ``frame`` from ``media`` (camera -> `Media`, as
    `find_media` finds them), None when there is none; ``readers`` keeps one open video per camera.

    Raises
    ------
    InputError
        The image or video frame exists but cannot be decoded (the message names the file).
    """
    found = media.get(camera)
    if found is None or not found.has(frame):
        return None
    if found.video is None:
        return load_color(found.images[frame])
    reader = readers.get(camera)
    if reader is None:
        reader = readers.setdefault(camera, _VideoReader(found.video))
    return reader.frame(frame)


def _keypoint_dir(root: Path, warnings: list[str]) -> Path:
    for name in KEYPOINT_DIRS:
        path = root / name
        problem = refuse_outside(path, root)
        if problem:
            warnings.append(problem)
        elif path.is_dir():
            return path
    raise InputError(f"{root}: no keypoint folder (expected {root / 'KP'}/<camera>/<frame>.json; "
                     f"Pose2Sim's pose-associated/ or pose/ are read too)")


def _camera_dirs(kp_root: Path, root: Path, warnings: list[str]) -> list[str] | None:
    """Keypoint cameras whose folders stay inside the session (None: every folder is fine)."""
    keep, refused = [], False
    for d in sorted(kp_root.iterdir()):
        problem = refuse_outside(d, root)
        if problem:
            warnings.append(problem)
            refused = True
        elif d.is_dir() and any(d.glob("*.json")):
            keep.append(camera_name(d))
    return keep if refused else None


def find_calibration(root: Path, warnings: list[str]) -> Path | None:
    """The session's calibration file: ``calibration.json``, else the first Pose2Sim ``.toml`` or Qualisys
    ``.qca.txt``, in ``root`` or ``root/calibration``; None without one (what was skipped goes to ``warnings``)."""
    for folder in (root, root / "calibration"):
        if not folder.is_dir():
            continue
        named = folder / "calibration.json"
        if named.is_file():
            return named
        found = sorted(p for p in folder.iterdir() if p.is_file() and p.name.lower().endswith((".toml", ".qca.txt"))
                       and p.name != "cellkit.toml")
        found = [p for p in found if not _refused(p, root, warnings)]
        if len(found) > 1:
            names = ", ".join(p.name for p in found)
            warnings.append(f"{folder}: several calibrations ({names}); using {found[0].name}")
        if found:
            return found[0]
    return None


def _refused(path: Path, root: Path, warnings: list[str]) -> bool:
    problem = refuse_outside(path, root)
    if problem:
        warnings.append(problem)
    return problem is not None


def read_any_calibration(path: str | Path) -> Calibration:
    """A cellkit ``calibration.json``, a Pose2Sim ``.toml`` or a Qualisys ``.qca.txt`` (by suffix)."""
    from cellkit.io.calibration_file import read_calibration
    from cellkit.io.importers import read_pose2sim_toml, read_qualisys_qca

    path = Path(path)
    if not path.is_file():
        raise InputError(f"calibration file {path} does not exist")
    if path.suffix == ".toml":
        return read_pose2sim_toml(path)
    if path.name.lower().endswith((".qca.txt", ".qca", ".xml")):
        return read_qualisys_qca(path)
    return read_calibration(path)


def _check_labels(labels: dict, zone_map: dict, cameras: tuple[str, ...], labels_path: Path, zones_path: Path) -> None:
    unknown_cams = sorted({c for cams in zone_map.values() for c in cams} - set(cameras))
    if unknown_cams:
        raise InputError(f"{zones_path}: names camera(s) {', '.join(unknown_cams)} that have no keypoints "
                         f"(keypoint cameras: {', '.join(cameras)})")
    unknown_zones = sorted({z for _, z in labels.values()} - set(map(str, zone_map)))
    if unknown_zones:
        raise InputError(f"{labels_path}: zone(s) {', '.join(unknown_zones)} are not in {zones_path.name} "
                         f"(zones: {', '.join(map(str, zone_map))})")


def find_media(root: Path, cameras, warnings: list[str]) -> dict[str, Media]:
    """Where each camera's pictures are: ``root/<cam>/`` or ``root/images/<cam>/`` image files (frame =
    the trailing digits), else ``root/<cam>.mp4`` or ``root/videos/<cam>.mp4``; cameras without any are
    left out, and files outside the session refused (said in ``warnings``)."""
    out = {}
    for cam in cameras:
        folder = next((d for d in (root / cam, root / "images" / cam) if d.is_dir()), root / cam)
        if folder.is_dir() and not _refused(folder, root, warnings):
            images = {}
            for p in sorted(folder.iterdir()):
                if p.suffix.lower() not in IMAGE_SUFFIXES or _refused(p, root, warnings):
                    continue
                try:
                    images[frame_number(p)] = p
                except InputError as exc:
                    warnings.append(f"{exc} (image skipped)")
            if images:
                out[cam] = Media(images=images)
                continue
        for video in [root / f"{cam}{s}" for s in sorted(VIDEO_SUFFIXES)] + \
                     [root / "videos" / f"{cam}{s}" for s in sorted(VIDEO_SUFFIXES)]:
            if video.is_file() and not _refused(video, root, warnings):
                n = _video_length(video, warnings)
                if n:
                    out[cam] = Media(video=video, video_frames=n)
                break
    return out


def _video_length(path: Path, warnings: list[str]) -> int:
    capture = cv2.VideoCapture(str(path))
    try:
        n = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) if capture.isOpened() else 0
    finally:
        capture.release()
    if n <= 0:
        warnings.append(f"{path}: the video cannot be opened or has no frames (not shown)")
    return max(n, 0)


def _sizes(session_media: dict, cameras, models, folder: PeopleFolder, warnings: list[str]) -> dict:
    sizes = {}
    for c, cam in enumerate(cameras):
        if models is not None:
            sizes[cam] = tuple(int(v) for v in models[c].image_size)
            continue
        media = session_media.get(cam)
        if media is not None:
            try:
                first = load_color(next(iter(media.images.values()))) if media.video is None \
                    else _VideoReader(media.video).frame(0)
                sizes[cam] = (int(first.shape[1]), int(first.shape[0]))
                continue
            except InputError as exc:
                warnings.append(str(exc))
        pts = [p[..., :2].reshape(-1, 2) for (k, _), p in folder.people.items() if k == cam and len(p)]
        pts = np.concatenate(pts) if pts else np.zeros((0, 2))
        pts = pts[np.isfinite(pts).all(axis=1)]
        extent = np.ceil(pts.max(axis=0) / 16.0) * 16 + 16 if len(pts) else np.array([640.0, 480.0])
        sizes[cam] = (int(max(extent[0], 64)), int(max(extent[1], 64)))
    return sizes


def read_people_session(root: str | Path, calibration: str | Path | None = None) -> PeopleSession:
    """Read a people session folder (layout in the module docstring).

    Parameters
    ----------
    root : path
    calibration : path, optional
        A calibration file to use instead of the session's own (it may lie outside the session, e.g.
        Pose2Sim's ``Calib.toml`` beside the trial).

    Returns
    -------
    PeopleSession

    Raises
    ------
    InputError
        No session folder or keypoints, unreadable keypoint files (all of them named), an unreadable
        calibration, ``zones.json`` or ``labels.csv``, a zone map naming cameras without keypoints, or
        labels naming zones the map does not have. The message names the file.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: the people session folder does not exist")
    warnings: list[str] = []
    kp_root = _keypoint_dir(root, warnings)
    folder = read_keypoint_folder(kp_root, cameras=_camera_dirs(kp_root, root, warnings), strict=True)
    warnings.extend(folder.problems)
    cal_path = Path(calibration) if calibration is not None else find_calibration(root, warnings)
    calib, pairing = None, None
    if cal_path is not None:
        calib = read_any_calibration(cal_path)
        try:
            pairing = pair_cameras(list(folder.cameras), calib.names)
        except CellkitError as exc:
            warnings.append(f"{cal_path}: {exc}; no 3-D view")
        if pairing is not None and pairing.method != BY_NAME:
            warnings.append(f"{cal_path.name}: cameras paired by {pairing.method}: {pairing.describe()}")
    zones_path, labels_path = root / "zones.json", root / "labels.csv"
    zone_map = read_zone_map(zones_path) if zones_path.is_file() and not _refused(zones_path, root, warnings) else None
    labels = read_labels(labels_path) if labels_path.is_file() and not _refused(labels_path, root, warnings) else None
    if labels is not None and zone_map is None:
        warnings.append(f"{labels_path}: no zones.json beside it, so the labels name no cameras (not used)")
    if labels is not None and zone_map is not None:
        _check_labels(labels, zone_map, folder.cameras, labels_path, zones_path)
    media = find_media(root, folder.cameras, warnings)
    models = None if pairing is None else [calib.camera(n) for n in pairing.calibration_names]
    sizes = _sizes(media, folder.cameras, models, folder, warnings)
    return PeopleSession(root, folder, calib, cal_path if calib is not None else None, pairing, zone_map, labels,
                         media, sizes, tuple(warnings))
