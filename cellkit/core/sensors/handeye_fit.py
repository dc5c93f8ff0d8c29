"""Joint hand-eye fit: X, the board pose, the robot poses (measured, with a prior) and optionally the intrinsics.

ATOM's idea: every measurement enters one objective. Here the corners enter by reprojection (weighted
by the corner noise, estimated from per-view PnP residuals) and the robot's reported poses as priors
on the true ones, F_i = F~_i exp(delta_i) with delta_i (rotation about the flange axes, translation)
weighted by the robot's noise. Treating the robot poses as exact turns 1 mm of robot noise into 1-2 px
of reprojection error that the fit wrongly blames on X; modelling it removes that bias.

Under Gaussian corner and robot noise this is the maximum-likelihood estimate, checked on synthetic truth
by `benchmarks/handeye_ml.py`: the cost at the truth exceeds the cost at the estimate by p / 2 on
average (p unknowns, as chi-square theory says) and the 1-sigma matches the errors. It is not the lowest
error on every dataset: the best of OpenCV's methods there, picked with the truth, beats it on about
half of them by chance (docs/benchmarks.md has the figures).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.half_turn import settle_half_turns_by_motion, turn_pose
from cellkit.core.calib.intrinsics import estimate_board_poses
from cellkit.core.errors import HandEyeError
from cellkit.core.geometry import project_points
from cellkit.core.lens import DEFAULT_MODEL, require_coefficients
from cellkit.core.sensors.handeye import (board_poses_implied, chain_motions, mean_pose, opencv_hand_eye,
                                          require_mode, require_motions, require_robot_units)
from cellkit.core.sensors.handeye_problem import HandEyeProblem

# Corner-noise floor, px: only against a zero weight on exact synthetic corners. The corners' own
# scatter is the right weight (rendered views: 0.02 px per axis); the 0.2 px floor this replaced made the
# board -> camera poses look 7x noisier than they were and was tuned around a Jacobian error
# (`cellkit.core.sensors.handeye_problem`).
MIN_CORNER_SIGMA_PX = 0.005
POOLED_CORNERS = 10
MIN_REDUNDANCY = 5.0     # prior rows' worth of redundancy a robot noise group needs to be estimated
ROBOT_SIGMA_RANGE = 100.0  # the fitted robot noise stays within this factor of the one given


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
    board_cov : ndarray, shape (6, 6)
        Covariance of the board pose: its rotation about the board's own axes (rad, board_R exp([d]x)),
        then ``board_t`` (mm).
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (n_coefficients,)
        The intrinsics used (refined when asked).
    model : str
        Their lens model.
    rms_px : float
        Reprojection RMS of all corners at the solution (robot poses corrected), px.
    corner_sigma_px : float
        The median over views of the corner noise the corners were weighted with (px per axis).
    view_sigma_px : ndarray, shape (n_views,)
        Each view's corner noise (px per axis).
    robot_correction_rms : tuple of (float, float)
        RMS of the fitted corrections to the robot poses (deg, mm).
    corrections : ndarray, shape (n_views, 6) or (n_views, 12)
        Per view the robot pose's correction delta (rotation rad about the flange axes, translation mm in
        the flange frame: true = reported exp(delta)) and, with ``view_sigma``, the view pose's (camera axes).
    start_method : str
        The OpenCV method whose estimate started the fit.
    starts : dict
        Every OpenCV method -> (R, t) or None (failed).
    n_views : int
    cost : float
        Half the sum of squared whitened residuals at the solution (about (m - n) / 2 when the model fits).
    remaining_decrease : float
        The cost decrease one more Gauss-Newton step predicts there, g^T (J^T J)^-1 g / 2: the check that
        the solver converged (the cost's own scatter between datasets is sqrt(m / 2)).
    robot_sigma_given : tuple of (float, float)
        The robot noise asked for (rad, mm per axis).
    robot_sigma_fitted : tuple of (float, float)
        The robot noise the fit weighted the robot poses with (rad, mm per axis): estimated from the data
        (`fit_robot_noise`), else the one given.
    mean_px : float
        Mean reprojection distance of all corners at the solution (robot poses corrected), px: the figure
        other tools publish.
    X_cov : ndarray, shape (6, 6), or None
        Covariance of ``R`` (rotation about the camera's axes, rad) and ``t`` (mm), whose diagonal gives
        ``rotation_std_deg`` and ``translation_std_mm``.
    """

    mode: str
    R: np.ndarray
    t: np.ndarray
    rotation_std_deg: np.ndarray
    translation_std_mm: np.ndarray
    board_R: np.ndarray
    board_t: np.ndarray
    board_cov: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    model: str
    rms_px: float
    corner_sigma_px: float
    view_sigma_px: np.ndarray
    robot_correction_rms: tuple[float, float]
    corrections: np.ndarray
    start_method: str
    starts: dict
    n_views: int
    cost: float
    remaining_decrease: float
    robot_sigma_given: tuple[float, float] = (np.nan, np.nan)
    robot_sigma_fitted: tuple[float, float] = (np.nan, np.nan)
    mean_px: float = np.nan
    X_cov: np.ndarray | None = None

    @property
    def robot_noisier_than_given(self) -> bool:
        """The data say the robot's poses are noisier than the noise given, by more than half again."""
        return bool(np.any(np.asarray(self.robot_sigma_fitted) > 1.5 * np.asarray(self.robot_sigma_given)))


