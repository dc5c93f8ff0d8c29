"""Calibration accuracy against known truth (synthetic cells, surveyed rigs)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellkit.core.calib.calibration import Calibration, CameraModel
from cellkit.core.geometry import compose, invert, rotation_angle_deg


@dataclass(frozen=True)
class CameraError:
    """Errors of one camera against truth, in the reference camera's frame.

    Parameters
    ----------
    name : str
    rotation_deg : float
        Angle of R_est R_true^T.
    translation_mm : float
        Distance between estimated and true camera centres.
    focal_pct : float
        Largest of |fx - fx_true| / fx_true and the same for fy, percent.
    principal_px : float
        Distance between estimated and true principal points.
    """

    name: str
    rotation_deg: float
    translation_mm: float
    focal_pct: float
    principal_px: float


def to_reference_frame(cameras: list[CameraModel], reference: str) -> list[CameraModel]:
    """Re-express camera poses so that ``reference`` is at the origin with identity rotation."""
    ref = next(c for c in cameras if c.name == reference)
    R_rw, t_rw = invert(ref.R, ref.t)  # reference camera -> world
    out = []
    for cam in cameras:
        R, t = compose(cam.R, cam.t, R_rw, t_rw)
        out.append(CameraModel(cam.name, cam.image_size, cam.K, cam.dist, R, t, cam.rms_px, cam.n_views, model=cam.model))
    return out


def compare_to_truth(calibration: Calibration, truth: list[CameraModel]) -> list[CameraError]:
    """Per-camera errors of ``calibration`` against true cameras given in any world frame.

    Parameters
    ----------
    calibration : Calibration
        World frame = its reference camera.
    truth : list of CameraModel
        True cameras (same names), e.g. from a synthetic cell's ``truth.json``.

    Returns
    -------
    list of CameraError, in the calibration's camera order
    """
    true_ref = {c.name: c for c in to_reference_frame(truth, calibration.reference)}
    est_ref = to_reference_frame(list(calibration.cameras), calibration.reference)
    errors = []
    for est in est_ref:
        true = true_ref[est.name]
        focal = max(abs(est.K[0, 0] / true.K[0, 0] - 1.0), abs(est.K[1, 1] / true.K[1, 1] - 1.0)) * 100.0
        errors.append(CameraError(
            est.name,
            float(rotation_angle_deg(est.R, true.R)),
            float(np.linalg.norm(est.center - true.center)),
            float(focal),
            float(np.hypot(*(est.K[:2, 2] - true.K[:2, 2]))),
        ))
    return errors


def format_truth_table(errors: list[CameraError]) -> str:
    """The errors as a small text table with the worst values on the last line."""
    lines = ["errors against truth", "camera  rot deg  trans mm  focal %  pp px"]
    for e in errors:
        lines.append(f"{e.name:>6}  {e.rotation_deg:7.3f}  {e.translation_mm:8.2f}  {e.focal_pct:7.3f}  {e.principal_px:5.2f}")
    lines.append(
        f" worst  {max(e.rotation_deg for e in errors):7.3f}  {max(e.translation_mm for e in errors):8.2f}  "
        f"{max(e.focal_pct for e in errors):7.3f}  {max(e.principal_px for e in errors):5.2f}"
    )
    return "\n".join(lines)
