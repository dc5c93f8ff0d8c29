"""The drift check's evidence: one camera's leave-one-out residual field and its sliding-window scan.

For camera c, the operator's joints triangulated by the other cameras are put in c's frame and compared
with c's detections (undistorted px). `window_scan` fits a small rotation (or rotation and translation) of
c over every window of frames (linearised at the calibration, so every frame adds its normal equations and
a window is a difference of running sums) and scores it against the frames' spread.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.stats import f as f_dist

from cellkit.core.people.pose_correction import (CAUCHY_SIGMAS, correction_jacobian, frame_normal_equations,
                                                 project_pinhole, robust_sigma)
from cellkit.core.triangulate import triangulate_rejecting, undistort_pixels

@dataclass(frozen=True)
class ResidualField:
    """One camera's leave-one-out residual field (F frames, J joints), from `residual_field`."""

    points: np.ndarray      # (F, J, 3) mm in the camera's frame, placed by the other cameras
    observed: np.ndarray    # (F, J, 2) undistorted px
    weights: np.ndarray     # (F, J) confidence, 0 = unused
    usable: np.ndarray      # (F,) bool
    mismatch: np.ndarray    # (F,) bool
    residual: np.ndarray    # (F,) median residual length px


def outside_ring(cameras, joints: np.ndarray) -> np.ndarray:
    """Frames (F,) whose person (joints (F, J, 3) mm) stands outside the ring of cameras.

    The ring: a sphere around the cameras' centroid through the farthest camera. Someone beyond it is
    a bystander walking past the cell, not the operator inside it. Frames without joints are False.
    """
    centers = np.stack([c.center for c in cameras])
    mid = centers.mean(0)
    radius = np.linalg.norm(centers - mid, axis=1).max()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # frames without joints give NaN: not outside
        root = np.nanmedian(joints, axis=1)
    return np.linalg.norm(root - mid, axis=1) > radius


def undistorted_detections(cameras, kp, min_confidence):
    C, F, J = kp.shape[:3]
    und = np.stack([undistort_pixels(kp[c, ..., :2].reshape(-1, 2), cam.K, cam.dist, cam.model).reshape(F, J, 2)
                    for c, cam in enumerate(cameras)])
    conf = np.where((kp[..., 2] >= min_confidence) & np.isfinite(und).all(-1), kp[..., 2], 0.0)
    return und, conf


def triangulate_views(views, threshold, needed):
    """Joints (F, J, 3) at the (F, J) ``needed`` from views [(P (3, 4), undistorted px (F, J, 2), conf (F, J))]."""
    P = np.stack([v[0] for v in views])
    und = np.stack([v[1] for v in views])
    conf = np.stack([v[2] for v in views])
    needed = needed & ((conf > 0).sum(0) >= 2)
    out = np.full(needed.shape + (3,), np.nan)
    if needed.any():
        X, _ = triangulate_rejecting(P, und[:, needed], conf[:, needed], threshold)
        out[needed] = X
    return out


