"""Which side is which: a 2-D pose model's left/right swaps undone by the views' agreement.

A model confuses a body's left and right for frames on end while it turns (seen from behind or in profile),
often for the legs alone. `swap_labelling` chooses, per frame and mirrored pair of joints
(`cellkit.core.people.keypoints.left_right_pairs`), which views have the pair's sides exchanged: the
labelling whose detections lie nearest the joints the other views triangulate (Pose2Sim's and anipose's
rule, here a joint choice over the views, so that two views swapped at once do not mislead a test of each
against the others). `cellkit.core.people.keypoint_cleaning` uses it before its gates.
"""

from __future__ import annotations

import itertools

import numpy as np

from cellkit.core.people.keypoints import normalise_missing
from cellkit.core.people.pose_correction import robust_sigma
from cellkit.core.triangulate import undistort_pixels

#: A labelling of swapped views replaces the views as given when it lowers the pair's summed reprojection
#: error by this many robust sigmas (noise alone never swaps).
SWAP_MARGIN_SIGMAS = 2.0
#: ... and by this share of the pair's separation per exchanged detection (a true swap gains about all of it;
#: a camera that moved, shifting a lone detection by under half of it, cannot make it change sides).
SWAP_GAIN_SHARE = 0.5
#: Most views exchanged at once in one frame's pair (a labelling and its complement are the same geometry).
MAX_FLIPS = 3
#: Only pairs whose worst view reprojects over this many robust sigmas are searched for a better labelling.
SWAP_SEARCH_SIGMAS = 2.0
#: Frames of the running median of each view's common shift (`view_shifts`).
SHIFT_FRAMES = 15


def undistorted_keypoints(cameras, kp: np.ndarray) -> np.ndarray:
    """(C, F, J, 2) undistorted px of the keypoints (NaN where missing)."""
    C, F, J = kp.shape[:3]
    return np.stack([undistort_pixels(kp[c, ..., :2].reshape(-1, 2), cam.K, cam.dist, cam.model).reshape(F, J, 2)
                     for c, cam in enumerate(cameras)])


def leave_one_out_residuals(P: np.ndarray, points: np.ndarray, weights: np.ndarray,
                            projections: bool = False) -> np.ndarray:
    """Each view's residual against the point the other views triangulate: (V, N, 2) px (detection minus
    projection; NaN where the view has no detection or fewer than two others see the point, inf behind it).

    Weighted linear least squares over the DLT's rows with the point's fourth coordinate held at 1 (a 3 x 3
    solve per point and view, the views' normal equations summed once and each view's taken out: ten times
    a batched SVD's speed).

    Parameters
    ----------
    P : ndarray (V, 3, 4)
    points : ndarray (V, N, 2)
        Undistorted px, NaN = unseen.
    weights : ndarray (V, N)
        Confidence; 0 = not used (nor given a residual).
    projections : bool
        Give instead the others' point projected into each view (V, N, 2) px, seen there or not (NaN where
        fewer than two others see it, or behind the view).
    """
    ok = np.isfinite(points).all(-1) & (weights > 0)
    w = np.where(ok, weights, 0.0)
    uv = np.where(ok[..., None], points, 0.0)
    rows = (uv[..., :, None] * P[:, None, 2:3, :] - P[:, None, 0:2, :]) * w[..., None, None]    # (V, N, 2, 4)
    M_v = np.einsum("vnki,vnkj->vnij", rows[..., :3], rows[..., :3])
    r_v = -np.einsum("vnki,vnk->vni", rows[..., :3], rows[..., 3])
    M, r = M_v.sum(0) - M_v, r_v.sum(0) - r_v
    others = ok.sum(0) - ok >= 2
    M[~others] = np.eye(3)
    X = np.linalg.solve(M, r[..., None])[..., 0]                                               # (V, N, 3)
    x = np.einsum("vij,vnj->vni", P, np.concatenate([X, np.ones(X.shape[:-1] + (1,))], axis=-1))
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.where((x[..., 2] > 0)[..., None], x[..., :2] / x[..., 2:3], np.inf)
    if projections:
        return np.where(others[..., None] & np.isfinite(uv), uv, np.nan)
    return np.where((ok & others)[..., None], points - uv, np.nan)


