"""Joint hand-eye fit: X, the board pose, the robot poses (measured, with a prior) and optionally the intrinsics.

ATOM's idea: every measurement enters one objective. Here the corners enter by reprojection (weighted
by the corner noise, estimated from per-view PnP residuals) and the robot's reported poses as priors
on the true ones, F_i = F~_i exp(delta_i) with delta_i (rotation about the flange axes, translation)
weighted by the robot's noise. Treating the robot poses as exact turns 1 mm of robot noise into 1-2 px
of reprojection error that the fit wrongly blames on X; modelling it removes that bias.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from cellkit.core.calib.board import Board
from cellkit.core.sensors.handeye import (board_poses_implied, chain_motions, mean_pose, opencv_hand_eye,
                                        require_mode, require_motions)
from cellkit.core.calib.intrinsics import estimate_board_poses
from cellkit.core.errors import HandEyeError
from cellkit.core.geometry import distort_normalized, project_points

LOSS_SCALE = 3.0          # whitened px: a corner within ~3 sigma counts fully (soft-L1 beyond)
# Corner-noise floor: below ~0.2 px, effects the model leaves out (board flatness, the lens model, the
# detector's bias) dominate; weighting corners tighter made the fit trust them too much (benchmarks/handeye.py).
MIN_CORNER_SIGMA_PX = 0.2


@dataclass(frozen=True)
class HandEyeResult:
    """A hand-eye calibration.

    Parameters
    ----------
    mode : {"eye-in-hand", "eye-to-hand"}
    R : ndarray, shape (3, 3)
    t : ndarray, shape (3,), mm
        Camera -> flange (eye-in-hand) or camera -> base (eye-to-hand): x = R x_cam + t.
    rotation_std_deg : ndarray, shape (3,)
        1 sigma of the rotation about the camera's x, y, z axes, degrees.
    translation_std_mm : ndarray, shape (3,)
        1 sigma of ``t``, mm.
    board_R, board_t : ndarray, shapes (3, 3), (3,)
        Board -> base (eye-in-hand) or board -> flange (eye-to-hand), mm.
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (5,)
        The intrinsics used (refined when asked).
    rms_px : float
        Reprojection RMS of all corners at the solution.
    corner_sigma_px : float
        The corner noise the corners were weighted with.
    robot_correction_rms : tuple of (float, float)
        RMS of the fitted corrections to the robot poses (deg, mm).
    start_method : str
        The OpenCV method whose estimate started the fit.
    starts : dict
        Every OpenCV method -> (R, t) or None (failed).
    n_views : int
    """

    mode: str
    R: np.ndarray
    t: np.ndarray
    rotation_std_deg: np.ndarray
    translation_std_mm: np.ndarray
    board_R: np.ndarray
    board_t: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    corner_sigma_px: float
    robot_correction_rms: tuple[float, float]
    start_method: str
    starts: dict
    n_views: int


def _rodrigues(v: np.ndarray) -> np.ndarray:
    """exp([v]x) for (..., 3) rotation vectors, (..., 3, 3); as `rotvec_to_matrix`, with less overhead."""
    theta = np.sqrt(np.sum(v * v, axis=-1))[..., None, None]
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1.0 - np.cos(safe)) / (safe * safe))
    return np.eye(3) + a * K + b * (K @ K)


def _pose(R0: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R0 exp(p[:3]), p[3:] (a right perturbation: rotation about the frame's own axes)."""
    return R0 @ _rodrigues(p[:3]), p[3:6]


