"""Residuals of a calibration file computed on opening: board poses fitted per set, corners reprojected."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import Calibration, CameraModel
from cellkit.core.calib.observations import Observations
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.core.synth.rig import look_at
from cellkit.io.calib.reprojection import reproject_calibration

SIZE = (320, 240)


def _scene(model: str = "radtan", n_sets: int = 4):
    """Three cameras around a board in ``n_sets`` known poses, corners projected exactly (C3 misses set 1)."""
    rng = np.random.default_rng(3)
    board = Board(7, 4, 25.0)
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    dist = {"radtan": np.array([-0.05, 0.01, 0, 0, 0]), "fisheye": np.array([0.02, -0.01, 0.0, 0.0])}[model]
    cams = []
    for i, center in enumerate(([0.0, 0, -500], [300.0, 0, -450], [-300.0, 30, -450])):
        R = look_at(np.array(center), np.zeros(3), up=(0.0, 1.0, 0.0))
        cams.append(CameraModel(f"C{i + 1}", SIZE, K, dist, R, -R @ np.array(center), model=model))
    center = board.object_points().mean(axis=0)
    board_R = rotvec_to_matrix(rng.normal(0, 0.15, (n_sets, 3)))
    board_t = rng.normal(0, 30, (n_sets, 3)) - np.einsum("sij,j->si", board_R, center)
    corners = np.full((3, n_sets, board.n_corners, 2), np.nan)
    for s in range(n_sets):
        world = board.object_points() @ board_R[s].T + board_t[s]
        for c, cam in enumerate(cams):
            corners[c, s] = cam.project(world)
    corners[2, 1] = np.nan
    calib = Calibration(board, "C1", tuple(cams), (), {"rms_px": 0.0, "method": "ba"})
    obs = Observations(tuple(c.name for c in cams), (SIZE,) * 3, corners, np.arange(n_sets) * 1000.0)
    return calib, obs, board, board_R, board_t


def test_exact_corners_have_no_residual_and_the_board_poses_are_recovered():
    calib, obs, board, board_R, board_t = _scene()
    out = reproject_calibration(calib, obs, board)
    assert np.nanmax(np.abs(out["residuals"])) < 1e-6
    assert np.isnan(out["residuals"][2, 1]).all() and np.isfinite(out["residuals"][2, 0]).all()
    np.testing.assert_allclose(out["board_t"], board_t, atol=1e-5)
    np.testing.assert_allclose(out["board_R"], board_R, atol=1e-8)


def test_a_moved_corner_shows_as_its_residual():
    calib, obs, board, _, _ = _scene()
    corners = obs.corners.copy()
    corners[1, 2, 5] += [3.0, 4.0]  # 5 px off
    out = reproject_calibration(calib, replace(obs, corners=corners), board)
    norms = np.linalg.norm(out["residuals"], axis=-1)
    assert 4.0 < norms[1, 2, 5] <= 5.0  # the other 3 x 28 corners of the set pull the pose only a little
    norms[1, 2, 5] = 0
    assert np.nanmax(norms) < 0.5


def test_a_fisheye_rig_gets_poses_from_pnp():
    calib, obs, board, _, board_t = _scene("fisheye")
    out = reproject_calibration(calib, obs, board)
    assert np.nanmax(np.linalg.norm(out["residuals"], axis=-1)) < 1e-3
    np.testing.assert_allclose(out["board_t"], board_t, atol=1e-3)
