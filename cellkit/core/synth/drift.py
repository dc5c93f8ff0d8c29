"""A camera of the synthetic people cell bumped mid-clip: the ground truth of the drift check and refinement."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cellkit.core.geometry import rotvec_to_matrix
from cellkit.core.synth.people import PeopleDataset


def bumped_camera(camera, rotation_deg: float, translation_mm: float, seed: int = 0):
    """``camera`` (a CameraModel) turned by ``rotation_deg`` about a random axis through its centre and
    its centre moved by ``translation_mm`` in a random direction (both drawn from ``seed``)."""
    rng = np.random.default_rng(seed)
    axis, direction = rng.normal(size=3), rng.normal(size=3)
    R = rotvec_to_matrix(np.radians(rotation_deg) * axis / np.linalg.norm(axis)) @ camera.R
    center = camera.center + translation_mm * direction / np.linalg.norm(direction)
    return replace(camera, R=R, t=-R @ center)


def bump_camera(dataset: PeopleDataset, camera: str, rotation_deg: float, translation_mm: float,
                from_frame: int = 0, seed: int = 0) -> tuple[PeopleDataset, object]:
    """The dataset as the bumped camera would have seen it from ``from_frame`` on.

    Each detection keeps its noise: the pixel moves by the difference between the true joint's projection
    in the bumped and in the calibrated camera; joints leaving the image are dropped.

    Parameters
    ----------
    dataset : PeopleDataset
    camera : str
        Name of the camera that moves.
    rotation_deg, translation_mm : float
        Size of the bump (see `bumped_camera`).
    from_frame : int
        Index of the first frame after the bump.
    seed : int
        Draws the bump's rotation axis and direction.

    Returns
    -------
    (PeopleDataset, CameraModel)
        The new dataset (its ``cameras`` are still the calibrated ones) and the bumped camera (the truth).
    """
    c = dataset.names.index(camera)
    new = bumped_camera(dataset.cameras[c], rotation_deg, translation_mm, seed)
    kp = dataset.keypoints.copy()
    kp[c, from_frame:] = bump_detections(dataset.cameras[c], new, kp[c, from_frame:], dataset.joints[from_frame:])
    return replace(dataset, keypoints=kp), new


def bump_detections(camera, bumped, detections: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Detections (F, J, 3) of ``camera`` as ``bumped`` would have made them, keeping their noise.

    Parameters
    ----------
    camera, bumped : CameraModel
        The calibrated camera and the same camera moved.
    detections : ndarray (F, J, 3)
        px, px, confidence; (NaN, NaN, 0) = missing.
    joints : ndarray (F, J, 3), mm
        Where the joints are (the truth, or a triangulation from every camera); a detection whose joint
        is NaN, or that leaves the image, is dropped.

    Returns
    -------
    ndarray (F, J, 3)
    """
    out = np.array(detections, dtype=np.float64, copy=True)
    X = np.asarray(joints, dtype=np.float64).reshape(-1, 3)
    out[..., :2] += (bumped.project(X) - camera.project(X)).reshape(out.shape[:-1] + (2,))
    w, h = camera.image_size
    inside = (out[..., 0] >= 0) & (out[..., 0] <= w - 1) & (out[..., 1] >= 0) & (out[..., 1] <= h - 1)
    out[~inside] = (np.nan, np.nan, 0.0)
    return out