class _Problem:
    """Whitened residuals of the joint fit.

    Parameters: [X (6), B (6), intrinsics (9, when free), then per view delta_i (6) and, when a view
    pose noise is modelled, eps_i (6)]. Residuals: every seen corner (x, y) / sigma_px, then per view
    delta_i / robot_sigma (and eps_i / view_sigma).
    """

    def __init__(self, views, board, K, dist, robot_R, robot_t, mode, X, B, sigma_px, robot_sigma, view_sigma,
                 free_intrinsics):
        self.obs = views
        self.seen = np.isfinite(views).all(axis=-1)
        self.points = board.object_points()
        self.K, self.dist = K, dist
        self.robot_R, self.robot_t, self.mode = robot_R, robot_t, mode
        self.X_R0, self.B_R0 = X[0], B[0]
        self.sigma_px = sigma_px
        self.n = len(views)
        with_view = view_sigma is not None and np.any(np.asarray(view_sigma) > 0)
        sig = [robot_sigma] + ([view_sigma] if with_view else [])
        self.prior_sigma = np.repeat(np.asarray(sig, dtype=np.float64).ravel(), 3)  # (6,) or (12,)
        self.per_view = len(self.prior_sigma)
        self.n_global = 12 + (9 if free_intrinsics else 0)
        self.free_intrinsics = free_intrinsics
        view_of_corner = np.broadcast_to(np.arange(self.n)[:, None], self.seen.shape)[self.seen]
        self.row_view = np.concatenate([np.repeat(view_of_corner, 2), np.repeat(np.arange(self.n), self.per_view)])

    def x0(self, X_t, B_t) -> np.ndarray:
        intr = [self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2], *self.dist] if self.free_intrinsics else []
        return np.concatenate([np.zeros(3), X_t, np.zeros(3), B_t, intr, np.zeros(self.per_view * self.n)])

    def unpack(self, p):
        X = _pose(self.X_R0, p[:6])
        B = _pose(self.B_R0, p[6:12])
        local = p[self.n_global:].reshape(self.n, self.per_view)
        if self.free_intrinsics:
            fx, fy, cx, cy = p[12:16]
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
            dist = p[16:21]
        else:
            K, dist = self.K, self.dist
        return X, B, local, K, dist

    def robot(self, delta) -> tuple[np.ndarray, np.ndarray]:
        """True flange -> base poses F~ exp(delta): (n, 3, 3), (n, 3)."""
        R = self.robot_R @ _rodrigues(delta[:, :3])
        return R, self.robot_t + np.einsum("nij,nj->ni", self.robot_R, delta[:, 3:])

    def project(self, p) -> np.ndarray:
        """Corner pixels (n, P, 2) predicted by parameters ``p``."""
        (XR, Xt), (BR, Bt), local, K, dist = self.unpack(p)
        G_R, G_t = chain_motions(*self.robot(local[:, :6]), self.mode)
        R = XR.T @ G_R @ BR                                                 # board -> camera, (n, 3, 3)
        t = np.einsum("ij,nj->ni", XR.T, np.einsum("nij,j->ni", G_R, Bt) + G_t - Xt)
        if self.per_view == 12:  # the view's own pose error: rotation exp(eps) about the board origin, shift eps_t
            R, t = _rodrigues(local[:, 6:9]) @ R, t + local[:, 9:12]
        cam = np.einsum("nij,pj->npi", R, self.points) + t[:, None, :]
        z = np.maximum(cam[..., 2:3], 1e-6)
        xd = distort_normalized(cam[..., :2] / z, dist)
        return np.stack([K[0, 0] * xd[..., 0] + K[0, 2], K[1, 1] * xd[..., 1] + K[1, 2]], axis=-1)

    def residuals(self, p) -> np.ndarray:
        """Soft-L1 on each corner's distance (an outlier corner loses weight), quadratic priors (Gaussian)."""
        local = p[self.n_global:].reshape(self.n, self.per_view)
        reproj = (self.project(p) - self.obs)[self.seen] / self.sigma_px        # (m, 2)
        s = np.sum(reproj**2, axis=1, keepdims=True) / LOSS_SCALE**2
        robust = np.sqrt(2.0 * (np.sqrt(1.0 + s) - 1.0) / np.maximum(s, 1e-12))  # sum of squares = soft-L1 cost
        robust = np.where(s < 1e-12, 1.0, robust)
        return np.concatenate([(reproj * robust).ravel(), (local / self.prior_sigma).ravel()])

    def jacobian(self, p) -> np.ndarray:
        """Forward differences; a per-view parameter moves in every view at once (its rows are that view's)."""
        r0 = self.residuals(p)
        m = len(self.row_view)
        J = np.zeros((m, len(p)))
        rows = np.arange(m)
        for k in range(self.n_global + self.per_view):
            step = np.zeros_like(p)
            if k < self.n_global:
                h = 1e-7 * max(1.0, abs(p[k]))
                step[k] = h
            else:
                h = 1e-7
                step[self.n_global + (k - self.n_global)::self.per_view] = h
            d = (self.residuals(p + step) - r0) / h
            if k < self.n_global:
                J[:, k] = d
            else:
                J[rows, self.n_global + self.row_view * self.per_view + (k - self.n_global)] = d
        return J