def residual_field(camera, joints, observed, conf, min_joints) -> ResidualField:
    points = joints @ camera.R.T + camera.t
    ok = np.isfinite(points).all(-1) & (conf > 0) & (points[..., 2] > 0)
    proj = project_pinhole(points, camera.K)
    r = np.where(ok[..., None], observed - proj, np.nan)
    count = ok.sum(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # frames with no joint give NaN, as wanted
        shift = np.nanmedian(r, axis=1)
        spread = np.nanmedian(np.linalg.norm(r - shift[:, None], axis=-1), axis=1)
        lo, hi = np.nanmin(np.where(ok[..., None], proj, np.nan), 1), np.nanmax(np.where(ok[..., None], proj, np.nan), 1)
        residual = np.nanmedian(np.linalg.norm(r, axis=-1), axis=1)
    size = np.maximum(np.linalg.norm(hi - lo, axis=-1), 1.0)
    seen = count >= min_joints
    # another person (or a lost track): far from the projection, or of another shape
    mismatch = seen & ((np.linalg.norm(shift, axis=-1) > 0.5 * size) | (spread > 0.15 * size))
    usable = seen & ~mismatch
    weights = np.where(ok & usable[:, None], conf, 0.0)
    return ResidualField(points, observed, weights, usable, mismatch, np.where(usable, residual, np.nan))


REFERENCES = ("start", "calibration")
#: The window fits a rotation only (3), or rotation and translation (6): a translation's field differs from
#: a rotation's by the joints' parallax (on the synthetic cell 1.2 of a 20 mm move's 4.3-5.0 px are left
#: after the best rotation) and, along the optical axis, by a change of scale. Measured in
#: benchmarks/drift.py, 6 (with `NOISE_SHARE` 0.8) flags a 20 mm move in 27 / 95 frames instead of
#: 120 / 100, but raises false alarms (1 in 24,800 synthetic, 5 in 6,400 Pose2Sim camera-frames, all
#: beside a moved camera), so detection stays with 3.
DETECTION_DOF = 3
#: Ridge on the window's translation (share of a pure translation's own weight): within one window the
#: poses may nearly confound a lateral translation with a rotation, and the baseline's error along such a
#: direction then shows in a later window as a shift of many px (without it, 6 dof raise a false alarm
#: on an unmoved synthetic clip: 14 px of shift where a rotation's window sees 1-2 px).
TRANSLATION_RIDGE = 0.01
NOISE_SHARE = 1.0
#: Pairs of consecutive reference blocks the camera's own dispersion needs before it stands in for the
#: conservative magnitude threshold (`NOISE_SHARE` of the keypoint noise); fewer (a short reference), and
#: the window statistic is not trusted.
MIN_REFERENCE_PAIRS = 3
#: Tail probability per window of the window test (a clip tests a few hundred windows, strongly overlapping).
WINDOW_ALPHA = 1e-4


class WindowScan(NamedTuple):
    """`window_scan`'s result; every array (F,) is indexed by the window's last frame (NaN where none)."""

    shift: np.ndarray        # px, RMS displacement of the window's change of correction
    statistic: np.ndarray    # chi-square (``dof`` degrees of freedom under no move), divided by ``dispersion``
    base_end: int            # last frame of the baseline (-1: compared with the calibration)
    sigma: float             # robust keypoint noise per coordinate, px
    dispersion: np.ndarray   # the reference blocks' dispersion (>= 1), 1 where not calibrated
    calibrated: np.ndarray   # bool: enough reference blocks before the window to estimate the dispersion
    critical: np.ndarray     # the statistic's threshold at `WINDOW_ALPHA`: dof times an F quantile where
                             # calibrated (the dispersion is estimated), else NaN (the caller's own)
    raw: np.ndarray          # the statistic with frames as independent units (not divided)
    starts: np.ndarray       # int (F,): first frame of the window ending there, -1 where none
    pair_ends: np.ndarray    # (P,) last frame of the later block of each pair of consecutive reference blocks
    q: np.ndarray            # (P,) each pair's dispersion, d^T (S_k + S_k-1)^-1 d / dof
    dof: int
    pair_shift: np.ndarray = np.zeros(0)   # (P,) px, RMS displacement of each pair's change of correction
    wander: np.ndarray = np.zeros(0)       # (F,) px, RMS of the pairs' displacements before the window (pooled
                                           # over the cameras as the dispersion is), NaN where none


def pool_dispersion(scans) -> list[WindowScan]:
    """The scans with their windows scored against the dispersion of every scan's reference blocks.

    The excess over frame-independent noise (detector biases and calibration errors that vary with the
    pose) is a property of the rig and detector more than of one camera, so the cameras' reference pairs
    are pooled: a window starting at frame s is divided by the mean ``q`` of every camera's pairs that end
    before s (at least 1), and its F test has their degrees of freedom. A camera whose own pairs are
    significantly more dispersed than the others' (an F test at 1%) is scored against its own, with its
    own degrees of freedom. (Scoring every camera against the larger of its own and the pool costs power:
    benchmarks/drift.py, synthetic 20 mm flagged in 20 / 16 frames pooled, missed / 24 with the larger.)
    A window is calibrated once its camera has `MIN_REFERENCE_PAIRS` pairs of its own before it. The same
    pairs give the window's ``wander``: the RMS displacement (px) of their changes of correction, what the
    clip's unmoved cameras drift by from block to block (the threshold is learned from it,
    `cellkit.core.people.drift_verdict.threshold_px`).
    """
    out = []
    for c, scan in enumerate(scans):
        ends = np.flatnonzero(scan.starts >= 0)
        s = scan.starts[ends]
        own_n = np.searchsorted(scan.pair_ends, s, side="left")
        own_q = np.r_[0.0, np.cumsum(scan.q)][own_n]
        own_w = np.r_[0.0, np.cumsum(scan.pair_shift ** 2)][own_n]
        other_n, other_q, other_w = np.zeros(len(s), int), np.zeros(len(s)), np.zeros(len(s))
        for d, other in enumerate(scans):
            if d != c:
                n = np.searchsorted(other.pair_ends, s, side="left")
                other_n += n
                other_q += np.r_[0.0, np.cumsum(other.q)][n]
                other_w += np.r_[0.0, np.cumsum(other.pair_shift ** 2)][n]
        dof = scan.dof
        own = own_q / np.maximum(own_n, 1)
        pooled = (own_q + other_q) / np.maximum(own_n + other_n, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            apart = (other_n > 0) & (own / np.maximum(other_q / np.maximum(other_n, 1), 1e-12)
                                     > f_dist.isf(0.01, dof * np.maximum(own_n, 1), dof * np.maximum(other_n, 1)))
        disp = np.where(apart, own, pooled)
        dfs = dof * np.where(apart, own_n, own_n + other_n)
        cal = own_n >= MIN_REFERENCE_PAIRS
        disp = np.where(cal, np.maximum(disp, 1.0), 1.0)
        F = len(scan.starts)
        dispersion, calibrated, critical, statistic = np.ones(F), np.zeros(F, bool), np.full(F, np.nan), scan.raw.copy()
        dispersion[ends], calibrated[ends] = disp, cal
        wander = np.full(F, np.nan)
        with np.errstate(divide="ignore", invalid="ignore"):
            wander[ends] = np.sqrt(np.where(apart, own_w / own_n, (own_w + other_w) / (own_n + other_n)))
        critical[ends] = np.where(cal, dof * f_dist.isf(WINDOW_ALPHA, dof, np.maximum(dfs, 1)), np.nan)
        statistic[ends] = scan.raw[ends] / disp
        out.append(scan._replace(statistic=statistic, dispersion=dispersion, calibrated=calibrated, critical=critical,
                                 wander=wander))
    return out


def window_scan(camera, field: ResidualField, window: int, min_frames: int, reference: str,
                dof: int = DETECTION_DOF, ridge: float = TRANSLATION_RIDGE):
    """Window corrections ending at every frame, scored against the camera's own reference: a `WindowScan`.

    ``dof`` 6 fits rotation and translation (the translation held by a ridge of ``ridge`` times a pure
    translation's own weight, f^2 per unit of translation over the joints' median depth), 3 a rotation only.
    Linearised at the calibration (the moves looked for are small): every frame adds its normal
    equations, the window's correction is their sum's solution, and its covariance comes from the
    spread of the frames' scores. Robust weights come from each frame's residuals about their median
    shift (a move shifts a frame's joints together, an outlier alone). With ``reference="start"`` a
    window is compared with the correction of the clip's first ``window`` usable frames (the baseline:
    how far the calibration and the detector disagree anyway), and only windows after it are scored.

    The frames' sandwich covariance treats frames as independent; on real detections the correction also
    wanders with the pose (detector biases and calibration errors that vary slowly over the clip: on
    Pose2Sim's unmoved trial the statistic reaches 44-191). That excess is measured on the clip's start:
    blocks of ``window`` usable frames before the window, each block's correction against the one before
    it, ``q = d^T (S_k + S_k-1)^-1 d / dof`` (1 under independent frames, a quasi-likelihood dispersion).
    With `MIN_REFERENCE_PAIRS` pairs or more the window is ``calibrated``: its statistic is divided by the
    dispersion (at least 1) and, the dispersion being estimated from ``dof`` x pairs degrees of freedom,
    compared with ``dof`` times the F quantile at `WINDOW_ALPHA` (an F test, as a t test stands in for a z
    test: a short reference asks for more evidence). A move hidden in the reference inflates the
    dispersion, which makes the check more cautious, never less.
    """
    F = len(field.usable)
    ok = field.weights > 0
    P = np.where(ok[..., None], field.points, 1.0)
    r = np.where(ok[..., None], field.observed - project_pinhole(P, camera.K), 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        shift = np.nanmedian(np.where(ok[..., None], r, np.nan), axis=1)
    about = np.where(ok[..., None], r - np.nan_to_num(shift)[:, None], np.nan)
    sigma = max(robust_sigma(about[ok]), 1.0) if ok.any() else 1.0
    w = np.where(ok, field.weights / (1.0 + np.nansum(about * about, -1) / (CAUCHY_SIGMAS * sigma) ** 2), 0.0)
    A = np.where(ok[..., None, None], correction_jacobian(P, camera.K), 0.0)[..., :dof]
    if dof > 3 and ok.any():
        # translation in units of the joints' typical depth, so that both halves weigh alike (conditioning
        # only: the statistic and the shift do not depend on the parametrisation)
        A[..., 3:] *= float(np.median(P[..., 2][ok]))
    H_f, g_f = frame_normal_equations(A, r, w)
    cH, cg, cW = (np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a, 0)]) for a in (H_f, g_f, w.sum(1)))
    cU = np.concatenate([[0], np.cumsum(field.usable)])
    # window sums of g g^T, g (x) H and H (x) H give every window's score spread without a loop
    cGG, cGH, cHH = (np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a, 0)]) for a in (
        np.einsum("fi,fj->fij", g_f, g_f), np.einsum("fi,fjk->fijk", g_f, H_f), np.einsum("fik,fjl->fijkl", H_f, H_f)))
    eye = 1e-9 * np.eye(dof)

    def solve(start, end):
        """Corrections and sandwich covariances of windows [start, end] (arrays of equal length)."""
        n = (cU[end + 1] - cU[start]).astype(float)
        H = cH[end + 1] - cH[start] + eye
        if dof > 3:
            H[:, 3:, 3:] += np.eye(3) * (ridge * camera.K[0, 0] ** 2 * (cW[end + 1] - cW[start]))[:, None, None]
        delta = np.linalg.solve(H, (cg[end + 1] - cg[start])[..., None])[..., 0]
        T = np.einsum("nijk,nk->nij", cGH[end + 1] - cGH[start], delta)
        meat = (cGG[end + 1] - cGG[start]) - T - T.transpose(0, 2, 1) + np.einsum(
            "nijkl,nk,nl->nij", cHH[end + 1] - cHH[start], delta, delta)
        H_inv = np.linalg.inv(H)
        cov = H_inv @ (meat * (n / np.maximum(n - 1, 1))[:, None, None]) @ H_inv
        return delta, cov, H, cW[end + 1] - cW[start]

    out_shift, out_stat = np.full(F, np.nan), np.full(F, np.nan)
    out_start = -np.ones(F, int)
    base_end, base, base_cov = -1, np.zeros(dof), np.zeros((dof, dof))
    if reference == "start" and cU[-1] < window:
        return _scan(out_shift, out_stat, -1, sigma, out_start, np.zeros(0, int), np.zeros(0), dof)
    # reference blocks: consecutive runs of `window` usable frames from the clip's start
    block_ends = np.searchsorted(cU, window * np.arange(1, int(cU[-1] // window) + 1)) - 1
    block_starts = np.r_[0, block_ends[:-1] + 1]
    if reference == "start":
        base_end = int(block_ends[0])
    q, pair_shift = np.zeros(0), np.zeros(0)
    if len(block_ends):
        d_blocks, S_blocks, H_blocks, W_blocks = solve(block_starts, block_ends)
        if reference == "start":
            base, base_cov = d_blocks[0], S_blocks[0]
        diff = np.diff(d_blocks, axis=0)
        S_pair = S_blocks[1:] + S_blocks[:-1] + eye
        q = np.einsum("ni,ni->n", diff, np.linalg.solve(S_pair, diff[..., None])[..., 0]) / dof
        pair_shift = np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", diff, H_blocks[1:], diff), 0.0)
                             / np.maximum(W_blocks[1:], 1e-12))
    ends = np.arange(base_end + 1, F)
    starts = np.maximum(base_end + 1, ends + 1 - window)
    keep = field.usable[ends] & (cU[ends + 1] - cU[starts] >= min_frames)
    ends, starts = ends[keep], starts[keep]
    if len(ends):
        delta, cov, H, weight = solve(starts, ends)
        change = delta - base
        total = cov + base_cov
        good = np.linalg.cond(total) < 1e12
        ends, change, total, H, weight = ends[good], change[good], total[good], H[good], weight[good]
        out_start[ends] = starts[good]
        out_stat[ends] = np.einsum("ni,ni->n", change, np.linalg.solve(total, change[..., None])[..., 0])
        out_shift[ends] = np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", change, H, change), 0.0)
                                  / np.maximum(weight, 1e-12))
    return pool_dispersion([_scan(out_shift, out_stat, base_end, sigma, out_start, block_ends[1:], q, dof,
                                  pair_shift)])[0]


def _scan(shift, raw, base_end, sigma, starts, pair_ends, q, dof, pair_shift=np.zeros(0)) -> WindowScan:
    F = len(shift)
    return WindowScan(shift, raw.copy(), base_end, sigma, np.ones(F), np.zeros(F, bool), np.full(F, np.nan), raw,
                      starts, pair_ends, q, dof, pair_shift, np.full(F, np.nan))
