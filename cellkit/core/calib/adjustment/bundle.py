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
the depth points too (``BundleProblem.sensors``, ``BundleOptions.sensor_pass``).

What is estimated from what is `cellkit.core.calib.adjustment.problem.BundleProblem`; how, `BundleOptions`.
`bundle_adjust(problem, options)` lays the problem out as rows and parameter blocks (`_layout`), runs the
robust pass, gates outliers per noise group (`_gate`), runs the final pass and the covariance.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from cellkit.core.calib.adjustment.board_points import joint_sensor_problem, sensor_fits
from cellkit.core.calib.adjustment.bundle_result import BundleResult, assemble_result
from cellkit.core.errors import CalibrationError
from cellkit.core.geometry import matrix_to_rotvec
from cellkit.core.calib.adjustment.noise import group_noise, noise_weights
from cellkit.core.calib.adjustment.jacobian import SparseProblem, intrinsics_vector, intrinsics_width
from cellkit.core.calib.adjustment.problem import SENSOR_PASSES, BundleOptions, BundleProblem
from cellkit.core.calib.pose import initial_board_poses  # noqa: F401  (its home was this module)
from cellkit.core.calib.adjustment.solver import solve_levenberg_marquardt
from cellkit.core.calib.adjustment.uncertainty import camera_std, covariance, widened_by_step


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


def bundle_adjust(problem: BundleProblem, options: BundleOptions = BundleOptions()) -> BundleResult:
    """Refine intrinsics, camera poses and board poses jointly by sparse bundle adjustment.

    Parameters
    ----------
    problem : BundleProblem
        The parameter blocks (intrinsics, camera poses, board poses, point sensors' unknowns), which of
        them are held, and the residual blocks (set corners, close-ups, sensors' board points).
    options : BundleOptions
        Robust loss, outlier gate, iteration cap, how sensors join, progress.

    Returns
    -------
    BundleResult
        In the frame of camera ``problem.reference``.

    Raises
    ------
    CalibrationError
        On inputs of the wrong shape, NaN/inf in initial values, a seen set without a board pose, or a
        camera that sees no board with at least 4 corners.
    """
    problem = problem.validated()
    if options.sensor_pass not in SENSOR_PASSES:
        raise CalibrationError(f"sensor_pass must be 'joint' or 'second_stage', got {options.sensor_pass!r}")
    layout = _layout(problem)
    sparse, n_cam, sensors = layout.sparse, problem.n_cameras, problem.sensors
    first = _solve(sparse, options.loss, options.f_scale_px, options.progress, "robust", options.max_iterations)
    noise, group, inlier = _gate(sparse, first.x, int(layout.seen.sum()), n_cam, options.outlier_sigma)
    sparse.obs_weight = noise_weights(noise, group)
    joint = None
    if sensors and options.sensor_pass == "joint":
        joint = joint_sensor_problem(sparse, first.x, sensors, layout.set_slot, n_cam, noise, group,
                                     options.outlier_sigma)
        final_problem = joint.problem.subset(np.concatenate([inlier, joint.inlier]), joint.problem.pack())
    else:
        final_problem = sparse.subset(inlier, first.x)
    final = _solve(final_problem, "linear", 1.0, options.progress, "final", options.max_iterations)
    intr, cam, board = final_problem.unpack(final.x)
    full = sparse.residuals(np.concatenate([intr[sparse.intr_free], cam[sparse.pose_free], board.ravel()])).reshape(-1, 2)
    cov_problem, cov_x = _covariance_problem(final_problem, final.x, problem.uncertain_intrinsics(intr.shape[1]))
    cov, sigma2 = covariance(cov_problem, cov_x, final_problem.n_params)
    std = camera_std(cov, cov_problem.intr_col, cov_problem.pose_col[:n_cam], cam[:n_cam], problem.models)
    if cov_problem is not final_problem:
        # Values the solver held but the data chose (a rational lens's denominator): the estimate is not the full
        # model's optimum, so its 1 sigma is widened by the shift towards it (`_shift_when_freed`).
        shift = _shift_when_freed(cov_problem, cov_x)
        std = widened_by_step(std, shift, cov_problem.intr_col, cov_problem.pose_col[:n_cam], cam[:n_cam])
    fits = () if not sensors else sensor_fits(sensors, layout.set_slot, n_cam, cov_problem, cov_x, cov, joint,
                                              options.outlier_sigma)
    result = assemble_result(full, sparse.index[0], inlier, intr, cam, board, first, final, problem.corners.shape,
                             layout.seen, layout.used, layout.closeup_slices, std, float(np.sqrt(sigma2)),
                             noise.reshape(n_cam, 2), problem.models)
    return result if not sensors else dataclasses.replace(result, sensors=fits)


