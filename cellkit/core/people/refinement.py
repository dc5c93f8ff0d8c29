"""Refine camera extrinsics from the operator's keypoints: bundle adjustment with people as the target.

Unknowns: the pose of every camera being refined (6 each), every joint of every frame (3 each) and one
length per bone for the whole clip. Residuals: the confidence-weighted reprojection error of every
confident detection (Cauchy loss, robust to wrong detections) and, per frame and bone, the deviation of
the bone from its clip length. The cameras not refined stay where the calibration puts them: they keep
its world frame and scale, so at least two must stay fixed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from cellkit.core.errors import CellkitError
from cellkit.core.people.lifting import triangulate_clip
from cellkit.core.people.pose_correction import corrected_camera, correction_size
from cellkit.core.triangulate import undistort_pixels


class RefinementError(CellkitError):
    """The refinement cannot run with the cameras and keypoints it was given."""


@dataclass(frozen=True)
class Refinement:
    """Refined extrinsics.

    Parameters
    ----------
    cameras : tuple of CameraModel
        Every camera, the refined ones with their new pose.
    refined : tuple of str
        Names of the cameras whose pose was refined.
    rotation_deg, translation_mm : dict name -> float
        How far each refined camera moved from the given calibration (rotation angle, centre).
    rms_px : float
        Reprojection RMS (undistorted px) over the inlier detections before and after, as (before, after).
    n_frames : int
        Frames used (the operator in at least two cameras).
    success : bool
    message : str
    """

    cameras: tuple
    refined: tuple[str, ...]
    rotation_deg: dict
    translation_mm: dict
    rms_px: tuple[float, float]
    n_frames: int
    success: bool
    message: str


def _cauchy(r: np.ndarray, scale: float) -> np.ndarray:
    """Residuals whose squares sum to the Cauchy cost: r'^2 = s^2 log(1 + (r / s)^2)."""
    return np.sign(r) * scale * np.sqrt(np.log1p((r / scale) ** 2))