def frame_shift(residuals: np.ndarray, pairs=(), missing: float = 0.0) -> np.ndarray:
    """The frame's common shift (F, 2) px: the median, over each frame's joints, of residuals (F, J, 2) (NaN =
    none), where a mirrored pair of ``pairs`` counts once, by its midpoint (a left/right swap does not move
    it); ``missing`` where fewer than two such residuals are finite."""
    J = residuals.shape[1]
    pairs = np.asarray(pairs, int).reshape(-1, 2)
    single = np.setdiff1d(np.arange(J), pairs.ravel())
    items = np.concatenate([residuals[:, single], 0.5 * (residuals[:, pairs[:, 0]] + residuals[:, pairs[:, 1]])], 1)
    items = np.where(np.isfinite(items).all(-1, keepdims=True), items, np.nan)     # behind a camera: none
    n = np.isfinite(items).all(-1).sum(1)
    med = np.nanmedian(np.where(n[:, None, None] > 0, items, 0.0), axis=1)
    return np.where((n >= 2)[:, None], np.nan_to_num(med), missing)


def _labelling_errors(P, A, B, wA, wB, flip, unplaced):
    """Per view, the error (V, N) px of its detection A and of its detection B against the joint the other
    views triangulate when the views ``flip`` (V,) bool exchange them: 0 where unobserved, ``unplaced`` (V,)
    (a neutral, typical error) where fewer than two others see the joint, 1e6 px behind a camera."""
    f = flip[:, None]
    wa, wb = np.where(f, wB, wA), np.where(f, wA, wB)
    to_a = leave_one_out_residuals(P, np.where(f[..., None], B, A), wa)
    to_b = leave_one_out_residuals(P, np.where(f[..., None], A, B), wb)

    def size(r, w):
        e = np.linalg.norm(r, axis=-1)
        return np.where(w > 0, np.where(np.isnan(e), unplaced[:, None], np.minimum(e, 1e6)), 0.0)

    ea, eb = size(to_a, wa), size(to_b, wb)
    return np.where(f, eb, ea), np.where(f, ea, eb)


def view_shifts(P: np.ndarray, und: np.ndarray, weights: np.ndarray, pairs=()) -> np.ndarray:
    """Each view's common shift (C, F, 2) px against the joints the other views triangulate: per frame the
    `frame_shift` of its residuals (a mirrored pair by its midpoint: a swap does not move it), then a
    running median over `SHIFT_FRAMES` frames (it follows a camera's move, a step, not a burst).

    Parameters
    ----------
    P : ndarray (C, 3, 4)
    und : ndarray (C, F, J, 2)
        Undistorted detections, NaN = missing.
    weights : ndarray (C, F, J)
    pairs : sequence of (int, int)
    """
    C, F, J = und.shape[:3]
    res = leave_one_out_residuals(P, und.reshape(C, -1, 2), weights.reshape(C, -1)).reshape(C, F, J, 2)
    out = np.zeros((C, F, 2))
    half = SHIFT_FRAMES // 2
    for c in range(C):
        per_frame = frame_shift(res[c], pairs, missing=np.nan)
        padded = np.concatenate([np.full((half, 2), np.nan), per_frame, np.full((half, 2), np.nan)])
        stack = np.stack([padded[k: k + F] for k in range(2 * half + 1)])
        some = np.isfinite(stack).any(0)
        out[c] = np.where(some, np.nanmedian(np.where(some[None], stack, 0.0), axis=0), 0.0)
    return out