def _covariance_problem(solved: SparseProblem, x: np.ndarray, free: np.ndarray) -> tuple[SparseProblem, np.ndarray]:
    """``solved`` at its solution ``x`` with the intrinsics ``free`` (C, W) estimated, and its parameter vector:
    the problem the covariance is taken over (`BundleProblem.uncertain_intrinsics`)."""
    if (free == solved.intr_free).all():
        return solved, x
    intr, cam, board = solved.unpack(x)
    sensors = None if solved.sensors is None else solved.sensors.take(slice(None), solved.unpack_sensors(x))
    problem = SparseProblem(solved.points, solved.uv, solved.index, intr, cam, board, free, solved.pose_free,
                            solved.obs_weight, solved.models, sensors, solved.tied)
    problem.robust_scale = solved.robust_scale
    return problem, problem.pack()


#: Levenberg-Marquardt iterations of `_shift_when_freed` at most.
FREED_ITERATIONS = 100


def _shift_when_freed(problem: SparseProblem, x: np.ndarray) -> np.ndarray:
    """How far the global parameters move from ``x`` when the entries the solver held are freed ((G,), their units).

    The full model's optimum is what the held values' 1 sigma must reach: with a rational lens's denominator free,
    numerator and denominator trade along a curved valley, where the undamped Gauss-Newton step from ``x`` raised
    the weighted cost on 8 of 8 rational rigs of `benchmarks/calib_honesty.py` tried (by 1.7 to 1e5 where it
    promised to lower it by 0-4.5), so the shift is walked by Levenberg-Marquardt, each step lowering the cost.
    Capped at `FREED_ITERATIONS`, it may stop short of the optimum (a lower bound); the estimate stays the
    solver's (freed, LM does not converge on one rig in three).
    """
    walk = _solve(problem, "linear", 1.0, None, "freed", FREED_ITERATIONS)
    step = (walk.x - x)[: problem.n_global]
    return np.where(np.isfinite(step), step, 0.0)


@dataclass(frozen=True)
class _Layout:
    """A `BundleProblem` laid out for the solver: one row per observed corner (sets first, then close-ups)."""

    sparse: SparseProblem
    seen: np.ndarray            # (C, S, P) corners of the sets used
    used: np.ndarray            # indices of the sets with a board pose block
    set_slot: np.ndarray        # (S,) a set's board-pose block, -1 for none
    closeup_slices: dict        # camera -> (first row, view per row, corner per row, n views)


