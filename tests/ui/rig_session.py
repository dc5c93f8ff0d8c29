"""A small session on disk for the browser tests: three cameras (or those of ``ARC5``) that all see the
board in every set.

640 x 480 grey PNGs rendered with `cellkit.core.synth.render`, so detection is fast and calibration has
enough views per camera; the full synthetic cell (`cellkit.io.synth.session`) is for the benchmarks.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.core.synth.render import render_view
from cellkit.core.synth.rig import look_at

SIZE = (640, 480)
CENTERS = ([0.0, 0.0, -900.0], [600.0, 0.0, -750.0], [-600.0, 60.0, -750.0])
# Five cameras on an arc in front of the board (-36 to 36 degrees, 900 mm away), alternately 250 mm higher:
# a rig whose cameras are close together next to the board, for the 3-D rig page.
ARC5 = tuple([900.0 * np.sin(a), -250.0 * (i % 2), -900.0 * np.cos(a)]
             for i, a in enumerate(np.radians([0.0, 18.0, -18.0, 36.0, -36.0])))




def write_rig_session(root: Path, n_sets: int = 12, seed: int = 0, centers=CENTERS) -> Path:
    """Write ``root/cellkit.toml`` and ``root/<cam>/<t_ms>.png`` for cameras at ``centers`` (mm, each
    looking at the origin); returns ``root``."""
    rng = np.random.default_rng(seed)
    board = Board(7, 4, 40.0)
    K = np.array([[700.0, 0, 319.5], [0, 700.0, 239.5], [0, 0, 1]])
    dist = np.array([-0.05, 0.02, 0.0, 0.0, 0.0])
    cams = []
    for i, c in enumerate(centers):
        R = look_at(np.array(c, float), np.zeros(3), up=(0.0, 1.0, 0.0))
        cams.append(CameraModel(f"cam{i + 1}", SIZE, K, dist, R, -R @ np.array(c, float)))
    middle = board.object_points().mean(axis=0)
    root.mkdir(parents=True, exist_ok=True)
    names = [c.name for c in cams]
    (root / "cellkit.toml").write_text(
        f"[board]\ncols = 7\nrows = 4\nsquare_mm = 40.0\n\n[rig]\ncameras = {names!r}\n"
        'reference = "cam1"\nsync_tolerance_ms = 60\n'.replace("'", '"'))
    for s in range(n_sets):
        Rb = rotvec_to_matrix(rng.normal(0, 0.25, 3))  # the board faces the cameras (its front is -z)
        tb = rng.normal(0, 60, 3) - Rb @ middle
        for cam in cams:
            R_bc, t_bc = cam.R @ Rb, cam.R @ tb + cam.t
            image = render_view(cam, board, R_bc, t_bc, rng=rng, noise_sigma=2.0)
            folder = root / cam.name
            folder.mkdir(exist_ok=True)
            time_ms = 1000 * (s + 1) + int(rng.integers(0, 20))
            cv2.imwrite(str(folder / f"{time_ms}.png"), image)
    return root