def _corner_sigma(views, board, K, dist, model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Corner noise per axis of each view from free per-view PnP (robot-free, so robot noise cannot inflate it).

    Robust: from the median squared corner distance (chi-square with 2 degrees of freedom has median
    2 ln 2), so a corner on the wrong feature does not inflate it; corrected for the 6 pose parameters;
    shrunk towards the median of all views by `POOLED_CORNERS` corners' worth, so a view of few corners
    does not get a weight from a handful of them, and a view without a pose gets that median. Returns
    (sigma (n,), board -> camera R (n, 3, 3), t (n, 3)).
    """
    cam_R, cam_t, _ = estimate_board_poses(views, board, K, dist, model)
    obj = board.object_points()
    var = np.full(len(views), np.nan)
    count = np.zeros(len(views))
    for v in np.flatnonzero(np.isfinite(cam_t).all(axis=1)):
        seen = np.isfinite(views[v]).all(axis=1)
        d = project_points(obj[seen], K, dist, cam_R[v], cam_t[v], model) - views[v][seen]
        d2 = np.sum(d**2, axis=1) * (2 * seen.sum()) / max(2 * seen.sum() - 6, 1)
        var[v], count[v] = np.median(d2) / (2 * np.log(2)), seen.sum()
    ok = np.isfinite(var)
    pooled = np.median(var[ok]) if ok.any() else 0.0
    var = np.where(ok, (count * np.where(ok, var, 0.0) + POOLED_CORNERS * pooled) / (count + POOLED_CORNERS), pooled)
    return np.maximum(np.sqrt(var), MIN_CORNER_SIGMA_PX), cam_R, cam_t


@dataclass(frozen=True)
class _Solution:
    x: np.ndarray
    cost: float
    jac: np.ndarray
    grad: np.ndarray
    iterations: int
    rejected: int


def _levenberg_marquardt(problem: HandEyeProblem, x: np.ndarray, max_iterations: int = 50) -> _Solution:
    """Levenberg-Marquardt on the Jacobi-scaled normal equations (about 100 unknowns: solved densely).

    Stops when an accepted step lowers the cost by less than 1e-10 of it (the cost's own scatter is
    sqrt(m / 2), ~30), or when no damping gives a lower cost (at the minimum to rounding).
    """
    f = problem.residuals(x)
    cost = 0.5 * float(f @ f)
    lam, rejected = 1e-4, 0
    for iteration in range(1, max_iterations + 1):
        J = problem.jacobian(x)
        g = J.T @ f
        D = np.sqrt(np.maximum(np.einsum("ij,ij->j", J, J), 1e-300))
        Hs = (J.T @ J) / np.outer(D, D)
        while True:
            step = -np.linalg.solve(Hs + lam * np.eye(len(x)), g / D) / D
            f_new = problem.residuals(x + step)
            cost_new = 0.5 * float(f_new @ f_new)
            if np.isfinite(cost_new) and cost_new < cost:
                break
            rejected += 1
            lam *= 10.0
            if lam > 1e8:
                return _Solution(x, cost, J, g, iteration, rejected)
        x, f, gain, cost = x + step, f_new, cost - cost_new, cost_new
        lam = max(lam / 10.0, 1e-9)
        if gain < 1e-10 * max(cost, 1.0):
            J = problem.jacobian(x)
            return _Solution(x, cost, J, J.T @ f, iteration, rejected)
    return _Solution(x, cost, J, g, max_iterations, rejected)


def _solve(problem: HandEyeProblem, x0: np.ndarray) -> _Solution:
    """Least squares without the robust loss first (nearly linear: 2-3 steps from OpenCV's start, where
    Huber's linear arm would crawl on corners hundreds of sigma off until the robot corrections take up
    the robot's noise), then with it from there."""
    problem.robust = False
    plain = _levenberg_marquardt(problem, x0)
    problem.robust = True
    return _levenberg_marquardt(problem, plain.x)


def calibrate_hand_eye(views: np.ndarray, board: Board, K: np.ndarray, dist: np.ndarray, robot_R: np.ndarray,
                       robot_t: np.ndarray, mode: str, *, robot_sigma: tuple[float, float] = (0.001, 1.0),
                       view_sigma: tuple[float, float] | None = None, free_intrinsics: bool = False,
                       model: str = DEFAULT_MODEL, fit_robot_noise: bool = True) -> HandEyeResult:
    """Hand-eye transform from board views and the robot poses they were taken at.

    Starts from every OpenCV method (`opencv_hand_eye`), keeps those that returned a rotation, and
    starts from the one whose implied board poses reproject the corners best (the fit's cost), so a
    failing method (NaN, near-parallel axes) is never chosen. Then minimises reprojection of every
    corner (whitened by its view's noise, Huber beyond 3 sigma) plus the robot-pose priors (Gaussian):
    the maximum-likelihood estimate under Gaussian corner and robot noise. The 1-sigma comes from the
    normal equations (J^T J)^-1 scaled by the residual variance.

    Parameters
    ----------
    views : ndarray, shape (n, P, 2), px
        Board corners per capture (board order, NaN = not seen); views with fewer than 6 corners are dropped.
    board : Board
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (n_coefficients,)
        The coefficients of ``model`` (`cellkit.core.lens`).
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
        Refine fx, fy, cx, cy and the distortion coefficients too.
    model : {"radtan", "rational", "fisheye"}
        The camera's lens model.
    fit_robot_noise : bool
        Estimate the robot's noise from the data (variance components, `robot_noise_components`), starting
        from ``robot_sigma``, so the 1-sigma stays honest when the robot is noisier or quieter than given.

    Returns
    -------
    HandEyeResult

    Raises
    ------
    HandEyeError
        Fewer than 3 usable views, or no OpenCV method gave a start.
    DegenerateMotionError
        The robot's rotations are all about one axis, or too small.
    CalibrationError
        ``dist`` does not fit ``model``.
    """
    require_mode(mode)
    views = np.asarray(views, dtype=np.float64)
    robot_R = np.asarray(robot_R, dtype=np.float64)
    robot_t = np.asarray(robot_t, dtype=np.float64)
    if len(views) != len(robot_R) or len(robot_R) != len(robot_t):
        raise HandEyeError(f"{len(views)} views but {len(robot_R)} robot rotations and {len(robot_t)} translations")
    K = np.asarray(K, dtype=np.float64)
    dist = require_coefficients(dist, model, "hand-eye intrinsics")
    sigma_px, cam_R, cam_t = _corner_sigma(views, board, K, dist, model)
    if board.is_ambiguous:  # a board that looks the same after a half turn: orders from the robot's motion
        posed = np.isfinite(cam_t).all(axis=1)
        turned, left_out = np.zeros(len(views), bool), ~posed
        turned[posed], left_out[posed] = settle_half_turns_by_motion(board, cam_R[posed], robot_R[posed])
        views = views.copy()
        views[turned] = views[turned][:, ::-1]
        cam_R[turned], cam_t[turned] = turn_pose(cam_R[turned], cam_t[turned], board)
        cam_t[left_out] = np.nan
    keep = np.isfinite(cam_t).all(axis=1)
    views, robot_R, robot_t, cam_R, cam_t = views[keep], robot_R[keep], robot_t[keep], cam_R[keep], cam_t[keep]
    sigma_px = sigma_px[keep]
    require_motions(robot_R)
    require_robot_units(robot_t, cam_R, cam_t, mode)
    starts = opencv_hand_eye(robot_R, robot_t, cam_R, cam_t, mode)
    G_R, G_t = chain_motions(robot_R, robot_t, mode)
    best = None
    for name, est in starts.items():
        if est is None:
            continue
        B = mean_pose(*board_poses_implied(*est, G_R, G_t, cam_R, cam_t))
        problem = HandEyeProblem(views, board.object_points(), K, dist, model, robot_R, robot_t, mode, est, B,
                                 sigma_px, robot_sigma, view_sigma, free_intrinsics)
        x0 = problem.x0(est[1], B[1])
        cost = problem.cost(x0)
        if np.isfinite(cost) and (best is None or cost < best[0]):
            best = (cost, name, problem, x0)
    if best is None:
        raise HandEyeError("every OpenCV hand-eye method failed on these poses; check the robot poses' frames and units")
    _, start_method, problem, x0 = best
    fit = _solve(problem, x0)
    if free_intrinsics:  # the corner noise was measured under the given intrinsics: measure again under the fitted
        _, _, _, K_fit, dist_fit = problem.unpack(fit.x)
        problem.sigma_px = sigma_px = _corner_sigma(views, board, K_fit, dist_fit, model)[0]
        fit = _solve(problem, fit.x)
    if fit_robot_noise:
        fit = _fit_robot_noise(problem, fit)
    (XR, Xt), (BR, Bt), local, K_fit, dist_fit = problem.unpack(fit.x)
    delta = local[:, :6]
    cov = _parameter_cov(fit)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    pix = (problem.project(fit.x) - problem.obs)[problem.seen]
    return HandEyeResult(
        mode=mode, R=XR, t=Xt, rotation_std_deg=np.degrees(std[:3]), translation_std_mm=std[3:6],
        board_R=BR, board_t=Bt, board_cov=cov[6:12, 6:12].copy(), K=K_fit, dist=np.asarray(dist_fit, dtype=np.float64), model=model,
        rms_px=float(np.sqrt(np.mean(np.sum(pix**2, axis=1)))), corner_sigma_px=float(np.median(sigma_px)),
        view_sigma_px=sigma_px, robot_correction_rms=(float(np.degrees(np.sqrt(np.mean(delta[:, :3] ** 2)))),
                                                      float(np.sqrt(np.mean(delta[:, 3:] ** 2)))),
        corrections=local.copy(),
        start_method=start_method, starts=starts, n_views=int(len(views)), cost=float(fit.cost),
        remaining_decrease=_remaining_decrease(fit), robot_sigma_given=tuple(map(float, robot_sigma)),
        robot_sigma_fitted=(float(problem.prior_sigma[0]), float(problem.prior_sigma[3])),
        mean_px=float(np.mean(np.hypot(pix[:, 0], pix[:, 1]))), X_cov=cov[:6, :6].copy())


def robot_noise_components(problem: HandEyeProblem, fit: _Solution) -> tuple[np.ndarray, np.ndarray]:
    """Variance factors of the robot prior's rotation and translation rows, and their redundancies.

    Each prior row is delta_ik / sigma_k with one parameter, so its leverage is H_ii = C_jj / sigma_k^2
    (C = (J^T J)^-1 of the whitened problem, j its parameter), and the group's variance factor is its
    weighted sum of squares over its redundancy sum(1 - H_ii) (Foerstner's variance component estimate):
    1 when the robot is as noisy as the sigma says, 9 when it is three times noisier.

    Returns
    -------
    factors, redundancy : ndarray, shape (2,) each
        (rotation, translation).
    """
    JtJ = fit.jac.T @ fit.jac
    try:
        C = np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        C = np.linalg.pinv(JtJ)
    n, per_view, sigma = problem.n, problem.per_view, problem.prior_sigma[:6]
    cols = problem.n_global + np.arange(n)[:, None] * per_view + np.arange(6)
    leverage = np.diag(C)[cols] / sigma**2                                        # (n, 6)
    w2 = (fit.x[problem.n_global:].reshape(n, per_view)[:, :6] / sigma) ** 2
    factors, redundancy = np.empty(2), np.empty(2)
    for g, axes in enumerate((slice(0, 3), slice(3, 6))):
        redundancy[g] = float(np.sum(1.0 - leverage[:, axes]))
        factors[g] = float(np.sum(w2[:, axes])) / max(redundancy[g], 1e-12)
    return factors, redundancy


def _fit_robot_noise(problem: HandEyeProblem, fit: _Solution, rounds: int = 8) -> _Solution:
    """Re-weight the robot prior by its variance factors until they are within 10 % of 1 (a few rounds).

    A group with a redundancy under `MIN_REDUNDANCY` keeps its sigma (too few rows to estimate it); the
    sigma stays within `ROBOT_SIGMA_RANGE` of the one given (a robot reported exact would make the prior
    rows infinitely stiff).
    """
    given = problem.prior_sigma[:6].copy()
    for _ in range(rounds):
        factors, redundancy = robot_noise_components(problem, fit)
        factors = np.where(redundancy >= MIN_REDUNDANCY, factors, 1.0)
        if np.all(np.abs(np.sqrt(factors) - 1.0) < 0.05):
            break
        sigma = problem.prior_sigma[:6] * np.repeat(np.sqrt(factors), 3)
        problem.prior_sigma[:6] = np.clip(sigma, given / ROBOT_SIGMA_RANGE, given * ROBOT_SIGMA_RANGE)
        fit = _levenberg_marquardt(problem, fit.x)
    return fit


def _remaining_decrease(fit: _Solution) -> float:
    """g^T (J^T J)^-1 g / 2 at the solution (Jacobi-scaled, so the rotations' and translations' units do not matter)."""
    D = np.sqrt(np.maximum(np.einsum("ij,ij->j", fit.jac, fit.jac), 1e-300))
    Js, gs = fit.jac / D, fit.grad / D
    return 0.5 * float(gs @ np.linalg.pinv(Js.T @ Js) @ gs)


def _parameter_cov(fit) -> np.ndarray:
    """Covariance of every parameter, (J^T J)^-1 of the whitened residuals.

    The weights are the noise model (corner sigma measured, robot and view sigma given), so the a-priori
    variance factor 1 is used, raised to the a-posteriori one 2 cost / (m - n) when the data are noisier.
    """
    J = fit.jac
    m, n = J.shape
    s2 = max(1.0, 2.0 * fit.cost / max(m - n, 1))
    JtJ = J.T @ J
    try:
        return np.linalg.inv(JtJ) * s2
    except np.linalg.LinAlgError:
        return np.linalg.pinv(JtJ) * s2
