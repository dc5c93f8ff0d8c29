"""Lift 2-D skeletons to 3-D: weighted multi-view DLT with fallback, then a clip-level optimisation.

The optimisation follows the second seed (Rato et al., IROS 2024): over a clip, minimise the
confidence-weighted reprojection error, the spread of every bone's length over the frames and, for
occluded joints, the frame-to-frame motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from cellkit.core.errors import CellkitError
from cellkit.core.people.keypoints import OPENPOSE18, normalise_missing
from cellkit.core.triangulate import REJECT_THRESHOLD_PX, triangulate_rejecting, undistort_pixels


class LiftingError(CellkitError):
    """The keypoints, calibration and selection given to lifting do not fit together."""


@dataclass(frozen=True)
class Lifted:
    """3-D joints of a clip.

    Parameters
    ----------
    joints : ndarray (F, J, 3), mm
        NaN where no two confident views saw the joint, or (`triangulate_clip`) its views could not be
        brought under the reprojection threshold.
    n_views : ndarray (F, J) int
        Views used per joint (after rejection).
    fell_back : ndarray (F, J) bool
        The selected views were not enough and every confident view was used instead.
    rejected : ndarray (C, F, J) bool
        Confident (and chosen) views left out of the joint because the views disagreed by more than the
        reprojection threshold (every view of a joint that could not be resolved: NaN in ``joints``).
    """

    joints: np.ndarray
    n_views: np.ndarray
    fell_back: np.ndarray
    rejected: np.ndarray


def _check(cameras, keypoints) -> np.ndarray:
    kp = normalise_missing(keypoints)
    if kp.ndim != 4 or kp.shape[0] != len(cameras) or kp.shape[-1] != 3:
        raise LiftingError(f"keypoints must be (n_cameras={len(cameras)}, n_frames, n_joints, 3), got {kp.shape}")
    return kp


def triangulate_clip(cameras, keypoints: np.ndarray, selection: np.ndarray | None = None,
                     min_confidence: float = 0.3, fallback: bool = True,
                     reproj_threshold_px: float | None = REJECT_THRESHOLD_PX, drop_unresolved: bool = True) -> Lifted:
    """Confidence-weighted DLT of every joint in every frame, leaving out the views that disagree.

    Parameters
    ----------
    cameras : sequence of CameraModel, length C
    keypoints : ndarray (C, F, J, 3)
        Distorted px and confidence; the confidence is the DLT weight.
    selection : ndarray (F, C) bool, optional
        Cameras chosen per frame (e.g. by view selection); None = every camera.
    min_confidence : float
        Observations below it are not used.
    fallback : bool
        Where the selected cameras give fewer than two confident views of a joint, use every camera with
        a confident view instead of losing the joint.
    reproj_threshold_px : float or None
        Per joint, while the mean reprojection error of its views is over this many px and more than two
        views remain, drop the view whose removal lowers it most and triangulate again
        (`cellkit.core.triangulate.triangulate_rejecting`; default 15 px, Pose2Sim's). None or 0 = plain
        weighted DLT over every chosen view.
    drop_unresolved : bool
        With rejection on, a joint whose last views still disagree by more than the threshold is NaN (not
        lifted; `lift_clip`'s optimisation fills it from its neighbours) rather than placed where two
        inconsistent rays nearly meet.
    """
    kp = _check(cameras, keypoints)
    C, F, J = kp.shape[:3]
    sel = np.ones((F, C), dtype=bool) if selection is None else np.asarray(selection, dtype=bool)
    if sel.shape != (F, C):
        raise LiftingError(f"selection must be (n_frames={F}, n_cameras={C}), got {sel.shape}")
    und = np.stack([undistort_pixels(kp[c, ..., :2].reshape(-1, 2), cam.K, cam.dist, cam.model) for c, cam in enumerate(cameras)])
    conf = kp[..., 2].reshape(C, -1)
    confident = (conf >= min_confidence) & np.isfinite(und).all(-1)
    P = np.stack([cam.projection_matrix for cam in cameras])
    chosen = confident & np.repeat(sel.T, J, axis=1)
    fell_back = np.zeros(F * J, dtype=bool)
    if fallback:
        fell_back = (chosen.sum(0) < 2) & (confident.sum(0) >= 2)
        chosen = np.where(fell_back, confident, chosen)
    joints, used = triangulate_rejecting(P, und, np.where(chosen, conf, 0.0), reproj_threshold_px,
                                         drop_unresolved=drop_unresolved)
    return Lifted(joints.reshape(F, J, 3), used.sum(0).reshape(F, J), fell_back.reshape(F, J),
                  (chosen & ~used).reshape(C, F, J))


def reprojection_errors(cameras, joints: np.ndarray, keypoints: np.ndarray, min_confidence: float = 0.0) -> np.ndarray:
    """Pixel distance between projected 3-D joints (F, J, 3) and detections (C, F, J, 3); NaN where unobserved."""
    kp = _check(cameras, keypoints)
    F, J = joints.shape[:2]
    out = np.full(kp.shape[:3], np.nan)
    for c, cam in enumerate(cameras):
        proj = cam.project(np.asarray(joints, dtype=np.float64).reshape(-1, 3)).reshape(F, J, 2)
        err = np.linalg.norm(proj - kp[c, ..., :2], axis=-1)
        out[c] = np.where(kp[c, ..., 2] > min_confidence, err, np.nan)
    return out


def _fill_gaps(joints: np.ndarray) -> np.ndarray:
    """Linear interpolation over time of missing joints (edges held), per joint and axis."""
    out = joints.copy()
    t = np.arange(len(joints))
    for j in range(joints.shape[1]):
        ok = np.isfinite(joints[:, j]).all(-1)
        if ok.any() and not ok.all():
            for a in range(3):
                out[:, j, a] = np.interp(t, t[ok], joints[ok, j, a])
    return out


def _initial_guess(cameras, kp: np.ndarray, joints: np.ndarray, bones, min_confidence: float) -> np.ndarray:
    """Fill the joints DLT could not place: carried along by a placed neighbour, then put on the ray of a view.

    A missing joint takes its offset from a bone neighbour at the nearest frame where both were placed and
    follows that neighbour; with no neighbour it is interpolated over time. When one camera still sees it
    confidently, the guess moves to the closest point of that camera's ray.
    """
    x = _fill_gaps(joints)
    placed = np.isfinite(joints).all(-1)
    F, J = placed.shape
    neighbours = {j: [b if a == j else a for a, b in bones if j in (a, b)] for j in range(J)}
    frames = np.arange(F)
    for f, j in zip(*np.nonzero(~placed)):
        for n in neighbours[j]:
            both = placed[:, j] & placed[:, n]
            if placed[f, n] and both.any():
                g = frames[both][np.argmin(np.abs(frames[both] - f))]
                x[f, j] = joints[f, n] + joints[g, j] - joints[g, n]
                break
        conf = kp[:, f, j, 2]
        c = int(np.argmax(conf))
        if conf[c] >= min_confidence and np.isfinite(x[f, j]).all():
            cam = cameras[c]
            uv = undistort_pixels(kp[c, f, j, :2][None], cam.K, cam.dist, cam.model)[0]
            ray = cam.R.T @ np.linalg.solve(cam.K, [uv[0], uv[1], 1.0])
            ray /= np.linalg.norm(ray)
            origin = cam.center
            x[f, j] = origin + max(float((x[f, j] - origin) @ ray), 1.0) * ray
    return x


def optimise_clip(cameras, keypoints: np.ndarray, initial: np.ndarray, selection: np.ndarray | None = None,
                  bones=OPENPOSE18.bones, bone_weight: float = 1.0, temporal_weight: float = 1.0,
                  min_confidence: float = 0.3, loss_scale_px: float = 5.0, max_nfev: int = 30,
                  rejected: np.ndarray | None = None) -> np.ndarray:
    """Refine a clip's 3-D joints (seed 2: f = sum e_ll + sum (e_rp + e_ff)).

    Parameters
    ----------
    cameras : sequence of CameraModel (C)
    keypoints : ndarray (C, F, J, 3)
    initial : ndarray (F, J, 3), mm
        E.g. `triangulate_clip` joints; gaps are filled by `_initial_guess`, joints never placed stay NaN.
    selection : ndarray (F, C) bool, optional
        Cameras whose detections enter the reprojection term; as in `triangulate_clip`, a joint with
        fewer than two confident selected views uses every confident view.
    bones : sequence of (int, int)
        Bones whose length should stay constant over the clip (one free length per bone).
    bone_weight : float
        Weight of a bone-length deviation of 1 mm relative to a reprojection error of 1 px.
    temporal_weight : float
        Weight (per mm) of the frame-to-frame motion of occluded joints (fewer than two confident views).
    loss_scale_px : float
        soft-L1 scale of the reprojection residuals (robust to wrong detections).
    rejected : ndarray (C, F, J) bool, optional
        Observations left out of the reprojection term, e.g. `Lifted.rejected` (the views the DLT
        rejected for disagreeing with the others).

    Returns
    -------
    ndarray (F, J, 3), mm
    """
    kp = _check(cameras, keypoints)
    C, F, J = kp.shape[:3]
    x0 = _initial_guess(cameras, kp, np.asarray(initial, dtype=np.float64), bones, min_confidence)
    known = np.isfinite(x0).all(-1)[0]                       # joints with at least one estimate in the clip
    if not known.any():
        return x0
    jidx = -np.ones(J, dtype=int)
    jidx[known] = np.arange(known.sum())
    Jk = int(known.sum())
    bones = [(a, b) for a, b in bones if known[a] and known[b]]
    lengths0 = np.array([np.nanmedian(np.linalg.norm(x0[:, a] - x0[:, b], axis=-1)) for a, b in bones])
    confident = kp[..., 2] >= min_confidence
    if selection is not None:
        sel = np.asarray(selection, dtype=bool).T[:, :, None] & confident
        confident = np.where((sel.sum(0) < 2)[None], confident, sel)
    if rejected is not None:
        rejected = np.asarray(rejected, dtype=bool)
        if rejected.shape != (C, F, J):
            raise LiftingError(f"rejected must be (n_cameras={C}, n_frames={F}, n_joints={J}), got {rejected.shape}")
        confident = confident & ~rejected
    obs = confident & known[None, None, :]
    oc, of, oj = np.nonzero(obs)
    w_obs = kp[oc, of, oj, 2]
    uv_obs = kp[oc, of, oj, :2]
    occluded = (obs.sum(0) < 2) & known[None, :]
    occluded[0] = False
    tf, tj = np.nonzero(occluded)
    n_var = F * Jk * 3 + len(bones)

    def var(f, j):
        return (f * Jk + jidx[j]) * 3

    def unpack(x):
        return x[: F * Jk * 3].reshape(F, Jk, 3), x[F * Jk * 3:]

    sw_b, sw_t = np.sqrt(bone_weight), np.sqrt(temporal_weight)
    s2 = float(loss_scale_px) ** 2

    def residuals(x):
        X, L = unpack(x)
        proj = np.empty((len(oc), 2))
        for c, cam in enumerate(cameras):
            m = oc == c
            proj[m] = cam.project(X[of[m], jidx[oj[m]]])
        # a point behind a camera has no projection; it contributes nothing rather than NaN
        r = np.nan_to_num((w_obs[:, None] * (proj - uv_obs)).ravel(), nan=0.0)
        # soft-L1 on the reprojection terms only: r'^2 = 2 s^2 (sqrt(1 + (r / s)^2) - 1)
        r_rp = np.sign(r) * np.sqrt(2.0 * s2 * (np.sqrt(1.0 + r * r / s2) - 1.0))
        r_ll = np.concatenate([sw_b * (np.linalg.norm(X[:, jidx[a]] - X[:, jidx[b]], axis=-1) - L[k])
                               for k, (a, b) in enumerate(bones)]) if bones else np.zeros(0)
        r_ff = (sw_t * (X[tf, jidx[tj]] - X[tf - 1, jidx[tj]])).ravel()
        return np.concatenate([r_rp, r_ll, r_ff])

    n_rp, n_ll, n_ff = 2 * len(oc), F * len(bones), 3 * len(tf)
    sparsity = lil_matrix((n_rp + n_ll + n_ff, n_var), dtype=np.int8)
    for i, (f, j) in enumerate(zip(of, oj)):
        sparsity[2 * i: 2 * i + 2, var(f, j): var(f, j) + 3] = 1
    row = n_rp
    for k, (a, b) in enumerate(bones):
        for f in range(F):
            sparsity[row, var(f, a): var(f, a) + 3] = 1
            sparsity[row, var(f, b): var(f, b) + 3] = 1
            sparsity[row, F * Jk * 3 + k] = 1
            row += 1
    for i, (f, j) in enumerate(zip(tf, tj)):
        for a in range(3):
            sparsity[row + 3 * i + a, var(f, j) + a] = 1
            sparsity[row + 3 * i + a, var(f - 1, j) + a] = 1
    x_init = np.concatenate([x0[:, known].ravel(), lengths0])
    result = least_squares(residuals, x_init, jac_sparsity=sparsity.tocsr(), method="trf", x_scale="jac",
                           max_nfev=max_nfev)
    X, _ = unpack(result.x)
    out = np.full((F, J, 3), np.nan)
    out[:, known] = X
    return out


def lift_clip(cameras, keypoints: np.ndarray, selection: np.ndarray | None = None, optimise: bool = True,
              window: int = 50, min_confidence: float = 0.3, reproj_threshold_px: float | None = REJECT_THRESHOLD_PX,
              **options) -> Lifted:
    """`triangulate_clip`, then `optimise_clip` over consecutive windows of ``window`` frames.

    The views the DLT rejected (mean reprojection error of a joint's views over ``reproj_threshold_px``,
    see `triangulate_clip`) stay out of the optimisation's reprojection term too; ``options`` go to
    `optimise_clip`.
    """
    lifted = triangulate_clip(cameras, keypoints, selection, min_confidence, reproj_threshold_px=reproj_threshold_px)
    if not optimise:
        return lifted
    kp = _check(cameras, keypoints)
    joints = lifted.joints.copy()
    for start in range(0, kp.shape[1], window):
        part = slice(start, start + window)
        sel = None if selection is None else np.asarray(selection)[part]
        joints[part] = optimise_clip(cameras, kp[:, part], lifted.joints[part], sel, min_confidence=min_confidence,
                                     rejected=lifted.rejected[:, part], **options)
    return Lifted(joints, lifted.n_views, lifted.fell_back, lifted.rejected)


def mpjpe(predicted: np.ndarray, truth: np.ndarray) -> float:
    """Mean per-joint position error, mm, over joints finite in both (F, J, 3) arrays."""
    err = np.linalg.norm(np.asarray(predicted) - np.asarray(truth), axis=-1)
    return float(np.nanmean(err)) if np.isfinite(err).any() else float("nan")


def pck3d(predicted: np.ndarray, truth: np.ndarray, threshold_mm: float = 150.0) -> float:
    """3DPCK: share of true joints whose estimate lies within ``threshold_mm`` (a missing estimate counts as wrong)."""
    err = np.linalg.norm(np.asarray(predicted) - np.asarray(truth), axis=-1)
    has_truth = np.isfinite(np.asarray(truth)).all(-1)
    return float((np.nan_to_num(err, nan=np.inf)[has_truth] < threshold_mm).mean())
