"""Write the synthetic people dataset in the data contract, so it goes through the same commands as real data.

Layout::

    ROOT/KP/<camera>/<frame>.json   OpenPose JSON, OpenPose-18 order (operator first, bystander second)
    ROOT/labels.csv                 frame,user,zone
    ROOT/zones.json                 zone -> cameras (the seed's map)
    ROOT/calibration.json           cellkit.calibration/1, the true cameras
    ROOT/truth_people.json          format cellkit.synth_people_truth/1: true 3-D joints and occlusion
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cellkit.core.calib.calibration import Calibration
from cellkit.core.errors import InputError
from cellkit.core.people.keypoints import OPENPOSE18
from cellkit.core.synth.people import PeopleDataset
from cellkit.io.calibration_file import write_calibration
from cellkit.io.history import require_new_folder
from cellkit.io.people.keypoints import write_labels, write_openpose_json, write_zone_map

TRUTH_FORMAT = "cellkit.synth_people_truth/1"


def write_people_dataset(root: str | Path, dataset: PeopleDataset, progress=None) -> Path:
    """Write ``dataset`` under ``root``, a new or empty folder.

    Parameters
    ----------
    root : path
    dataset : PeopleDataset
    progress : callable (done, total), optional
        Called after each camera's keypoint files.

    Returns
    -------
    Path
        ``root``.

    Raises
    ------
    InputError
        ``root`` holds files (labels, a calibration) that would be overwritten.
    """
    root = require_new_folder(root, "a synthetic people dataset")
    root.mkdir(parents=True, exist_ok=True)
    names = dataset.names
    for c, cam in enumerate(names):
        for f, frame in enumerate(dataset.frames):
            people = [dataset.keypoints[c, f]]
            if dataset.bystander is not None and (dataset.bystander[c, f, :, 2] > 0).any():
                people.append(dataset.bystander[c, f])
            write_openpose_json(root / "KP" / cam / f"{int(frame):06d}.json", np.stack(people))
        if progress is not None:
            progress(c + 1, len(names))
    write_labels(root / "labels.csv", dataset.frames.tolist(), dataset.users.tolist(), dataset.zones.tolist())
    write_zone_map(root / "zones.json", dataset.zone_map)
    write_calibration(Calibration(board=None, reference=names[0], cameras=tuple(dataset.cameras),
                                  metrics={"method": "synthetic truth"}), root / "calibration.json")
    truth = {"format": TRUTH_FORMAT, "units": "mm", "joints_order": list(OPENPOSE18.joints),
             "cameras": names, "rate_hz": dataset.rate_hz,
             "frames": [{"frame": int(fr), "user": str(u), "zone": str(z),
                         "joints": np.round(j, 2).tolist(),
                         "occluded": {cam: np.flatnonzero(dataset.occluded[c, i]).tolist() for c, cam in enumerate(names)}}
                        for i, (fr, u, z, j) in enumerate(zip(dataset.frames, dataset.users, dataset.zones, dataset.joints))]}
    (root / "truth_people.json").write_text(json.dumps(truth))
    return root


def read_people_truth(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read ``truth_people.json``: (frames (F,) int, joints (F, 18, 3) mm)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
        if doc.get("format") != TRUTH_FORMAT:
            raise InputError(f"{path}: format is {doc.get('format')!r}, expected {TRUTH_FORMAT!r}")
        frames = np.array([f["frame"] for f in doc["frames"]], dtype=int)
        joints = np.array([f["joints"] for f in doc["frames"]], dtype=np.float64)
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: not a readable people truth file ({exc})") from None
    return frames, joints