def swap_labelling(cameras, keypoints: np.ndarray, pairs, max_flips: int = MAX_FLIPS,
                   margin_sigmas: float = SWAP_MARGIN_SIGMAS) -> tuple[np.ndarray, np.ndarray]:
    """Which views have a mirrored pair's sides exchanged, per frame: the labelling that reprojects lowest.

    For every frame and pair, each labelling of the views (which of them exchange the pair's sides, at most
    ``max_flips`` and at most half of them: a labelling and its complement are the same geometry, the fewer
    exchanges the one meant) sums the distances of the views' detections from the joints the other views
    triangulate (leave-one-out: with its own view in, a fit of fewer views looks better). The lowest
    replaces the views as given where it is lower by ``margin_sigmas`` robust sigmas (the median camera's)
    and by `SWAP_GAIN_SHARE` of the pair's separation per exchanged detection, both with the views as they
    are and with each view's common shift removed (`view_shifts`: a camera that moved shifts all its
    joints, and its pull on the others' triangulation would otherwise make exchanges look better in it and
    its neighbours), and in two consecutive frames at least (a model swaps in bursts). Only pairs whose
    worst view is over `SWAP_SEARCH_SIGMAS` are searched. The errors are distances, neither squared nor
    truncated: a camera that moved shifts both of a pair's detections alike, and by the triangle
    inequality (|s + d| + |s - d| >= 2 |s|) no exchange lowers that, so a move's evidence stays.

    Parameters
    ----------
    cameras : sequence of CameraModel (C >= 3)
    keypoints : ndarray (C, F, J, 3)
        Distorted px, confidence (the triangulation's weight); (NaN, NaN, 0) = missing.
    pairs : sequence of (int, int)
    max_flips : int
    margin_sigmas : float

    Returns
    -------
    swapped : ndarray (C, F, P) bool
    noise_px : ndarray (C,)
        Each camera's robust noise per coordinate about the all-view triangulation, px.
    """
    kp = normalise_missing(keypoints)
    C, F = kp.shape[:2]
    a, b = np.asarray(pairs, int).reshape(-1, 2).T
    P = np.stack([cam.projection_matrix for cam in cameras])
    und = undistorted_keypoints(cameras, kp)
    shift = np.repeat(view_shifts(P, und, kp[..., 2], pairs), len(a), axis=1)           # (C, F * P, 2)
    A, B = und[:, :, a].reshape(C, -1, 2), und[:, :, b].reshape(C, -1, 2)
    wA, wB = kp[:, :, a, 2].reshape(C, -1), kp[:, :, b, 2].reshape(C, -1)
    eA, eB = _labelling_errors(P, A, B, wA, wB, np.zeros(C, bool), np.full(C, np.nan))
    seen, both = np.concatenate([wA > 0, wB > 0], axis=1), np.concatenate([eA, eB], axis=1)
    placed = seen & np.isfinite(both)
    noise = np.array([robust_sigma(np.stack([both[c][placed[c]], np.zeros(int(placed[c].sum()))], -1))
                      for c in range(C)])
    sigma = np.where(np.isfinite(noise) & (noise > 0), noise, 1.0)
    # a detection the others cannot place costs its view's typical error whichever side it is given
    unplaced = np.array([np.median(both[c][placed[c]]) if placed[c].any() else 1.0 for c in range(C)])
    worst = np.maximum(np.where(wA > 0, np.nan_to_num(eA), 0.0), np.where(wB > 0, np.nan_to_num(eB), 0.0))
    todo = np.flatnonzero((worst / sigma[:, None]).max(0) > SWAP_SEARCH_SIGMAS)
    # the views as they are, and each with its common shift removed: an exchange must win in both
    sets = [(A[:, todo], B[:, todo]), (A[:, todo] - shift[:, todo], B[:, todo] - shift[:, todo])]
    wA, wB = wA[:, todo], wB[:, todo]
    cost = lambda e: (np.where(wA > 0, e[0], 0.0) + np.where(wB > 0, e[1], 0.0)).sum(0)  # noqa: E731
    base = [cost(_labelling_errors(P, *ab, wA, wB, np.zeros(C, bool), unplaced)) for ab in sets]
    margin = margin_sigmas * float(np.median(sigma))
    # each exchanged detection must come nearer the other joint by half the joints' separation in its view
    on_a, on_b = (leave_one_out_residuals(P, ab, w, projections=True) for ab, w in zip(sets[0], (wA, wB)))
    apart = np.linalg.norm(on_a - on_b, axis=-1)
    apart = np.nan_to_num(apart) * ((wA > 0).astype(float) + (wB > 0))
    best, chosen = base[0] + base[1], np.zeros((len(todo), C), bool)
    for k in range(1, min(max_flips, C // 2) + 1):
        for views in itertools.combinations(range(C), k):
            if 2 * k == C and 0 not in views:      # the complement of one already tried
                continue
            flip = np.isin(np.arange(C), views)
            total = [cost(_labelling_errors(P, *ab, wA, wB, flip, unplaced)) for ab in sets]
            need = np.maximum(margin, SWAP_GAIN_SHARE * apart[flip].sum(0))
            better = (base[0] - total[0] >= need) & (base[1] - total[1] >= need) & (total[0] + total[1] < best - 1e-9)
            best = np.where(better, total[0] + total[1], best)
            chosen[better] = flip
    swapped = np.zeros((F * len(a), C), bool)
    swapped[todo] = chosen
    swapped = swapped.T.reshape(C, F, len(a))
    # a model swaps in bursts; an exchange in one frame alone is noise more often than a swap (and a one-frame
    # swap of a pair far apart is a jump of both joints, `temporal_outliers`)
    before, after = np.zeros_like(swapped), np.zeros_like(swapped)
    before[:, 1:], after[:, :-1] = swapped[:, :-1], swapped[:, 1:]
    return swapped & (before | after), noise
