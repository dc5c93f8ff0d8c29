"""A people session opened for zone annotation: frames, cameras, keypoints, images, calibration, subjects.

The layout is the people session's (`cellkit.io.people.people_session`, whose finders of pictures and
calibration this uses); what differs is that nothing is read up front but the file names (a labeling
team opens long sessions), and the subjects::

    SESSION/KP/<camera>/<frame>.json      OpenPose JSON per camera and frame (or SESSION/pose-associated/,
                                          SESSION/pose/<camera>_json/)
    SESSION/<camera>/<frame>.jpg          images per camera and frame (or SESSION/images/<camera>/...), or
                                          SESSION/<camera>.mp4 (or SESSION/videos/<camera>.mp4)
    SESSION/calibration.json              cellkit.calibration/1; else a Pose2Sim Calib*.toml or a Qualisys
                                          .qca.txt in SESSION/ or SESSION/calibration/
    SESSION/zones.json, zone_polygons.json  (`cellkit.io.people.zones_file`)
    SESSION/users.csv                     frame,user: who was recorded in each frame; else the user column
                                          of SESSION/labels.csv

Without keypoints the cameras are the folders of SESSION/images/ (and the videos of SESSION/videos/).
The subject ("user") of a frame is the person recorded, which ``cellkit views evaluate --folds users``
needs; annotators are the people labelling. Nothing outside the session folder is read.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cellkit.core.errors import CellkitError, InputError
from cellkit.core.people.keypoints import Schema, detect_schema
from cellkit.io.images import VIDEO_SUFFIXES
from cellkit.io.paths import refuse_outside
from cellkit.io.people.keypoints import camera_name, frame_number, read_labels, read_openpose_json
from cellkit.io.people.people_session import (KEYPOINT_DIRS, find_calibration, find_media, read_any_calibration,
                                              read_media)

UNKNOWN_USER = "unknown"


@dataclass
class ZoneSession:
    """What the zone annotator shows of a session (see the module docstring for the layout).

    Parameters
    ----------
    root : Path
    cameras : tuple of str
        Keypoint (or image) camera names, sorted.
    frames : tuple of int
        Frame numbers, sorted.
    keypoint_files : dict (camera, frame) -> Path
    media : dict camera -> `cellkit.io.people.people_session.Media`
        Cameras with images or a video.
    calibration : Calibration or None
    calibration_cameras : dict keypoint camera -> calibration camera name
    users : dict frame -> str
    schema : Schema or None
    problems : list of str
        What was skipped or could not be read, one line each.
    """

    root: Path
    cameras: tuple[str, ...]
    frames: tuple[int, ...]
    keypoint_files: dict = field(repr=False, default_factory=dict)
    media: dict = field(repr=False, default_factory=dict)
    calibration: object = None
    calibration_cameras: dict = field(default_factory=dict)
    users: dict = field(repr=False, default_factory=dict)
    schema: Schema | None = None
    problems: list = field(default_factory=list)
    _readers: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def open(cls, root: str | Path) -> "ZoneSession":
        """Index session ``root`` (file names only; keypoints and images are read when shown).

        Raises
        ------
        InputError
            The folder does not exist or holds neither keypoints nor images.
        """
        root = Path(root)
        if not root.is_dir():
            raise InputError(f"{root}: the session folder does not exist")
        problems: list[str] = []
        kp = _index_keypoints(root, problems)
        cameras = tuple(sorted({c for c, _ in kp}) or _picture_cameras(root))
        media = find_media(root, cameras, problems)
        frames = tuple(sorted({f for _, f in kp} | {f for m in media.values() for f in m.images}))
        if not frames and not any(m.video is not None for m in media.values()):
            raise InputError(f"{root}: no keypoints (KP/<camera>/<frame>.json) and no images "
                             f"(<camera>/<frame>.jpg or images/<camera>/<frame>.jpg) to annotate")
        calibration, pairs = _calibration(root, cameras, problems)
        session = cls(root, cameras, frames, kp, media, calibration, pairs, _read_users(root, problems), None,
                      problems)
        session.schema = session._detect_schema()
        return session

    # ---- per frame ----
    def people(self, camera: str, frame: int) -> np.ndarray:
        """Everyone detected by ``camera`` in ``frame``: (n_people, n_joints, 3), (0, 0, 3) for nobody
        or no file; an unreadable file raises InputError naming it."""
        path = self.keypoint_files.get((camera, int(frame)))
        return np.zeros((0, 0, 3)) if path is None else read_openpose_json(path)

    def image(self, camera: str, frame: int) -> np.ndarray | None:
        """RGB image of ``camera`` at ``frame``, None when the session has none; InputError when unreadable."""
        return read_media(self.media, self._readers, camera, int(frame))

    def has_images(self, camera: str) -> bool:
        """Whether ``camera`` has images or a video."""
        return camera in self.media

    def image_size(self, camera: str) -> tuple[int, int]:
        """(width, height) px of ``camera``: from the calibration, else 1280 x 720."""
        cal = self.calibration_camera(camera)
        return tuple(int(v) for v in cal.image_size) if cal is not None else (1280, 720)

    def calibration_camera(self, camera: str):
        """The calibration's CameraModel of keypoint camera ``camera``, None without one."""
        name = self.calibration_cameras.get(camera)
        if self.calibration is None or name is None:
            return None
        return self.calibration.camera(name)

    def user(self, frame: int) -> str:
        """Who was recorded in ``frame`` ("unknown" when the session does not say)."""
        return self.users.get(int(frame), UNKNOWN_USER)

    def _detect_schema(self) -> Schema | None:
        samples = []
        for path in list(self.keypoint_files.values())[:: max(1, len(self.keypoint_files) // 20)][:20]:
            try:
                people = read_openpose_json(path)
            except InputError:
                continue
            if len(people):
                samples.append(people)
        if not samples or len({s.shape[1] for s in samples}) > 1:
            return None
        try:
            return detect_schema(np.concatenate(samples))
        except CellkitError:
            return None


def _inside(path: Path, root: Path, problems: list[str]) -> bool:
    refusal = refuse_outside(path, root)
    if refusal:
        problems.append(refusal)
    return refusal is None


def _index_keypoints(root: Path, problems: list[str]) -> dict:
    out: dict = {}
    for name in KEYPOINT_DIRS:
        folder = root / name
        if not folder.is_dir() or not _inside(folder, root, problems):
            continue
        for cam_dir in sorted(d for d in folder.iterdir() if d.is_dir()):
            if not _inside(cam_dir, root, problems):
                continue
            cam = camera_name(cam_dir)
            for file in sorted(cam_dir.glob("*.json")):
                if not _inside(file, root, problems):
                    continue
                try:
                    out[(cam, frame_number(file))] = file
                except InputError as exc:
                    problems.append(str(exc))
        if out:
            return out
    return out


def _picture_cameras(root: Path) -> list[str]:
    """Cameras of a session without keypoints: the folders of images/ and the videos of videos/."""
    names = set()
    for folder in (root / "images", root / "videos"):
        if folder.is_dir() and refuse_outside(folder, root) is None:
            names |= {e.name for e in folder.iterdir() if e.is_dir()}
            names |= {e.stem for e in folder.iterdir() if e.is_file() and e.suffix.lower() in VIDEO_SUFFIXES}
    return sorted(names)


def _calibration(root: Path, cameras: tuple, problems: list[str]):
    """The session's calibration (`find_calibration`) and keypoint camera -> calibration camera."""
    from cellkit.core.people.camera_pairing import CameraPairingError, pair_cameras

    path = find_calibration(root, problems)
    if path is None:
        return None, {}
    try:
        calibration = read_any_calibration(path)
    except CellkitError as exc:
        problems.append(f"calibration not used: {exc}")
        return None, {}
    try:
        pairs = dict(pair_cameras(list(cameras), list(calibration.names)).pairs)
    except CameraPairingError as exc:
        problems.append(f"{path.name}: cameras not paired with the keypoint cameras ({exc})")
        pairs = {}
    return calibration, pairs


def _read_users(root: Path, problems: list[str]) -> dict:
    users_csv, labels_csv = root / "users.csv", root / "labels.csv"
    if users_csv.is_file() and _inside(users_csv, root, problems):
        try:
            with users_csv.open(newline="") as fh:
                rows = list(csv.DictReader(fh))
            return {int(r["frame"]): str(r["user"]).strip() for r in rows}
        except (OSError, KeyError, TypeError, ValueError) as exc:
            problems.append(f"{users_csv}: not a frame,user CSV ({exc})")
    if labels_csv.is_file() and _inside(labels_csv, root, problems):
        try:
            return {f: user for f, (user, _) in read_labels(labels_csv).items()}
        except InputError as exc:
            problems.append(str(exc))
    return {}
