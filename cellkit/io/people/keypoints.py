"""Keypoint files: OpenPose JSON, the ``KP/<camera>/<frame>.json`` layout, labels CSV, zone map, TRC.

In files a missing joint is OpenPose's (0, 0, 0); in memory it is (NaN, NaN, 0).
"""

from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cellkit.core.errors import InputError
from cellkit.core.people.keypoints import Schema, detect_schema, normalise_missing, schema_named

_FRAME_RE = re.compile(r"(\d+)$")


def read_openpose_json(path: str | Path) -> np.ndarray:
    """Read the people of one OpenPose JSON file.

    Parameters
    ----------
    path : path
        A file with ``people[i].pose_keypoints_2d`` = n_joints x (x px, y px, confidence).

    Returns
    -------
    ndarray, shape (n_people, n_joints, 3)
        Missing joints as (NaN, NaN, 0). People with no keypoints (``people: [{}]``) or only zero
        joints are dropped; a file with nobody gives shape (0, 0, 3).

    Raises
    ------
    InputError
        The file is missing, empty, not JSON, has no ``people`` list, a keypoint list whose length is not
        a multiple of 3, or people with different joint counts.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"{path}: cannot read keypoint file ({exc.strerror or exc})") from None
    if not text.strip():
        raise InputError(f"{path}: keypoint file is empty")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    people = data.get("people") if isinstance(data, dict) else None
    if not isinstance(people, list):
        raise InputError(f"{path}: no 'people' list (not an OpenPose JSON file)")
    skeletons = []
    for i, person in enumerate(people):
        flat = person.get("pose_keypoints_2d") if isinstance(person, dict) else None
        if not flat:
            continue
        values = np.asarray(flat, dtype=np.float64)
        if values.ndim != 1 or values.size % 3:
            raise InputError(f"{path}: person {i} has {values.size} keypoint values, not a multiple of 3")
        kp = normalise_missing(values.reshape(-1, 3))
        if (kp[:, 2] > 0).any():
            skeletons.append(kp)
    if not skeletons:
        return np.zeros((0, 0, 3))
    if len({s.shape[0] for s in skeletons}) > 1:
        raise InputError(f"{path}: people with different joint counts {sorted({s.shape[0] for s in skeletons})}")
    return np.stack(skeletons)


def write_openpose_json(path: str | Path, people: np.ndarray) -> None:
    """Write people (n_people, n_joints, 3) as OpenPose JSON v1.3 (missing joints as 0, 0, 0)."""
    people = normalise_missing(np.asarray(people, dtype=np.float64).reshape(-1, *np.shape(people)[-2:]))
    flat = np.where(np.isfinite(people), people, 0.0)
    doc = {"version": 1.3, "people": [
        {"person_id": [-1], "pose_keypoints_2d": [round(float(v), 3) for v in p.ravel()],
         "face_keypoints_2d": [], "hand_left_keypoints_2d": [], "hand_right_keypoints_2d": []}
        for p in flat]}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))


def frame_number(path: str | Path) -> int:
    """The frame number of a keypoint file: the trailing digits of its stem (``cam01.0042.json`` -> 42)."""
    match = _FRAME_RE.search(Path(path).stem)
    if match is None:
        raise InputError(f"{path}: the file name must end in a frame number (e.g. 000042.json)")
    return int(match.group(1))


def camera_name(folder: Path) -> str:
    """Camera name of a keypoint folder (Pose2Sim's ``cam01_json`` -> ``cam01``)."""
    return folder.name[:-5] if folder.name.endswith("_json") else folder.name


@dataclass(frozen=True)
class PeopleFolder:
    """Every person detected per camera and frame in a ``KP/<camera>/<frame>.json`` folder.

    Parameters
    ----------
    cameras : tuple of str
    frames : tuple of int
        Sorted union of the frame numbers over the cameras.
    people : dict (camera, frame) -> ndarray (n_people, n_joints, 3)
        Missing files are absent keys.
    schema : Schema
    problems : tuple of str
        Files that could not be used (missing or unreadable) when read with ``strict=False``.
    """

    cameras: tuple[str, ...]
    frames: tuple[int, ...]
    people: dict = field(repr=False)
    schema: Schema = None
    problems: tuple[str, ...] = ()


def read_keypoint_folder(root: str | Path, schema: str | None = None, cameras: list[str] | None = None,
                         strict: bool = True) -> PeopleFolder:
    """Read a keypoint folder: one sub-folder per camera, one OpenPose JSON per frame.

    Parameters
    ----------
    root : path
    schema : str, optional
        Joint order of the files; detected from the joint count (and geometry) when None.
    cameras : list of str, optional
        Cameras to read, in this order; default: every sub-folder with JSON files, sorted.
    strict : bool
        Raise on any unreadable file (naming all of them) when True; record them in ``problems``
        and go on when False.

    Raises
    ------
    InputError
        No camera folders, a named camera missing, unreadable files (strict), or mixed joint counts.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: keypoint folder does not exist")
    folders = {camera_name(d): d for d in sorted(root.iterdir()) if d.is_dir() and any(d.glob("*.json"))}
    if not folders:
        raise InputError(f"{root}: no camera folders with .json keypoint files (expected KP/<camera>/<frame>.json)")
    if cameras is not None:
        unknown = [c for c in cameras if c not in folders]
        if unknown:
            raise InputError(f"{root}: no keypoint folder for camera(s) {', '.join(unknown)} "
                             f"(found {', '.join(folders)})")
        folders = {c: folders[c] for c in cameras}
    people, problems, frames = {}, [], set()
    for cam, folder in folders.items():
        for file in sorted(folder.glob("*.json")):
            try:
                frame = frame_number(file)
                people[(cam, frame)] = read_openpose_json(file)
                frames.add(frame)
            except InputError as exc:
                problems.append(str(exc))
    if problems and strict:
        raise InputError(f"{len(problems)} unreadable keypoint file(s): " + "; ".join(problems[:5])
                         + (" ..." if len(problems) > 5 else ""))
    counts = {p.shape[1] for p in people.values() if len(p)}
    if len(counts) > 1:
        raise InputError(f"{root}: keypoint files with different joint counts {sorted(counts)}")
    if schema is not None:
        resolved = schema_named(schema)
        if counts and counts != {resolved.n_joints}:
            raise InputError(f"{root}: --schema {resolved.name} has {resolved.n_joints} joints, files have {counts.pop()}")
    elif counts:
        resolved = detect_schema(np.concatenate([p for p in people.values() if len(p)])[:500])
    else:
        raise InputError(f"{root}: no person in any keypoint file")
    frames_sorted = tuple(sorted(frames))
    for cam in folders:
        missing = [f for f in frames_sorted if (cam, f) not in people]
        if missing:
            problems.append(f"{root / folders[cam].name}: no file for {len(missing)} frame(s), e.g. {missing[0]}")
    return PeopleFolder(tuple(folders), frames_sorted, people, resolved, tuple(problems))


def write_keypoint_folder(root: str | Path, cameras: list[str], frames: list[int], keypoints: np.ndarray,
                          digits: int = 6) -> None:
    """Write (n_cameras, n_frames, [n_people,] n_joints, 3) keypoints as ``root/<camera>/<frame>.json``."""
    keypoints = np.asarray(keypoints, dtype=np.float64)
    for c, cam in enumerate(cameras):
        for f, frame in enumerate(frames):
            write_openpose_json(Path(root) / cam / f"{int(frame):0{digits}d}.json", keypoints[c, f])


def read_labels(path: str | Path) -> dict[int, tuple[str, str]]:
    """Read a labels CSV with columns ``frame,user,zone`` (extra columns ignored).

    Returns
    -------
    dict frame -> (user, zone), both as strings.
    """
    return {f: (row["user"], row["zone"]) for f, row in _read_frame_csv(path, "labels", ("user", "zone")).items()}


def read_operators(path: str | Path) -> dict[int, str]:
    """Who the operator is in each frame, from a CSV with columns ``frame`` and ``operator`` (or ``user``,
    as a labels CSV has it; extra columns ignored). A row with an empty operator names nobody.

    Returns
    -------
    dict frame -> operator (a track or person id, as a string), for the frames that name one.

    Raises
    ------
    InputError
        The file cannot be read, lacks the columns, has a frame that is not an integer or twice, or no rows.
    """
    rows = _read_frame_csv(path, "operators", (("operator", "user"),), unique=True)
    return {f: who for f, row in rows.items() if (who := next(iter(row.values())))}


def _read_frame_csv(path: str | Path, what: str, columns: tuple, unique: bool = False) -> dict[int, dict[str, str]]:
    """Rows of a CSV keyed by its integer ``frame`` column, with ``columns`` (stripped strings); a column given
    as a tuple of names is the first of them the file has. ``unique``: a frame twice is an error."""
    path = Path(path)
    try:
        fh = path.open(newline="")
    except OSError as exc:
        raise InputError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    with fh:
        reader = csv.DictReader(fh)
        fields = [f.strip() for f in (reader.fieldnames or [])]
        names = [next((n for n in c if n in fields), c[0]) if isinstance(c, tuple) else c for c in columns]
        missing = [c for c in ("frame", *names) if c not in fields]
        if missing:
            raise InputError(f"{path}: {what} CSV lacks column(s) {', '.join(missing)} (has {', '.join(fields) or 'none'})")
        rows = {}
        for line, row in enumerate(reader, start=2):
            row = {k.strip(): (v or "").strip() for k, v in row.items() if k}
            try:
                frame = int(row["frame"])
            except ValueError:
                raise InputError(f"{path}:{line}: frame {row['frame']!r} is not an integer") from None
            if unique and frame in rows:
                raise InputError(f"{path}:{line}: frame {frame} is listed twice")
            rows[frame] = {c: row[c] for c in names}
    if not rows:
        raise InputError(f"{path}: {what} CSV has no rows")
    return rows


def write_labels(path: str | Path, frames, users, zones) -> None:
    """Write a labels CSV ``frame,user,zone``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["frame", "user", "zone"])
        writer.writerows(zip(frames, users, zones))


