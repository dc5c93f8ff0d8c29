"""What `cellkit.core.people.refinement.refine_extrinsics` returns: the minimised cost term by term, the refined
cameras and the reprojection error a user compares, before and after over one set of detections."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellkit.core.errors import CellkitError

__all__ = ["Refinement", "RefinementCost", "RefinementError", "compared_rms"]


class RefinementError(CellkitError):
    """The refinement cannot run with the cameras and keypoints it was given."""


@dataclass(frozen=True)
class RefinementCost:
    """The cost the refinement minimises, term by term (each half a sum of squared residuals).

    Parameters
    ----------
    reprojection : float
        Robust reprojection: Cauchy loss (scale ``loss_scale_px``) of the confidence-weighted reprojection
        error of every confident detection, px^2.
    bones : float
        Bone lengths: squared deviation of every frame's bones from its operator's lengths, times
        ``bone_weight``, mm^2 counted as px^2.
    prior : float
        Pose prior: Cauchy loss of each refined camera's move from its given pose (0 at the given pose).
    """

    reprojection: float
    bones: float
    prior: float

    @property
    def total(self) -> float:
        """The sum of the three terms: what Levenberg-Marquardt lowers."""
        return self.reprojection + self.bones + self.prior


@dataclass(frozen=True)
class Refinement:
    """Refined extrinsics, the cost the fit minimised and the reprojection error a user compares.

    Every (before, after) pair is at the given calibration and at the refined one, each with the joints and
    bone lengths the same cost fits to it: "before" holds the given poses, "after" frees the refined ones,
    so the difference is what the new poses change. (From the joints the given calibration triangulates,
    where the fit starts, the cost falls 18x even for a camera that did not move: their bones are not of
    one length.)

    The RMS figures (undistorted px, unweighted) are over one set of detections both times: the confident
    detections that are inliers (error under ``gate_px``, 3 Cauchy scales) before or after. A gate applied
    before the fit alone would drop the detections of a camera moved far enough, the very errors the
    refinement removes; the "after" inliers alone would drop those the fit pushed out; and each figure over
    its own inliers (what ``rms_px`` once was) compares different detections: a moved camera's join the
    "after" set, and the RMS could rise while every camera improved. The union keeps both kinds and leaves
    out only what neither calibration explains (another person, a swapped joint), which would swamp an RMS.
    Refining a camera that did not move leaves the figures nearly equal (4.465 -> 4.464 px on the tests'
    synthetic cell); one bumped 2 deg / 50 mm goes 8.6 -> 4.3 px there.

    Parameters
    ----------
    cameras : tuple of CameraModel
        Every camera, the refined ones with their new pose.
    refined : tuple of str
        Names of the cameras whose pose was refined.
    rotation_deg, translation_mm : dict name -> float
        How far each refined camera moved from the given calibration (rotation angle, centre).
    rms_px : (float, float)
        Reprojection RMS over every camera's compared detections, before and after.
    n_frames : int
        Frames used (the operator in at least two cameras).
    success : bool
    message : str
        How Levenberg-Marquardt stopped.
    cost : (RefinementCost, RefinementCost)
        The minimised cost before and after.
    refined_rms_px, fixed_rms_px : (float, float)
        Reprojection RMS over the refined cameras' compared detections, and over the fixed cameras', before
        and after. The fixed cameras' RMS can rise: their joints move to meet the refined cameras too.
    camera_rms_px : dict name -> (float, float)
        Reprojection RMS of each camera's compared detections, before and after (NaN where it has none).
    n_compared : int
        Detections the RMS figures are over.
    n_detections : int
        Confident detections of placed joints, every one in the cost.
    gate_px : float
        The inlier gate of the compared set, px.
    """

    cameras: tuple
    refined: tuple[str, ...]
    rotation_deg: dict
    translation_mm: dict
    rms_px: tuple[float, float]
    n_frames: int
    success: bool
    message: str
    cost: tuple[RefinementCost, RefinementCost]
    refined_rms_px: tuple[float, float]
    fixed_rms_px: tuple[float, float]
    camera_rms_px: dict
    n_compared: int
    n_detections: int
    gate_px: float


def compared_rms(before: np.ndarray, after: np.ndarray, gate_px: float):
    """The detections compared (an inlier under ``gate_px`` before or after) and ``rms(mask)``, their
    (before, after) RMS among ``mask`` (NaN, NaN where none).

    Parameters
    ----------
    before, after : ndarray (N,)
        Reprojection error of each detection at the start and at the end, px (NaN: not projected).
    gate_px : float
    """
    compared = ((before < gate_px) | (after < gate_px)) & np.isfinite(before) & np.isfinite(after)

    def rms(mask):
        m = mask & compared
        if not m.any():
            return float("nan"), float("nan")
        return float(np.sqrt(np.mean(before[m] ** 2))), float(np.sqrt(np.mean(after[m] ** 2)))

    return compared, rms
