"""The synthetic cell's cameras: six (or N) RealSense D455-like cameras around a table at two heights.

World frame = table frame: origin at the centre of the table top, z up, millimetres.
"""

from __future__ import annotations

import numpy as np

from cellkit.core.calib.calibration import CameraModel
from cellkit.core.geometry import rotvec_to_matrix

TABLE_TOP_ABOVE_FLOOR_MM = 800.0


def look_at(center: np.ndarray, target: np.ndarray, roll_rad: float = 0.0,
            up: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """World -> camera rotation (3, 3) of a camera at ``center`` looking at ``target`` (mm), x right, y down.

    ``up`` is the world's up direction (z by default, the table frame); ``roll_rad`` turns the camera
    about its optical axis.
    """
    z = np.asarray(target, dtype=np.float64) - center
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return rotvec_to_matrix(np.array([0.0, 0.0, roll_rad])) @ R


def default_rig(n_cameras: int = 6, seed: int = 0, lens: str = "radtan") -> tuple[CameraModel, ...]:
    """Cameras cam1..camN around the table at two heights, near RealSense D455 factory intrinsics.

    Parameters
    ----------
    n_cameras : int
        At least 2. Azimuths are spread evenly (with jitter) around the table; even-numbered cameras
        are mounted high (~2.0 m above the floor), odd ones low (~1.0 m).
    seed : int
    lens : {"radtan", "rational", "fisheye"}
        ``radtan``: the D455-like lenses below. ``fisheye``: equidistant lenses about 150 deg across the
        diagonal (fx ~ 545 px, k1..k4 of a few hundredths). ``rational``: a strongly barrel-distorted
        wide-angle lens, about 125 deg across the diagonal (fx ~ 700 px).

    Returns
    -------
    cameras : tuple of CameraModel
        1280 x 720; fx, fy in 637-646, cx in 637-657, cy in 357-364; |k1| <= 0.06, small k2, p1, p2,
        k3 = 0; world (table) -> camera poses, mm.
    """
    if n_cameras < 2:
        raise ValueError(f"a rig needs at least 2 cameras, got {n_cameras}")
    rng = np.random.default_rng([seed, 0])
    cameras = []
    for i in range(n_cameras):
        azimuth = 2.0 * np.pi * (i + 0.25) / n_cameras + rng.uniform(-0.12, 0.12)
        radius = rng.uniform(1700.0, 2200.0)
        height = (2000.0 if i % 2 else 1000.0) + rng.uniform(-60.0, 60.0) - TABLE_TOP_ABOVE_FLOOR_MM
        center = np.array([radius * np.cos(azimuth), radius * np.sin(azimuth), height])
        target = np.array([rng.uniform(-150, 150), rng.uniform(-150, 150), rng.uniform(250, 400)])
        R = look_at(center, target, rng.uniform(-0.03, 0.03))
        fx = rng.uniform(637.5, 645.5)
        fy = fx - rng.uniform(0.3, 1.8)
        K = np.array([[fx, 0.0, rng.uniform(637.0, 657.0)], [0.0, fy, rng.uniform(357.0, 364.0)], [0.0, 0.0, 1.0]])
        dist = np.array([rng.uniform(-0.06, -0.03), rng.uniform(0.01, 0.05), rng.uniform(-5e-4, 5e-4), rng.uniform(-5e-4, 5e-4), 0.0])
        if lens != "radtan":
            K, dist = _wide_angle_intrinsics(lens, rng)
        cameras.append(CameraModel(f"cam{i + 1}", (1280, 720), K, dist, R, -R @ center, model=lens))
    return tuple(cameras)


def _wide_angle_intrinsics(lens: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """K and coefficients of a wide-angle lens of model ``lens`` (monotonic well past the image corners)."""
    if lens == "fisheye":
        fx = rng.uniform(538.0, 552.0)
        dist = np.array([rng.uniform(0.0, 0.04), rng.uniform(-0.012, 0.0), rng.uniform(0.0, 0.002), rng.uniform(-4e-4, 0.0)])
    elif lens == "rational":
        fx = rng.uniform(690.0, 710.0)
        dist = np.array([rng.uniform(0.4, 0.6), rng.uniform(0.05, 0.12), rng.uniform(-5e-4, 5e-4), rng.uniform(-5e-4, 5e-4),
                         0.0, rng.uniform(0.8, 0.95), rng.uniform(0.15, 0.25), 0.01])
    else:
        raise ValueError(f"unknown lens model {lens!r}")
    K = np.array([[fx, 0.0, rng.uniform(632.0, 648.0)], [0.0, fx - rng.uniform(0.0, 1.0), rng.uniform(354.0, 366.0)],
                  [0.0, 0.0, 1.0]])
    return K, dist
