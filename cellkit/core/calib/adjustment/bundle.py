"""Joint sparse bundle adjustment of a camera rig: intrinsics, camera poses and one board pose per set.

The model of one observation (camera c, set s, corner p) is
``pixel = project(K_c, dist_c, R_c (R_s X_p + t_s) + t_c)``, with the reference camera fixed at
identity (it defines the world frame) and the board size fixing the scale. Close-up views of a single
camera add residuals ``project(K_c, dist_c, R_v X_p + t_v)`` with a free board -> camera pose each, so
they constrain only that camera's intrinsics.

The solver is Levenberg-Marquardt with the analytic Jacobian of `cellkit.core.calib.adjustment.jacobian`, eliminating
the 6 x 6 board-pose blocks by Schur complement (scipy's ``least_squares`` with the same sparse
Jacobian converged to the same optimum but 20-50x slower). Two passes: a robust one (``soft_l1`` by
default, applied to each corner's residual length), then, after dropping observations further than
``outlier_sigma`` standard deviations of their group's noise (per camera, synchronised views and
close-ups apart), a least-squares pass on the inliers weighted by those noise levels, which is the
maximum-likelihood estimate under Gaussian noise.

Point sensors on cameras (depth cameras, `cellkit.core.calib.adjustment.board_points`) can join the final pass: their
board-point residuals, weighted by each kind's measured noise on the corners' scale, make the board poses feel
the depth points too (``sensors``, ``sensor_pass``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.adjustment.board_points import PointSensor, joint_sensor_problem, sensor_fits
from cellkit.core.calib.adjustment.bundle_result import BundleResult, assemble_result
from cellkit.core.errors import CalibrationError
from cellkit.core.geometry import matrix_to_rotvec
from cellkit.core.calib.adjustment.noise import group_noise, noise_weights
from cellkit.core.calib.adjustment.jacobian import SparseProblem, intrinsics_vector, intrinsics_width
from cellkit.core.calib.pose import initial_board_poses  # noqa: F401  (its home was this module)
from cellkit.core.lens import DEFAULT_MODEL, n_coefficients, require_coefficients
from cellkit.core.calib.adjustment.solver import solve_levenberg_marquardt
from cellkit.core.calib.adjustment.uncertainty import camera_std, covariance


def _require_finite(name: str, value: np.ndarray, shape: tuple) -> np.ndarray:
    value = np.asarray(value, dtype=np.float64)
    if value.shape != shape:
        raise CalibrationError(f"{name} must have shape {shape}, got {value.shape}")
    bad = ~np.isfinite(value.reshape(shape[0], -1)).all(axis=1) if value.size else np.zeros(0, bool)
    if bad.any():
        raise CalibrationError(f"{name} contains NaN or inf (entries {np.flatnonzero(bad).tolist()})")
    return value


def to_reference_frame(R, t, board_R, board_t, reference: int):
    """Re-express camera poses (C, 3, 3)/(C, 3) and board -> world poses (S, 3, 3)/(S, 3) in camera
    ``reference``'s frame, so that its pose becomes exactly R = I, t = 0."""
    R_ref, t_ref = R[reference], t[reference]
    R_cam = R @ R_ref.T
    t_cam = t - np.einsum("cij,j->ci", R_cam, t_ref)
    R_cam[reference], t_cam[reference] = np.eye(3), 0.0
    return R_cam, t_cam, R_ref @ board_R, board_t @ R_ref.T + t_ref