def refine_extrinsics(cameras, keypoints: np.ndarray, refine: list[str], bones=(),
                      min_confidence: float = 0.3, loss_scale_px: float = 8.0, bone_weight: float = 1.0,
                      max_frames: int | None = None, max_nfev: int = 40) -> Refinement:
    """Bundle-adjust the poses of cameras ``refine`` over the operator's joints.

    Parameters
    ----------
    cameras : sequence of CameraModel (C)
    keypoints : ndarray (C, F, J, 3)
        The operator per camera and frame (distorted px, confidence).
    refine : list of str
        Cameras whose pose is refined; the others hold the world frame and scale.
    bones : sequence of (int, int)
        Joint pairs whose length is constant over the clip (e.g. the schema's bones).
    min_confidence : float
        Detections below it are not used.
    loss_scale_px : float
        Cauchy scale of the reprojection residuals, px.
    bone_weight : float
        Weight of 1 mm of bone-length deviation against 1 px of reprojection error.
    max_frames : int, optional
        Use at most this many frames, evenly spread over the clip.
    max_nfev : int
        Function evaluations of the trust-region solver.

    Returns
    -------
    Refinement

    Raises
    ------
    RefinementError
        A camera name not in the rig, fewer than two fixed cameras, or fewer than 20 frames with joints.
    """
    names = [c.name for c in cameras]
    refine = list(refine)
    unknown = [n for n in refine if n not in names]
    if unknown:
        raise RefinementError(f"no camera {', '.join(unknown)} in the calibration (cameras: {', '.join(names)})")
    free = [names.index(n) for n in refine]
    if len(cameras) - len(free) < 2:
        raise RefinementError(f"refining {len(free)} of {len(cameras)} cameras leaves fewer than two fixed: the fixed "
                              "cameras keep the calibration's world frame and scale, two at least are needed")
    kp = np.asarray(keypoints, dtype=np.float64)
    C, F, J = kp.shape[:3]
    if max_frames is not None and F > max_frames:
        kp = kp[:, np.linspace(0, F - 1, max_frames).round().astype(int)]
        F = kp.shape[1]
    start = triangulate_clip(cameras, kp, min_confidence=min_confidence).joints
    obs = (kp[..., 2] >= min_confidence) & np.isfinite(start).all(-1)[None]
    frames = np.flatnonzero(obs.any(0).any(1))
    if len(frames) < 20:
        raise RefinementError(f"only {len(frames)} frames have joints seen by two cameras; 20 at least are needed")
    kp, start, obs = kp[:, frames], start[frames], obs[:, frames]
    F = len(frames)
    und = np.stack([undistort_pixels(kp[c, ..., :2].reshape(-1, 2), cam.K, cam.dist).reshape(F, J, 2)
                    for c, cam in enumerate(cameras)])
    placed = np.isfinite(start).all(-1)                      # (F, J) joints that are unknowns
    pidx = -np.ones((F, J), dtype=int)
    pidx[placed] = np.arange(placed.sum())
    n_pts = int(placed.sum())
    oc, of, oj = np.nonzero(obs & placed[None])
    w_obs = kp[oc, of, oj, 2]
    uv_obs = und[oc, of, oj]
    bones = [(a, b) for a, b in bones if a < J and b < J]
    bf, bk = [], []
    for k, (a, b) in enumerate(bones):
        both = np.flatnonzero(placed[:, a] & placed[:, b])
        bf.append(both)
        bk.append(np.full(len(both), k))
    bf, bk = (np.concatenate(v) if v else np.zeros(0, int) for v in (bf, bk))
    ba = np.array([bones[k][0] for k in bk], dtype=int)
    bb = np.array([bones[k][1] for k in bk], dtype=int)
    lengths0 = np.array([np.nanmedian(np.linalg.norm(start[:, a] - start[:, b], axis=-1)) for a, b in bones])
    n_cam = 6 * len(free)
    slot = {c: i for i, c in enumerate(free)}
    sw = np.sqrt(bone_weight)

    def posed(x):
        return [corrected_camera(cam, x[6 * slot[c]: 6 * slot[c] + 6]) if c in slot else cam
                for c, cam in enumerate(cameras)]

    def project(x):
        X = x[n_cam: n_cam + 3 * n_pts].reshape(-1, 3)
        proj = np.empty((len(oc), 2))
        for c, cam in enumerate(posed(x)):
            m = oc == c
            P = X[pidx[of[m], oj[m]]] @ cam.R.T + cam.t
            proj[m] = (P[:, :2] / P[:, 2:3]) @ cam.K[:2, :2].T + cam.K[:2, 2]
        return X, proj

    def residuals(x):
        X, proj = project(x)
        r = np.nan_to_num((w_obs[:, None] * (proj - uv_obs)).ravel(), nan=0.0)
        L = x[n_cam + 3 * n_pts:]
        r_b = sw * (np.linalg.norm(X[pidx[bf, ba]] - X[pidx[bf, bb]], axis=-1) - L[bk]) if len(bk) else np.zeros(0)
        return np.concatenate([_cauchy(r, loss_scale_px), r_b])

    n_var = n_cam + 3 * n_pts + len(bones)
    sparsity = lil_matrix((2 * len(oc) + len(bk), n_var), dtype=np.int8)
    rows = np.arange(len(oc))
    for c in free:
        m = rows[oc == c]
        for d in range(2):
            for p in range(6):
                sparsity[2 * m + d, 6 * slot[c] + p] = 1
    cols = n_cam + 3 * pidx[of, oj]
    for d in range(2):
        for a in range(3):
            sparsity[2 * rows + d, cols + a] = 1
    brow = 2 * len(oc) + np.arange(len(bk))
    for a in range(3):
        sparsity[brow, n_cam + 3 * pidx[bf, ba] + a] = 1
        sparsity[brow, n_cam + 3 * pidx[bf, bb] + a] = 1
    sparsity[brow, n_cam + 3 * n_pts + bk] = 1
    x0 = np.concatenate([np.zeros(n_cam), start[placed].ravel(), lengths0])

    def rms(x):
        _, proj = project(x)
        e = np.linalg.norm(proj - uv_obs, axis=-1)
        inlier = e < 3 * loss_scale_px
        return float(np.sqrt(np.mean(e[inlier] ** 2))) if inlier.any() else float("nan")

    result = least_squares(residuals, x0, jac_sparsity=sparsity.tocsr(), method="trf", x_scale="jac",
                           max_nfev=max_nfev, tr_solver="lsmr")
    new = posed(result.x)
    rot, move = {}, {}
    for c in free:
        rot[names[c]], move[names[c]] = correction_size(cameras[c], result.x[6 * slot[c]: 6 * slot[c] + 6])
    return Refinement(tuple(new), tuple(refine), rot, move, (rms(x0), rms(result.x)), F, bool(result.success),
                      str(result.message))