def _layout(problem: BundleProblem) -> _Layout:
    """Rows, parameter blocks and their free entries of a validated problem."""
    corners, n_cam = problem.corners, problem.n_cameras
    n_sets, n_pts = corners.shape[1:3]
    seen = np.isfinite(corners).all(axis=-1)  # (C, S, P)
    # A view with fewer than 4 corners cannot hold a board pose; leave such views out.
    seen &= seen.sum(axis=2, keepdims=True) >= 4
    set_used = seen.any(axis=(0, 2))
    pose_ok = np.isfinite(problem.board_R0).all(axis=(1, 2)) & np.isfinite(problem.board_t0).all(axis=1)
    if (set_used & ~pose_ok).any():
        missing = np.flatnonzero(set_used & ~pose_ok)
        raise CalibrationError(f"board_R0/board_t0 are NaN or inf for seen sets {missing[:10].tolist()}")
    R_cam, t_cam, R_set, t_set = to_reference_frame(problem.R0, problem.t0, problem.board_R0, problem.board_t0,
                                                    problem.reference)
    used = np.flatnonzero(set_used)
    R_set, t_set = R_set[used], t_set[used]
    object_pts = problem.board.object_points()
    set_slot = np.full(n_sets, -1)
    set_slot[used] = np.arange(len(used))
    c_i, s_i, p_i = np.nonzero(seen)
    rows = _Rows([object_pts[p_i]], [corners[c_i, s_i, p_i]], [c_i], [c_i], [set_slot[s_i]],
                 [_pose_vector(R_set, t_set)])
    closeup_slices = _add_closeups(rows, problem, object_pts, len(used))
    observed = np.bincount(np.concatenate(rows.cam_idx), minlength=n_cam)
    if (observed == 0).any():
        blind = np.flatnonzero(observed == 0).tolist()
        raise CalibrationError(f"camera(s) {blind} saw no board with at least 4 corners: nothing constrains them")
    intr0 = intrinsics_vector(problem.K0, problem.dist0, intrinsics_width(problem.models))
    pose_free = np.ones((n_cam + 1, 6), dtype=bool)
    pose_free[[problem.reference, n_cam]] = False  # the reference defines the world; the last is the close-ups' identity
    cam_pose = np.concatenate([_pose_vector(R_cam, t_cam), np.zeros((1, 6))])
    index = tuple(np.concatenate(i) for i in (rows.cam_idx, rows.pose_idx, rows.board_idx))
    sparse = SparseProblem(np.concatenate(rows.points), np.concatenate(rows.uv), index, intr0, cam_pose,
                           np.concatenate(rows.board_poses), problem.free_intrinsics(intr0.shape[1]), pose_free,
                           models=problem.models, tied=problem.square_pixels)
    return _Layout(sparse, seen, used, set_slot, closeup_slices)


@dataclass
class _Rows:
    points: list
    uv: list
    cam_idx: list
    pose_idx: list
    board_idx: list
    board_poses: list


def _add_closeups(rows: _Rows, problem: BundleProblem, object_pts: np.ndarray, n_board: int) -> dict:
    """The close-up views' rows and board-pose blocks appended to ``rows``; their slices per camera."""
    n_cam, n_pts = problem.n_cameras, problem.corners.shape[2]
    closeup_slices = {}
    for cam, (views, views_R, views_t) in sorted(problem.closeups.items()):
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
        start = sum(len(u) for u in rows.uv)
        rows.points.append(object_pts[q_i])
        rows.uv.append(views[usable[v_i], q_i])
        rows.cam_idx.append(np.full(len(v_i), cam))
        rows.pose_idx.append(np.full(len(v_i), n_cam))  # the identity pose: close-ups are in camera frame
        rows.board_idx.append(n_board + v_i)
        rows.board_poses.append(_pose_vector(views_R[usable], views_t[usable]).reshape(-1, 6))
        closeup_slices[cam] = (start, usable[v_i], q_i, len(views))
        n_board += len(usable)
    return closeup_slices


def _gate(sparse: SparseProblem, x: np.ndarray, n_set_rows: int, n_cam: int, outlier_sigma: float):
    """Noise per group, each row's group, and the inliers of the robust solution ``x``."""
    err = np.linalg.norm(sparse.residuals(x).reshape(-1, 2), axis=1)
    # One noise level per (camera, synchronised sets or close-ups): a noisy camera gated with the
    # others' noise loses its good corners (measured: 60 % of a 1 px camera's among 0.15 px ones).
    group = sparse.index[0] * 2 + (np.arange(len(err)) >= n_set_rows)
    noise = group_noise(err, group, 2 * n_cam)
    inlier = err <= np.maximum(outlier_sigma * noise[group], 0.5)
    # A view left with fewer than 4 inlier corners cannot hold its board pose: drop it whole.
    view = sparse.index[0] * (len(sparse.board_pose) + 1) + sparse.index[2]
    _, view_of = np.unique(view, return_inverse=True)
    inlier &= np.bincount(view_of, weights=inlier)[view_of] >= 4
    return noise, group, inlier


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