def _pose_vector(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.concatenate([matrix_to_rotvec(R), t], axis=-1)


def bundle_adjust(
    corners: np.ndarray,
    board: Board,
    K0: np.ndarray,
    dist0: np.ndarray,
    R0: np.ndarray,
    t0: np.ndarray,
    board_R0: np.ndarray,
    board_t0: np.ndarray,
    *,
    closeups: dict | None = None,
    reference: int = 0,
    fix_intrinsics: bool | np.ndarray = False,
    fit_k3: bool | np.ndarray = False,
    models: Sequence[str] | None = None,
    loss: str = "soft_l1",
    f_scale_px: float = 1.0,
    outlier_sigma: float = 5.0,
    max_iterations: int = 100,
    progress: Callable[[str, int, float], None] | None = None,
    sensors: Sequence[PointSensor] | None = None,
    sensor_pass: str = "joint",
) -> BundleResult:
    """Refine intrinsics, camera poses and board poses jointly by sparse bundle adjustment.

    Parameters
    ----------
    corners : ndarray, shape (C, S, P, 2), pixels
        Detections; NaN = not seen (whole views or single corners).
    board : Board
    K0 : ndarray, shape (C, 3, 3)
        Initial camera matrices (skew is ignored and returned as 0).
    dist0 : ndarray, shape (C, n), or sequence of C vectors
        Initial lens coefficients of each camera's model (radtan: k1, k2, p1, p2, k3; k3 stays at its
        initial value unless ``fit_k3``). fisheye cameras refine all their coefficients, rational ones
        the numerator and tangential terms (k1, k2, p1, p2, k3; the denominator k4..k6 keeps its
        initial value, see the code).
    R0, t0 : ndarray, shapes (C, 3, 3) and (C, 3), mm
        Initial world -> camera poses. Any world frame will do: the result is expressed in the frame
        of camera ``reference``, which is held at identity.
    board_R0, board_t0 : ndarray, shapes (S, 3, 3) and (S, 3), mm
        Initial board -> world pose per set (same world as ``R0``, ``t0``); may be NaN for unseen sets.
    closeups : dict of int -> (views (V, P, 2), board_R (V, 3, 3), board_t (V, 3)), optional
        Close-up views per camera index with initial board -> camera poses; they refine intrinsics only.
        Views with NaN poses or fewer than 4 corners are left out.
    reference : int
        Index of the camera whose frame is the world frame.
    fix_intrinsics : bool or array of bool, shape (C,)
        Hold the intrinsics of all (True) or of the flagged cameras at their initial values.
    fit_k3 : bool or array of bool, shape (C,)
        Also refine k3 of all (True) or of the flagged radtan cameras (off by default: it is poorly
        determined by boards that stay near the centre).
    models : sequence of str, length C, optional
        Lens model of each camera (`cellkit.core.lens.LENS_MODELS`); all radtan by default.
    loss : str
        Robust loss of the first pass: "soft_l1", "huber", "cauchy" or "linear" (scipy's definitions).
    f_scale_px : float
        Residual length (px) where the robust loss starts to down-weight.
    outlier_sigma : float
        Observations further than this many standard deviations of their own group's noise (per
        camera, synchronised sets and close-ups apart, estimated from the first pass's residuals;
        the gate is at least 0.5 px) are dropped before the final plain least-squares pass.
    max_iterations : int
        Iteration cap of each pass; a pass that reaches it is reported as not converged.
    progress : callable(stage, iteration, cost), optional
        Called after each iteration with stage "robust" or "final".
    sensors : sequence of PointSensor, optional
        Sensors on cameras that measure board points (depth cameras, `cellkit.core.calib.adjustment.board_points`):
        their pose relative to their camera and their scale join the unknowns. The robust pass stays the
        colour corners' alone; the sensors are then fitted with its poses held, each residual kind's noise
        is measured and its outliers gated like the corners'.
    sensor_pass : str
        "joint" (default): the final pass refines everything together, every corner and sensor row weighted
        by its own measured noise (1 / sigma^2 on one scale), the sensors' robust kinds keeping a soft-L1
        loss; "second_stage": the final pass is the corners' alone and the sensors are fitted afterwards
        with its camera and board poses held.

    Returns
    -------
    BundleResult

    Raises
    ------
    CalibrationError
        On inputs of the wrong shape, NaN/inf in initial values, or a seen set without a board pose.
    """
    corners = np.asarray(corners, dtype=np.float64)
    if corners.ndim != 4 or corners.shape[-1] != 2 or corners.shape[2] != board.n_corners:
        raise CalibrationError(
            f"corners must be (n_cameras, n_sets, {board.n_corners}, 2) for a {board.cols} x {board.rows} board, "
            f"got {corners.shape}"
        )
    n_cam, n_sets, n_pts, _ = corners.shape
    if not 0 <= reference < n_cam:
        raise CalibrationError(f"reference camera index {reference} is out of range for {n_cam} cameras")
    K0 = _require_finite("K0", K0, (n_cam, 3, 3))
    models = tuple(models or (DEFAULT_MODEL,) * n_cam)
    if len(models) != n_cam:
        raise CalibrationError(f"models must name one lens model per camera ({n_cam}), got {len(models)}")
    dist0 = _require_dist(dist0, models)
    R0 = _require_finite("R0", R0, (n_cam, 3, 3))
    t0 = _require_finite("t0", t0, (n_cam, 3))
    board_R0 = np.asarray(board_R0, dtype=np.float64)
    board_t0 = np.asarray(board_t0, dtype=np.float64)
    if board_R0.shape != (n_sets, 3, 3) or board_t0.shape != (n_sets, 3):
        raise CalibrationError(f"board_R0/board_t0 must be ({n_sets}, 3, 3)/({n_sets}, 3), got {board_R0.shape}/{board_t0.shape}")
    fixed = np.broadcast_to(np.asarray(fix_intrinsics, dtype=bool), (n_cam,))
    if sensor_pass not in ("joint", "second_stage"):
        raise CalibrationError(f"sensor_pass must be 'joint' or 'second_stage', got {sensor_pass!r}")

    seen = np.isfinite(corners).all(axis=-1)  # (C, S, P)
    # A view with fewer than 4 corners cannot hold a board pose; leave such views out.
    seen &= seen.sum(axis=2, keepdims=True) >= 4
    set_used = seen.any(axis=(0, 2))
    pose_ok = np.isfinite(board_R0).all(axis=(1, 2)) & np.isfinite(board_t0).all(axis=1)
    if (set_used & ~pose_ok).any():
        missing = np.flatnonzero(set_used & ~pose_ok)
        raise CalibrationError(f"board_R0/board_t0 are NaN or inf for seen sets {missing[:10].tolist()}")

    R_cam, t_cam, R_set, t_set = to_reference_frame(R0, t0, board_R0, board_t0, reference)
    used = np.flatnonzero(set_used)
    R_set, t_set = R_set[used], t_set[used]

    object_pts = board.object_points()
    set_slot = np.full(n_sets, -1)
    set_slot[used] = np.arange(len(used))
    c_i, s_i, p_i = np.nonzero(seen)
    points, uv = [object_pts[p_i]], [corners[c_i, s_i, p_i]]
    cam_idx, pose_idx, board_idx = [c_i], [c_i], [set_slot[s_i]]
    board_poses = [_pose_vector(R_set, t_set)]
    closeup_slices = {}
    n_board = len(used)
    for cam, (views, views_R, views_t) in sorted((closeups or {}).items()):
        views = np.asarray(views, dtype=np.float64)
        if not 0 <= cam < n_cam or views.ndim != 3 or views.shape[1:] != (n_pts, 2):
            raise CalibrationError(f"close-ups of camera {cam} must be (n_views, {n_pts}, 2), got {views.shape}")
        views_R = np.asarray(views_R, dtype=np.float64)
        views_t = np.asarray(views_t, dtype=np.float64)
        if views_R.shape != (len(views), 3, 3) or views_t.shape != (len(views), 3):
            raise CalibrationError(f"close-up poses of camera {cam} must be ({len(views)}, 3, 3) and ({len(views)}, 3)")
        ok = np.isfinite(views).all(axis=-1)
        # Views without a pose estimate or with fewer than 4 corners are left out.
        usable = np.flatnonzero((ok.sum(axis=1) >= 4) & np.isfinite(views_R).all(axis=(1, 2))
                                & np.isfinite(views_t).all(axis=1))
        v_i, q_i = np.nonzero(ok[usable])
        start = sum(len(u) for u in uv)
        points.append(object_pts[q_i])
        uv.append(views[usable[v_i], q_i])
        cam_idx.append(np.full(len(v_i), cam))
        pose_idx.append(np.full(len(v_i), n_cam))  # the identity pose: close-ups are in camera frame
        board_idx.append(n_board + v_i)
        board_poses.append(_pose_vector(views_R[usable], views_t[usable]).reshape(-1, 6))
        closeup_slices[cam] = (start, usable[v_i], q_i, len(views))
        n_board += len(usable)
    observed = np.bincount(np.concatenate(cam_idx), minlength=n_cam)
    if (observed == 0).any():
        blind = np.flatnonzero(observed == 0).tolist()
        raise CalibrationError(f"camera(s) {blind} saw no board with at least 4 corners: nothing constrains them")

    intr0 = intrinsics_vector(K0, dist0, intrinsics_width(models))
    intr_free = np.zeros(intr0.shape, dtype=bool)
    fit_k3 = np.broadcast_to(np.asarray(fit_k3, dtype=bool), (n_cam,))
    for c, model in enumerate(models):
        intr_free[c, : 4 + n_coefficients(model)] = ~fixed[c]
        if model == "radtan":
            intr_free[c, 8] = ~fixed[c] & fit_k3[c]
        elif model == "rational":
            # The denominator (k4, k5, k6) stays at its start (the per-camera fit): with it free,
            # numerator and denominator can share factors to within the data's noise and LM crawls along
            # that valley (three-camera wide-angle rig: no convergence in 400 iterations, the cost
            # changing by 1e-5 px^2 per step; with k6 alone held, still not for one noise draw in two).
            intr_free[c, 9:12] = False
    pose_free = np.ones((n_cam + 1, 6), dtype=bool)
    pose_free[[reference, n_cam]] = False
    cam_pose = np.concatenate([_pose_vector(R_cam, t_cam), np.zeros((1, 6))])
    index = tuple(np.concatenate(i) for i in (cam_idx, pose_idx, board_idx))
    problem = SparseProblem(
        np.concatenate(points), np.concatenate(uv), index, intr0,
        cam_pose, np.concatenate(board_poses), intr_free, pose_free, models=models,
    )
    first = _solve(problem, loss, f_scale_px, progress, "robust", max_iterations)
    err = np.linalg.norm(problem.residuals(first.x).reshape(-1, 2), axis=1)
    # One noise level per (camera, synchronised sets or close-ups): a noisy camera gated with the
    # others' noise loses its good corners (measured: 60 % of a 1 px camera's among 0.15 px ones).
    group = problem.index[0] * 2 + (np.arange(len(err)) >= int(seen.sum()))
    noise = group_noise(err, group, 2 * n_cam)
    inlier = err <= np.maximum(outlier_sigma * noise[group], 0.5)
    # A view left with fewer than 4 inlier corners cannot hold its board pose: drop it whole.
    view = problem.index[0] * (len(problem.board_pose) + 1) + problem.index[2]
    _, view_of = np.unique(view, return_inverse=True)
    inlier &= np.bincount(view_of, weights=inlier)[view_of] >= 4
    problem.obs_weight = noise_weights(noise, group)
    joint = None
    if sensors and sensor_pass == "joint":
        joint = joint_sensor_problem(problem, first.x, sensors, set_slot, n_cam, noise, group, outlier_sigma)
        final_problem = joint.problem.subset(np.concatenate([inlier, joint.inlier]), joint.problem.pack())
    else:
        final_problem = problem.subset(inlier, first.x)
    final = _solve(final_problem, "linear", 1.0, progress, "final", max_iterations)
    intr, cam, board = final_problem.unpack(final.x)
    full = problem.residuals(np.concatenate([intr[intr_free], cam[pose_free], board.ravel()])).reshape(-1, 2)
    cov, sigma2 = covariance(final_problem, final.x)
    std = camera_std(cov, final_problem.intr_col, final_problem.pose_col[:n_cam], cam[:n_cam], models)
    fits = () if not sensors else sensor_fits(sensors, set_slot, n_cam, final_problem, final.x, cov, joint, outlier_sigma)
    result = assemble_result(full, problem.index[0], inlier, intr, cam, board, first, final, corners.shape, seen, used,
                     closeup_slices, std, float(np.sqrt(sigma2)), noise.reshape(n_cam, 2), models)
    return result if not sensors else dataclasses.replace(result, sensors=fits)


def _require_dist(dist0, models) -> tuple[np.ndarray, ...]:
    """Each camera's initial coefficients, checked against its model's length and for NaN/inf."""
    if len(dist0) != len(models):
        raise CalibrationError(f"dist0 must hold one coefficient vector per camera ({len(models)}), got {len(dist0)}")
    rows = [np.asarray(d, dtype=np.float64).ravel() for d in dist0]
    bad = [c for c, d in enumerate(rows) if not np.isfinite(d).all()]
    if bad:
        raise CalibrationError(f"dist0 contains NaN or inf (entries {bad})")
    return tuple(require_coefficients(d, m, f"dist0[{c}] ({m})") for c, (d, m) in enumerate(zip(rows, models)))


@dataclass(frozen=True)
class _Pass:
    x: np.ndarray
    cost: float
    n_iterations: int
    success: bool
    message: str


def _solve(problem: SparseProblem, loss: str, f_scale: float, progress, stage: str, max_iterations: int) -> _Pass:
    # The robust pass only has to be close enough to tell outliers apart and to start the final
    # pass; the final pass stops at a relative cost change of 1e-8 (parameters then move by far less
    # than their noise: measured 2e-4 deg and 0.006 mm further when going on to 1e-10).
    x, cost, nit, ok, msg = solve_levenberg_marquardt(
        problem, problem.pack(), loss=loss, f_scale=f_scale, ftol=1e-6 if stage == "robust" else 1e-8,
        max_iterations=max_iterations,
        callback=None if progress is None else (lambda it, c: progress(stage, it, c)),
    )
    return _Pass(x, cost, nit, ok, msg)