def _corner_sigma(views, board, K, dist) -> tuple[float, np.ndarray, np.ndarray]:
    """Corner noise per axis from free per-view PnP (robot-free, so robot noise cannot inflate it), and the poses.

    Robust: from the median squared corner distance (chi-square with 2 degrees of freedom has median
    2 ln 2), so a corner on the wrong feature does not inflate it; corrected for the 6 pose parameters.
    """
    cam_R, cam_t, _ = estimate_board_poses(views, board, K, dist)
    ok = np.isfinite(cam_t).all(axis=1)
    d2 = []
    obj = board.object_points()
    for v in np.flatnonzero(ok):
        seen = np.isfinite(views[v]).all(axis=1)
        d = project_points(obj[seen], K, dist, cam_R[v], cam_t[v]) - views[v][seen]
        d2.append(np.sum(d**2, axis=1) * (2 * seen.sum()) / max(2 * seen.sum() - 6, 1))
    sigma = float(np.sqrt(np.median(np.concatenate(d2)) / (2 * np.log(2)))) if d2 else MIN_CORNER_SIGMA_PX
    return max(sigma, MIN_CORNER_SIGMA_PX), cam_R, cam_t


def calibrate_hand_eye(views: np.ndarray, board: Board, K: np.ndarray, dist: np.ndarray, robot_R: np.ndarray,
                       robot_t: np.ndarray, mode: str, *, robot_sigma: tuple[float, float] = (0.001, 1.0),
                       view_sigma: tuple[float, float] | None = None,
                       free_intrinsics: bool = False) -> HandEyeResult:
    """Hand-eye transform from board views and the robot poses they were taken at.

    Starts from every OpenCV method (`opencv_hand_eye`), keeps those that returned a rotation, and
    starts from the one whose implied board poses reproject the corners best (a robust cost), so a
    failing method (NaN, near-parallel axes) is never chosen. Then minimises reprojection of every
    corner (soft-L1 on each corner's distance) plus the robot-pose priors (quadratic); the 1-sigma comes from the
    normal equations (J^T J)^-1 scaled by the residual variance.

    Parameters
    ----------
    views : ndarray, shape (n, P, 2), px
        Board corners per capture (board order, NaN = not seen); views with fewer than 6 corners are dropped.
    board : Board
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (5,)
    robot_R : ndarray, shape (n, 3, 3)
    robot_t : ndarray, shape (n, 3), mm
        Flange -> base pose reported with each capture.
    mode : {"eye-in-hand", "eye-to-hand"}
    robot_sigma : (float, float)
        The robot's pose noise: rotation (rad, per axis) and translation (mm, per axis).
    view_sigma : (float, float), optional
        A pose error of each view's board -> camera transform beyond its corner noise (rad, mm per axis,
        camera axes; rotation about the board origin), e.g. a robot still moving at the capture or a bent
        board, or the pose noise of OpenCV's own test; None: none.
    free_intrinsics : bool
        Refine fx, fy, cx, cy and the 5 distortion coefficients too.

    Returns
    -------
    HandEyeResult

    Raises
    ------
    HandEyeError
        Fewer than 3 usable views, or no OpenCV method gave a start.
    DegenerateMotionError
        The robot's rotations are all about one axis, or too small.
    """
    require_mode(mode)
    views = np.asarray(views, dtype=np.float64)
    robot_R = np.asarray(robot_R, dtype=np.float64)
    robot_t = np.asarray(robot_t, dtype=np.float64)
    if len(views) != len(robot_R) or len(robot_R) != len(robot_t):
        raise HandEyeError(f"{len(views)} views but {len(robot_R)} robot rotations and {len(robot_t)} translations")
    K, dist = np.asarray(K, dtype=np.float64), np.asarray(dist, dtype=np.float64)
    sigma_px, cam_R, cam_t = _corner_sigma(views, board, K, dist)
    keep = np.isfinite(cam_t).all(axis=1)
    views, robot_R, robot_t, cam_R, cam_t = views[keep], robot_R[keep], robot_t[keep], cam_R[keep], cam_t[keep]
    require_motions(robot_R)
    starts = opencv_hand_eye(robot_R, robot_t, cam_R, cam_t, mode)
    G_R, G_t = chain_motions(robot_R, robot_t, mode)
    best = None
    for name, est in starts.items():
        if est is None:
            continue
        B = mean_pose(*board_poses_implied(*est, G_R, G_t, cam_R, cam_t))
        problem = _Problem(views, board, K, dist, robot_R, robot_t, mode, est, B, sigma_px, robot_sigma, view_sigma,
                           free_intrinsics)
        cost = float(np.sum(problem.residuals(problem.x0(est[1], B[1])) ** 2))
        if np.isfinite(cost) and (best is None or cost < best[0]):
            best = (cost, name, problem, problem.x0(est[1], B[1]))
    if best is None:
        raise HandEyeError("every OpenCV hand-eye method failed on these poses; check the robot poses' frames and units")
    _, start_method, problem, x0 = best
    fit = least_squares(problem.residuals, x0, jac=problem.jacobian, x_scale="jac", method="trf", tr_solver="exact")
    if free_intrinsics:  # the corner noise was measured under the given intrinsics: measure again under the fitted
        _, _, _, K_fit, dist_fit = problem.unpack(fit.x)
        problem.sigma_px = sigma_px = _corner_sigma(views, board, K_fit, dist_fit)[0]
        fit = least_squares(problem.residuals, fit.x, jac=problem.jacobian, x_scale="jac", method="trf",
                            tr_solver="exact")
    (XR, Xt), (BR, Bt), local, K_fit, dist_fit = problem.unpack(fit.x)
    delta = local[:, :6]
    std = _parameter_std(fit)
    pix = (problem.project(fit.x) - problem.obs)[problem.seen]
    return HandEyeResult(
        mode=mode, R=XR, t=Xt, rotation_std_deg=np.degrees(std[:3]), translation_std_mm=std[3:6],
        board_R=BR, board_t=Bt, K=K_fit, dist=np.asarray(dist_fit, dtype=np.float64),
        rms_px=float(np.sqrt(np.mean(np.sum(pix**2, axis=1)))), corner_sigma_px=sigma_px,
        robot_correction_rms=(float(np.degrees(np.sqrt(np.mean(delta[:, :3] ** 2)))),
                              float(np.sqrt(np.mean(delta[:, 3:] ** 2)))),
        start_method=start_method, starts=starts, n_views=int(len(views)))


def _parameter_std(fit) -> np.ndarray:
    """1-sigma of every parameter from (J^T J)^-1 of the whitened residuals.

    The weights are the noise model (corner sigma measured, robot and view sigma given), so the a-priori
    variance factor 1 is used, raised to the a-posteriori one 2 cost / (m - n) when the data are noisier.
    """
    J = fit.jac
    m, n = J.shape
    s2 = max(1.0, 2.0 * fit.cost / max(m - n, 1))
    JtJ = J.T @ J
    try:
        cov = np.linalg.inv(JtJ) * s2
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(JtJ) * s2
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))
