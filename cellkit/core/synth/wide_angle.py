"""A small rig of wide-angle cameras with truth, for testing and benchmarking lens models."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.synth.cell import (FIRST_SET_MS, SET_SPACING_MS, SynthCell, SynthSet, _board_axes,
                                     _board_center_local, _closeups, _tilted)
from cellkit.core.synth.rig import default_rig, look_at


def wide_angle_cell(lens: str = "fisheye", seed: int = 0, n_sets: int = 12, n_closeups: int = 9,
                    n_cameras: int = 3, square_mm: float = 60.0, image_scale: float = 1.0) -> SynthCell:
    """A small rig of wide-angle cameras with truth: cameras on an arc facing one volume, every set shared.

    ``n_cameras`` cameras 35 deg apart on an arc of radius 1.4 m, 0.5 m above the table, all aimed at a
    point 300 mm above its centre; the board (7 x 4 inner corners, 60 mm squares by default) is held in a box
    around that point, tilted up to 35 deg from facing the rig, so that every camera sees nearly every
    set. Close-ups reach the image corners as in `synthesize_cell`, where a wrong lens model shows.

    Parameters
    ----------
    lens : {"radtan", "rational", "fisheye"}
        The lens of every camera (`default_rig`).
    seed, n_sets, n_closeups, n_cameras : int
    square_mm : float
        Close-ups are 0.26-0.52 m away whatever the board: smaller squares let them reach the corners
        of narrower lenses.
    image_scale : float
        Image size and focal length times this (0.5: 640 x 360 images, the same fields of view; cheaper to
        render and detect).

    Returns
    -------
    SynthCell
    """
    board = Board(7, 4, square_mm)
    rng = np.random.default_rng([seed, 3])
    target = np.array([0.0, 0.0, 300.0])
    cameras = []
    for i, cam in enumerate(default_rig(n_cameras, seed, lens)):
        azimuth = np.radians(35.0 * (i - (n_cameras - 1) / 2.0)) + rng.uniform(-0.03, 0.03)
        center = np.array([1400.0 * np.sin(azimuth), -1400.0 * np.cos(azimuth), 500.0 + rng.uniform(-50.0, 50.0)])
        R = look_at(center, target + rng.uniform(-60.0, 60.0, 3), rng.uniform(-0.03, 0.03))
        cameras.append(replace(_scaled(cam, image_scale), R=R, t=-R @ center))
    cameras = tuple(cameras)
    rig_centre = np.mean([c.center for c in cameras], axis=0)
    sets = []
    for s in range(n_sets):
        center = target + rng.uniform([-350.0, -250.0, -200.0], [350.0, 250.0, 300.0])
        facing = _tilted((rig_centre - center) / np.linalg.norm(rig_centre - center), np.radians(35.0), rng)
        R = _board_axes(-facing, rng.uniform(-0.5, 0.5))
        t = center - R @ _board_center_local(board)
        time_ms = FIRST_SET_MS + SET_SPACING_MS * s
        sets.append(SynthSet(s, time_ms, R, t, tuple(time_ms for _ in cameras)))
    closeups = tuple(_closeups(board, cam, n_closeups, seed, i) for i, cam in enumerate(cameras))
    return SynthCell(board, cameras, tuple(sets), closeups, seed=seed)


def _scaled(camera, factor: float):
    """``camera`` with its image ``factor`` times as large (pixel centres kept: c' = (c + 0.5) factor - 0.5)."""
    if factor == 1.0:
        return camera
    K = camera.K.copy()
    K[:2] *= factor
    K[:2, 2] += 0.5 * factor - 0.5
    size = tuple(int(round(n * factor)) for n in camera.image_size)
    return replace(camera, image_size=size, K=K)
