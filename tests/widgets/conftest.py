"""A small known rig for widget tests: three cameras around a board in five poses, projected exactly."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import Calibration, CameraModel, PairResult
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.core.calib.observations import Observations
from cellkit.core.synth.rig import look_at

SIZE = (320, 240)


@dataclass
class Rig:
    board: Board
    calibration: Calibration
    observations: Observations
    residuals: np.ndarray
    board_R: np.ndarray
    board_t: np.ndarray
    quality: dict




def make_rig(n_sets: int = 5, seed: int = 0) -> Rig:
    rng = np.random.default_rng(seed)
    board = Board(7, 4, 25.0)
    K = np.array([[300.0, 0, SIZE[0] / 2 - 0.5], [0, 300.0, SIZE[1] / 2 - 0.5], [0, 0, 1]])
    cams = []
    for i, center in enumerate(([0.0, 0, -500], [300.0, 0, -450], [-300.0, 30, -450])):
        R = look_at(np.array(center), np.zeros(3), up=(0.0, 1.0, 0.0))
        cams.append(CameraModel(f"C{i + 1}", SIZE, K, np.zeros(5), R, -R @ np.array(center), rms_px=0.3 * (i + 1), n_views=n_sets))
    obj = board.object_points() - np.array([75.0, 37.5, 0.0])
    board_R = rotvec_to_matrix(rng.normal(0, 0.15, (n_sets, 3)))
    board_t = rng.normal(0, 40, (n_sets, 3))
    corners = np.full((3, n_sets, board.n_corners, 2), np.nan)
    for s in range(n_sets):
        world = obj @ board_R[s].T + board_t[s]
        for c, cam in enumerate(cams):
            corners[c, s] = cam.project(world)
    corners[2, 1] = np.nan  # C3 did not see set 1
    residuals = rng.normal(0, 0.3, corners.shape) * np.array([1.0, 1.0])
    residuals[np.isnan(corners)] = np.nan
    residuals[0, 3, 5] = [6.0, -8.0]  # one bad corner: 10 px
    pairs = (PairResult("C1", "C2", n_sets, 0.4, 0.2), PairResult("C1", "C3", n_sets - 1, 0.5, 0.3),
             PairResult("C2", "C3", n_sets - 1, 0.6, 0.4))
    calib = Calibration(board, "C1", tuple(cams), pairs, {"rms_px": 0.4, "method": "ba"})
    obs = Observations(tuple(c.name for c in cams), (SIZE,) * 3, corners, np.arange(n_sets) * 1000.0)

    class Q:  # the fields of cellkit.core.calib.detection.detect.ViewQuality the curator reads
        def __init__(self, sharpness, cell):
            self.sharpness, self.area_frac, self.tilt_deg, self.coverage_cell = sharpness, 0.1, 10.0, cell

    quality = {(c.name, s): Q(20.0 + 30 * s + c_i, (0, s % 2)) for c_i, c in enumerate(cams) for s in range(n_sets)
               if np.isfinite(corners[c_i, s]).all()}
    return Rig(board, calib, obs, residuals, board_R, board_t, quality)


@pytest.fixture
def rig() -> Rig:
    return make_rig()


@pytest.fixture
def gray_images(rig):
    """images(camera, set) -> a grey frame whose mean level encodes the set (so tests can tell them apart)."""
    def load(cam: str, s: int) -> np.ndarray:
        return np.full((SIZE[1], SIZE[0]), 10 + 40 * s, np.uint8)
    return load
