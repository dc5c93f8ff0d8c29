"""Pose fits with the intrinsics fixed: the relative pose of two cameras from the board sets both saw
(one edge of the pair graph), and the board pose of each set seen by several posed cameras.

Every shared set gives a relative pose from the two per-camera board poses (PnP with the intrinsics
fixed); a trimmed chordal rotation mean and the median translation start a joint fit of the relative
pose and one board pose per set to the reprojection in both cameras, intrinsics fixed: Levenberg-
Marquardt with analytic derivatives (`cellkit.core.calib.adjustment.jacobian`), the per-set blocks eliminated by a
Schur complement, soft-L1 loss with a 1 px scale (IRLS).  Sets whose stereo RMS is an outlier
(`cellkit.core.calib.intrinsics.robust_threshold`, e.g. a board that moved between the two exposures) are
dropped and the fit repeated.

This is the problem ``cv2.stereoCalibrate(..., CALIB_FIX_INTRINSIC)`` solves.  On clean data both
reach the same pose; with an outlier set OpenCV's plain least squares is pulled off while this fit
stays put (tests/core/test_pairs.py), so this one is used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import PairResult
from cellkit.core.errors import CalibrationError
from cellkit.core.geometry import matrix_to_rotvec, rotvec_to_matrix
from cellkit.core.calib.intrinsics import IntrinsicsResult, estimate_board_poses, robust_threshold
from cellkit.core.calib.adjustment.jacobian import intrinsics_vector, project_observations

F_SCALE_PX = 1.0
#: Iteration cap of `refine_stereo` as `estimate_pair` runs it.
MAX_ITERATIONS = 100


@dataclass(frozen=True)
class PairPose:
    """Stereo result of one edge: x_b = R x_a + t.

    Parameters
    ----------
    pair : PairResult
        Names, shared sets, stereo RMS (px, kept sets, both cameras) and whether the edge is enabled.
    R : ndarray, shape (3, 3)
    t : ndarray, shape (3,), mm
    n_used : int
        Shared sets kept after dropping outlier sets.
    converged : bool
        The last stereo fit converged (`refine_stereo`); False: R, t are where it gave up.
    message : str
        What the last fit ended on.
    """

    pair: PairResult
    R: np.ndarray
    t: np.ndarray
    n_used: int
    converged: bool = True
    message: str = ""


def estimate_pair(
    corners_a: np.ndarray,
    corners_b: np.ndarray,
    board: Board,
    intrinsics_a: IntrinsicsResult,
    intrinsics_b: IntrinsicsResult,
    names: tuple[str, str] = ("a", "b"),
    *,
    poses_a: tuple[np.ndarray, np.ndarray] | None = None,
    poses_b: tuple[np.ndarray, np.ndarray] | None = None,
    enabled: bool = True,
) -> PairPose:
    """Relative pose x_b = R x_a + t of two cameras (see the module notes).

    Parameters
    ----------
    corners_a, corners_b : ndarray, shape (S, P, 2), px; NaN = unseen
    board : Board
    intrinsics_a, intrinsics_b : IntrinsicsResult
        Held fixed (only K and dist are used).
    names : (str, str)
    poses_a, poses_b : (R (S, 3, 3), t (S, 3)), optional
        Board-to-camera poses per set when already known (else PnP here).
    enabled : bool
        Copied into the `PairResult`.

    Returns
    -------
    PairPose

    Raises
    ------
    CalibrationError
        Fewer than 2 shared sets with a pose in both cameras.
    """
    Ka, da, Kb, db = intrinsics_a.K, intrinsics_a.dist, intrinsics_b.K, intrinsics_b.dist
    Ra, ta = poses_a if poses_a is not None else estimate_board_poses(corners_a, board, Ka, da)[:2]
    Rb, tb = poses_b if poses_b is not None else estimate_board_poses(corners_b, board, Kb, db)[:2]
    # shared sets: both cameras hold a view, whole or partial (the fit below uses the corners each saw)
    both = _has_view(corners_a) & _has_view(corners_b)
    n_shared = int(both.sum())
    idx = np.flatnonzero(both & np.isfinite(Ra).all(axis=(1, 2)) & np.isfinite(Rb).all(axis=(1, 2)))
    if idx.size < 2:
        raise CalibrationError(f"cameras {names[0]} and {names[1]} share only {idx.size} usable sets (need 2)")
    R_rel = Rb[idx] @ np.transpose(Ra[idx], (0, 2, 1))
    t_rel = tb[idx] - np.einsum("sij,sj->si", R_rel, ta[idx])
    R, t = _robust_mean_pose(R_rel, t_rel)
    intr = intrinsics_vector(np.stack([Ka, Kb]), np.stack([da, db]))
    obj = board.object_points()
    pa, pb = corners_a[idx], corners_b[idx]
    board_rv, board_t = matrix_to_rotvec(Ra[idx]), ta[idx].copy()
    keep = np.ones(idx.size, dtype=bool)
    for round_ in range(3):
        rv, t, board_rv[keep], board_t[keep], converged, message = refine_stereo(
            obj, pa[keep], pb[keep], intr, matrix_to_rotvec(R), t, board_rv[keep], board_t[keep],
            max_iter=MAX_ITERATIONS)
        R = rotvec_to_matrix(rv)
        set_rms = _set_rms(obj, pa, pb, intr, rv, t, board_rv, board_t)
        over = keep & (set_rms > robust_threshold(set_rms[keep], 3.0))
        if not over.any() or keep.sum() - over.sum() < 2 or round_ == 2:
            break
        keep &= ~over
    rms = float(np.sqrt(np.mean(set_rms[keep] ** 2)))
    return PairPose(PairResult(names[0], names[1], n_shared, rms, enabled=enabled), R, t, int(keep.sum()),
                    converged, message)


def refine_stereo(obj, pa, pb, intr, rv, t, board_rv, board_t, max_iter: int = 100):
    """Levenberg-Marquardt over the relative pose and the per-set board poses (soft-L1, IRLS).

    Parameters
    ----------
    obj : ndarray, shape (P, 3), mm
    pa, pb : ndarray, shape (S, P, 2), px
    intr : ndarray, shape (2, 9)
        Intrinsics of a and b (`cellkit.core.calib.adjustment.jacobian.intrinsics_vector`).
    rv, t : ndarray, shape (3,)
        Relative pose a -> b (rotation vector, radians; mm).
    board_rv, board_t : ndarray, shape (S, 3)
        Board -> camera-a poses.

    Returns
    -------
    rv, t, board_rv, board_t
        The refined values, same shapes.
    converged : bool
        False when ``max_iter`` is reached, or when the damping blows up (no step lowers the cost)
        while the undamped step still promises more than 1e-9 of the cost: the values are then where
        the fit gave up, not a minimum.
    message : str
    """
    n_sets = len(pa)
    obs = np.concatenate([pa.reshape(-1, 2), pb.reshape(-1, 2)])
    params = (np.asarray(rv, dtype=np.float64), np.asarray(t, dtype=np.float64), board_rv.copy(), board_t.copy())
    cost, lam = _cost(obj, obs, intr, params, n_sets)[0], 1e-3
    for _ in range(max_iter):
        _, res, w, J_rel, J_set = _cost(obj, obs, intr, params, n_sets, jacobian=True)
        # Normal equations of the IRLS step; rows are (camera, set, point, coordinate).
        wr = (w[:, None] * res).reshape(2, n_sets, -1, 2)
        wJ_rel = (w[:, None, None] * J_rel).reshape(2, n_sets, -1, 2, 6)
        J_rel = J_rel.reshape(2, n_sets, -1, 2, 6)
        J_set = J_set.reshape(2, n_sets, -1, 2, 6)
        wJ_set = w.reshape(2, n_sets, -1)[..., None, None] * J_set
        A = np.einsum("cspki,cspkj->ij", wJ_rel, J_rel)
        B = np.einsum("cspki,cspkj->sij", wJ_rel, J_set)
        C = np.einsum("cspki,cspkj->sij", wJ_set, J_set)
        g_rel = np.einsum("cspki,cspk->i", J_rel, wr)
        g_set = np.einsum("cspki,cspk->si", J_set, wr)
        while True:
            A_d = A + lam * np.diag(np.diag(A))
            C_d = C + lam * np.einsum("sii->si", C)[:, :, None] * np.eye(6)
            C_inv = np.linalg.inv(C_d)
            BC = B @ C_inv
            schur = A_d - np.einsum("sij,skj->ik", BC, B)
            d_rel = np.linalg.solve(schur, -(g_rel - np.einsum("sij,sj->i", BC, g_set)))
            d_set = -np.einsum("sij,sj->si", C_inv, g_set + np.einsum("sji,j->si", B, d_rel))
            trial = (params[0] + d_rel[:3], params[1] + d_rel[3:], params[2] + d_set[:, :3], params[3] + d_set[:, 3:])
            new_cost = _cost(obj, obs, intr, trial, n_sets)[0]
            if new_cost <= cost:
                break
            lam *= 4.0
            if lam > 1e8:
                gain = _predicted_gain(A, B, C, g_rel, g_set)
                if gain <= 1e-9 * cost or gain <= 1e-20 * len(obs):
                    return (*params, True, "converged: no step decreases the cost any more")
                return (*params, False, f"damping blew up: no step decreases the cost {cost:.6g} although the "
                                        f"model promises {gain:.3g} less")
        converged = cost - new_cost <= 1e-12 * cost or np.abs(d_rel).max() < 1e-10
        params, cost, lam = trial, new_cost, max(lam / 3.0, 1e-9)
        if converged:
            return (*params, True, "converged")
    return (*params, False, f"maximum number of iterations ({max_iter}) reached without converging")


def _predicted_gain(A, B, C, g_rel, g_set) -> float:
    """Cost decrease g^T H^-1 g the undamped Gauss-Newton step promises for the cost of `_cost` (twice the
    usual half sum of squares), H = J^T W J in blocks A, B, C and g = J^T W r."""
    n = len(C)
    H = np.zeros((6 + 6 * n, 6 + 6 * n))
    H[:6, :6] = A
    H[:6, 6:] = B.transpose(1, 0, 2).reshape(6, -1)
    H[6:, :6] = H[:6, 6:].T
    for s in range(n):
        H[6 + 6 * s : 12 + 6 * s, 6 + 6 * s : 12 + 6 * s] = C[s]
    g = np.concatenate([g_rel, g_set.ravel()])
    return float(g @ np.linalg.lstsq(H, g, rcond=None)[0])


def fit_board_poses(
    corners: np.ndarray,
    board: Board,
    K: np.ndarray,
    dist: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    board_R: np.ndarray,
    board_t: np.ndarray,
    max_iter: int = 30,
) -> tuple[np.ndarray, np.ndarray]:
    """Board-to-world pose of every set fitted to all cameras that saw it (cameras fixed; soft-L1, LM per set).

    Parameters
    ----------
    corners : ndarray, shape (C, S, P, 2), px; NaN = unseen
    board : Board
    K : ndarray, shape (C, 3, 3)
    dist : ndarray, shape (C, 5)
    R, t : ndarray, shapes (C, 3, 3) and (C, 3)
        World-to-camera poses.
    board_R, board_t : ndarray, shapes (S, 3, 3) and (S, 3)
        Starting board-to-world poses (NaN for sets nobody saw: left NaN).

    Returns
    -------
    board_R : ndarray, shape (S, 3, 3)
    board_t : ndarray, shape (S, 3), mm
    """
    # every corner seen in a view with enough corners, of a set with a start pose (partial views too)
    seen = (np.isfinite(corners).all(axis=-1) & (np.isfinite(corners).all(axis=-1).sum(axis=-1) >= 4)[..., None]
            & np.isfinite(board_t).all(axis=-1)[None, :, None])
    set_i, cam_i, pt_i = np.nonzero(np.transpose(seen, (1, 0, 2)))  # set-major: each set's rows are contiguous
    points = board.object_points()[pt_i]
    obs = corners[cam_i, set_i, pt_i]
    intr = intrinsics_vector(K, dist)
    cam_rv = matrix_to_rotvec(R)
    sets = np.flatnonzero(seen.any(axis=(0, 2)))
    rv = np.zeros((len(board_t), 3))
    tv = np.zeros((len(board_t), 3))
    rv[sets], tv[sets] = matrix_to_rotvec(board_R[sets]), board_t[sets]
    n_sets = len(board_t)

    def evaluate(rv, tv, jacobian=False):
        out = project_observations(points, intr, cam_rv, t, rv, tv, (cam_i, cam_i, set_i), jacobian)
        res = (out[0] if jacobian else out) - obs
        z = np.sum(res**2, axis=1) / F_SCALE_PX**2
        cost = np.bincount(set_i, 2.0 * (np.sqrt(1.0 + z) - 1.0), minlength=n_sets)
        return (cost, res, 1.0 / np.sqrt(1.0 + z), out[3]) if jacobian else cost

    starts = np.searchsorted(set_i, sets)
    lam = np.full(n_sets, 1e-3)
    for _ in range(max_iter):
        cost, res, w, J = evaluate(rv, tv, jacobian=True)
        H = np.tile(np.eye(6), (n_sets, 1, 1))
        g = np.zeros((n_sets, 6))
        H[sets] = np.add.reduceat(np.einsum("n,nki,nkj->nij", w, J, J), starts, axis=0)
        g[sets] = np.add.reduceat(np.einsum("n,nki,nk->ni", w, J, res), starts, axis=0)
        H_d = H + lam[:, None, None] * np.einsum("sii->si", H)[:, :, None] * np.eye(6)
        step = -np.linalg.solve(H_d, g[..., None])[..., 0]
        new_cost = evaluate(rv + step[:, :3], tv + step[:, 3:])
        better = new_cost < cost
        rv[better] += step[better, :3]
        tv[better] += step[better, 3:]
        lam = np.where(better, np.maximum(lam / 3.0, 1e-9), lam * 4.0)
        # a start for the bundle adjustment: 1e-9 of the cost is far below what it will move
        if np.all(~better | (cost - new_cost <= 1e-9 * cost)):
            break
    out_R = np.full((n_sets, 3, 3), np.nan)
    out_t = np.full((n_sets, 3), np.nan)
    out_R[sets], out_t[sets] = rotvec_to_matrix(rv[sets]), tv[sets]
    return out_R, out_t


def _has_view(corners: np.ndarray) -> np.ndarray:
    """(S,) bool: at least 4 finite corners in each (S, P, 2) view."""
    return np.isfinite(corners).all(axis=-1).sum(axis=-1) >= 4


def _cost(obj, obs, intr, params, n_sets, jacobian=False):
    rv, t, board_rv, board_t = params
    n_pts = len(obj)
    cam = np.repeat([0, 1], n_sets * n_pts)
    board_i = np.tile(np.repeat(np.arange(n_sets), n_pts), 2)
    points = np.tile(obj, (2 * n_sets, 1))
    cam_rv = np.stack([np.zeros(3), rv])
    cam_t = np.stack([np.zeros(3), t])
    out = project_observations(points, intr, cam_rv, cam_t, board_rv, board_t, (cam, cam, board_i), jacobian)
    uv = out[0] if jacobian else out
    seen = np.isfinite(obs).all(axis=1)  # corners a partial view did not see weigh nothing
    res = np.where(seen[:, None], uv - np.nan_to_num(obs), 0.0)
    z = np.sum(res**2, axis=1) / F_SCALE_PX**2
    cost = float(np.sum(2.0 * (np.sqrt(1.0 + z) - 1.0)))
    if not jacobian:
        return cost, np.where(seen[:, None], res, np.nan)
    d_cam = out[2] * (cam == 1)[:, None, None]  # camera a is the frame origin: no pose of its own
    return cost, res, seen / np.sqrt(1.0 + z), d_cam, out[3]


def _set_rms(obj, pa, pb, intr, rv, t, board_rv, board_t):
    obs = np.concatenate([pa.reshape(-1, 2), pb.reshape(-1, 2)])
    res = _cost(obj, obs, intr, (rv, t, board_rv, board_t), len(pa))[1]
    return np.sqrt(np.nanmean(np.sum(res**2, axis=1).reshape(2, len(pa), -1).transpose(1, 0, 2).reshape(len(pa), -1),
                              axis=1))


def _robust_mean_pose(R_rel, t_rel):
    """Trimmed chordal rotation mean and median translation of per-set relative poses."""
    rot = Rotation.from_matrix(R_rel)
    keep = np.ones(len(R_rel), dtype=bool)
    for _ in range(3):
        angle = (rot[keep].mean().inv() * rot).magnitude()
        keep = angle <= max(robust_threshold(angle, 3.0), np.radians(1.0))
    return rot[keep].mean().as_matrix(), np.median(t_rel[keep], axis=0)
