"""Small synthetic people sessions for the zone tests (2 users x 4 zones x 3 frames = 24 frames, 6 cameras)."""

from __future__ import annotations

import atexit
import shutil
import tempfile
from functools import lru_cache
from pathlib import Path


@lru_cache(maxsize=None)
def _template(users: int, frames_per_zone: int) -> Path:
    from cellkit.core.synth.people import synthesize_people
    from cellkit.io.synth.people import write_people_dataset

    folder = Path(tempfile.mkdtemp(prefix="cellkit-people-"))
    atexit.register(shutil.rmtree, folder, True)
    root = folder / "cell"
    write_people_dataset(root, synthesize_people(seed=0, n_users=users, frames_per_zone=frames_per_zone))
    return root


def people_session(dest: Path, users: int = 2, frames_per_zone: int = 3) -> Path:
    """A fresh copy of the small synthetic people session at ``dest`` (KP/, calibration, zones, labels)."""
    shutil.copytree(_template(users, frames_per_zone), dest)
    return dest
