"""Synthetic depth images: the D455-like noise, holes and scale are what they claim (against the ray-cast truth)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cellkit.core.sensors.depth_label import DepthNoise, backproject, pixel_rays
from cellkit.core.synth.depth import SensorErrors, render_depth, synthesize_rgbd

CLEAN = SensorErrors(DepthNoise(1e-9), 1.0, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def scene():
    return synthesize_rgbd(3, 4, depth_size=(160, 120), colour_size=(320, 180))


def _facing(scene, distance_mm: float, errors: SensorErrors):
    """The board square to the depth camera at ``distance_mm``, centred (one view)."""
    R = scene.depth.R.T  # board axes = depth axes
    centre = np.array([(scene.board.cols - 1) * 30.0, (scene.board.rows - 1) * 30.0, 0.0])
    t_depth = np.array([0.0, 0.0, distance_mm]) - centre
    t = scene.depth.R.T @ (t_depth - scene.depth.t)
    return dataclasses.replace(scene, board_R=R[None], board_t=t[None], errors=errors)


@pytest.mark.parametrize("distance, sigma", [(1000.0, 1.0), (2000.0, 4.0)])
def test_depth_noise_grows_with_the_square_of_the_distance(scene, distance, sigma):
    clean = render_depth(_facing(scene, distance, CLEAN), 0).astype(float)
    noisy = render_depth(_facing(scene, distance, dataclasses.replace(CLEAN, noise=DepthNoise(1.0))), 0).astype(float)
    on_board = np.abs(clean - distance) < 1.0
    assert on_board.sum() > 400
    # the clean image is the true plane rounded to mm; the difference is the noise plus rounding
    std = np.std(noisy[on_board] - clean[on_board])
    assert std == pytest.approx(np.hypot(sigma, np.sqrt(2 / 12)), rel=0.15)


def test_scale_error_multiplies_the_depth(scene):
    clean = render_depth(_facing(scene, 1500.0, CLEAN), 0).astype(float)
    scaled = render_depth(_facing(scene, 1500.0, dataclasses.replace(CLEAN, scale=1.01)), 0).astype(float)
    seen = (clean > 0) & (scaled > 0)
    assert np.median(scaled[seen] / clean[seen]) == pytest.approx(1.01, abs=5e-4)


def test_holes_on_dark_squares_and_at_depth_edges(scene):
    view = _facing(scene, 1200.0, dataclasses.replace(CLEAN, dark_hole_fraction=0.5, edge_hole_fraction=1.0))
    clean = render_depth(_facing(scene, 1200.0, CLEAN), 0)
    holed = render_depth(view, 0)
    points = backproject(clean, scene.depth)  # board coordinates of the clean pixels decide dark or light
    local = (points - (scene.depth.R @ view.board_t[0] + scene.depth.t)) @ (scene.depth.R @ view.board_R[0])
    s = scene.board.square_mm
    inside = (np.abs(clean.astype(float) - 1200) < 1) & (local[..., 0] > -s + 3) & (local[..., 0] < scene.board.cols * s - 3) \
        & (local[..., 1] > -s + 3) & (local[..., 1] < scene.board.rows * s - 3)
    squares = np.floor(local[..., :2] / s) + 1
    dark = inside & (squares.sum(axis=-1) % 2 == 0)
    light = inside & ~dark
    assert (holed[dark] == 0).mean() == pytest.approx(0.5, abs=0.08)
    assert (holed[light] == 0).mean() == 0.0
    # the wall behind the board's edge: the far side of the jump loses every pixel
    z = clean.astype(float)
    far = np.zeros(z.shape, bool)
    far[:, 1:] |= (z[:, 1:] - z[:, :-1] > 300) & (z[:, :-1] > 0)
    far[:, :-1] |= (z[:, :-1] - z[:, 1:] > 300) & (z[:, 1:] > 0)
    assert far.sum() > 10 and (holed[far] == 0).all()


def test_rays_reach_the_pixels_they_came_from(scene):
    rays = pixel_rays(scene.depth)
    px = scene.depth.project(rays[::7, ::9].reshape(-1, 3) * 1000.0 @ scene.depth.R - scene.depth.R.T @ scene.depth.t)
    ys, xs = np.mgrid[0:120:7, 0:160:9]
    assert np.abs(px - np.stack([xs.ravel(), ys.ravel()], axis=1)).max() < 1e-6
