"""Whether the other sensors' results still hold after the rig is calibrated again.

`cellkit calibrate` and the review app fit the rig's cameras again; the hand-eye and depth results that
`cellkit handeye` and `cellkit depth` added to the previous file were fitted to the cameras as they were
(`cellkit.io.sensors.sensor_refresh` carries them forward, marked stale when these functions give a reason).

"Unchanged" is measured where it matters, in pixels: a camera's lens is unchanged when the old and the
new intrinsics map a grid over its image to within ``max_shift_px`` of each other (same image size and
lens model). An eye-in-hand robot base placed in the world also needs the world unchanged: every camera
common to both calibrations within ``max_rotation_deg`` and ``max_translation_mm`` of its old pose.
"""

from __future__ import annotations

import numpy as np

from cellkit.core.calib.calibration import Calibration, CameraModel
from cellkit.core.geometry import camera_center, rotation_angle_deg
from cellkit.core.lens import distort, undistort

__all__ = ["MAX_SHIFT_PX", "hand_eye_change", "lens_change", "lens_shift_px", "world_shift"]

MAX_SHIFT_PX = 0.5  # px: well under a corner's detection error, so a refit this close is the same lens


def lens_shift_px(old: CameraModel, new: CameraModel, grid: int = 9) -> float:
    """Largest distance (px) between where the two intrinsics put the same ray, over a grid on the image.

    Parameters
    ----------
    old, new : CameraModel
        Same camera; a different image size or lens model returns inf.
    grid : int
        Grid points per side, inset 5 % from the image border.

    Returns
    -------
    float, px
    """
    if tuple(old.image_size) != tuple(new.image_size) or old.model != new.model:
        return float("inf")
    w, h = old.image_size
    u, v = np.meshgrid(np.linspace(0.05 * w, 0.95 * w, grid), np.linspace(0.05 * h, 0.95 * h, grid))
    pixels = np.column_stack([u.ravel(), v.ravel()])
    K_old, K_new = np.asarray(old.K, float), np.asarray(new.K, float)
    distorted = (pixels - K_old[:2, 2]) / np.diag(K_old)[:2]
    rays = undistort(distorted, np.asarray(old.dist, float), old.model)
    again = distort(rays, np.asarray(new.dist, float), new.model) * np.diag(K_new)[:2] + K_new[:2, 2]
    shift = np.linalg.norm(again - pixels, axis=1)
    return float(np.max(shift)) if np.all(np.isfinite(shift)) else float("inf")


def world_shift(old: Calibration, new: Calibration) -> tuple[float, float]:
    """Largest change of a common camera's pose between two calibrations: (degrees, mm); inf when none
    is common or the reference camera differs."""
    common = [n for n in old.names if n in new.names]
    if old.reference != new.reference or not common:
        return float("inf"), float("inf")
    degrees = max(float(rotation_angle_deg(old.camera(n).R, new.camera(n).R)) for n in common)
    mm = max(float(np.linalg.norm(camera_center(old.camera(n).R, old.camera(n).t)
                                  - camera_center(new.camera(n).R, new.camera(n).t))) for n in common)
    return degrees, mm


def hand_eye_change(previous: Calibration, new: Calibration, *, max_shift_px: float = MAX_SHIFT_PX,
                    max_rotation_deg: float = 0.1, max_translation_mm: float = 1.0) -> str | None:
    """Why ``previous.hand_eye`` no longer holds for ``new``, or None when it still does.

    Parameters
    ----------
    previous, new : Calibration
        ``previous`` holds the hand-eye result.
    max_shift_px : float, px
        Its camera counts as unchanged when `lens_shift_px` is at most this.
    max_rotation_deg, max_translation_mm : float
        How far the world may have moved (`world_shift`) for an eye-in-hand robot base to stay placed.
    """
    hand_eye = previous.hand_eye
    reason = lens_change(previous, new, hand_eye.camera, max_shift_px=max_shift_px)
    if reason or hand_eye.base_in_world is None:
        return reason
    degrees, mm = world_shift(previous, new)
    if degrees > max_rotation_deg or mm > max_translation_mm:
        return ("the reference camera changed, so its robot base in the world is in another frame"
                if not np.isfinite(degrees) else
                f"the rig's cameras moved up to {degrees:.2f} deg / {mm:.1f} mm, so its robot base in the world is "
                "off by as much")
    return None


def lens_change(previous: Calibration, new: Calibration, name: str, *, max_shift_px: float = MAX_SHIFT_PX) -> str | None:
    """Why camera ``name``'s intrinsics in ``previous`` no longer hold in ``new``, or None when they do (or
    ``previous`` does not hold it: nothing to compare)."""
    if name not in previous.names:
        return None  # a camera the previous file did not hold as a rig camera: nothing to compare
    if name not in new.names:
        return f"{name} is not in the new calibration"
    old_camera, new_camera = previous.camera(name), new.camera(name)
    if old_camera.model != new_camera.model:
        return f"{name}'s lens model changed ({old_camera.model} -> {new_camera.model})"
    shift = lens_shift_px(old_camera, new_camera)
    if shift > max_shift_px:
        return f"{name}'s intrinsics changed (up to {shift:.2f} px over its image)"
    return None