def read_zone_map(path: str | Path) -> dict[str, tuple[str, ...]]:
    """Read a zone map JSON ``{"1": ["cam4", "cam6"], ...}`` (zone -> cameras that see it)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read zone map ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: zone map is not valid JSON ({exc.msg})") from None
    if not isinstance(data, dict) or not data or not all(
            isinstance(v, list) and all(isinstance(c, str) for c in v) for v in data.values()):
        raise InputError(f'{path}: zone map must be an object {{"zone": ["camera", ...]}}')
    return {str(k): tuple(v) for k, v in data.items()}


def write_zone_map(path: str | Path, zone_map: dict) -> None:
    """Write a zone map JSON."""
    Path(path).write_text(json.dumps({str(k): list(v) for k, v in zone_map.items()}, indent=1))


def write_trc(path: str | Path, joints: np.ndarray, names: list[str], frames: list[int] | None = None,
              rate_hz: float = 30.0) -> None:
    """Write 3-D joints as an OpenSim TRC marker file.

    Parameters
    ----------
    joints : ndarray, shape (n_frames, n_joints, 3), mm
        NaN joints are written as empty fields.
    names : list of str
        One marker name per joint.
    frames : list of int, optional
        Frame numbers (default 0..n-1); time = frame / rate_hz.
    """
    joints = np.asarray(joints, dtype=np.float64)
    n_frames, n_joints = joints.shape[:2]
    frames = list(range(n_frames)) if frames is None else [int(f) for f in frames]
    path = Path(path)
    lines = [f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{rate_hz:g}\t{rate_hz:g}\t{n_frames}\t{n_joints}\tmm\t{rate_hz:g}\t{frames[0] if frames else 0}\t{n_frames}",
             "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t",
             "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(n_joints)), ""]
    for frame, pose in zip(frames, joints):
        values = "\t".join("" if not np.isfinite(v) else f"{v:.3f}" for v in pose.ravel())
        lines.append(f"{frame}\t{frame / rate_hz:.5f}\t{values}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def read_trc(path: str | Path) -> tuple[list[str], np.ndarray]:
    """Read a TRC file written by `write_trc` or Pose2Sim: (marker names, (n_frames, n_markers, 3))."""
    path = Path(path)
    try:
        rows = path.read_text().splitlines()
        names = [n for n in rows[3].split("\t")[2:] if n]
        data = []
        for row in rows[5:]:
            if row.strip():
                fields = row.split("\t")[2:2 + 3 * len(names)]
                data.append([float(v) if v.strip() else np.nan for v in fields])
        return names, np.asarray(data, dtype=np.float64).reshape(len(data), len(names), 3)
    except (OSError, IndexError, ValueError) as exc:
        raise InputError(f"{path}: not a readable TRC file ({exc})") from None


SELECTION_FORMAT = "cellkit.view_selection/1"
JOINTS_FORMAT = "cellkit.joints3d/1"


def write_selection(path: str | Path, cameras: list[str], frames: list[int], proba: np.ndarray,
                    selected: np.ndarray) -> None:
    """Write per frame the probability (n_frames, n_cameras) and the selection of every camera as JSON."""
    doc = {"format": SELECTION_FORMAT, "cameras": list(cameras), "frames": [
        {"frame": int(f), "proba": {c: round(float(p), 4) for c, p in zip(cameras, row)},
         "selected": [c for c, s in zip(cameras, sel) if s]} for f, row, sel in zip(frames, proba, selected)]}
    Path(path).write_text(json.dumps(doc, indent=0))


def read_selection(path: str | Path) -> tuple[list[str], dict[int, set[str]]]:
    """Read a selection file: (cameras, frame -> selected cameras)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
        if doc.get("format") != SELECTION_FORMAT:
            raise InputError(f"{path}: format {doc.get('format')!r}, expected {SELECTION_FORMAT!r}")
        return list(doc["cameras"]), {int(f["frame"]): set(f["selected"]) for f in doc["frames"]}
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(f"{path}: not a readable view selection file ({exc})") from None


def write_joints_json(path: str | Path, joints: np.ndarray, names: list[str], frames: list[int], **extra) -> None:
    """Write 3-D joints (n_frames, n_joints, 3) mm as JSON; NaN joints as null."""
    doc = {"format": JOINTS_FORMAT, "units": "mm", "joints_order": list(names), **extra, "frames": [
        {"frame": int(f), "joints": [None if not np.isfinite(j).all() else [round(float(v), 2) for v in j] for j in pose]}
        for f, pose in zip(frames, np.asarray(joints, dtype=np.float64))]}
    Path(path).write_text(json.dumps(doc))
