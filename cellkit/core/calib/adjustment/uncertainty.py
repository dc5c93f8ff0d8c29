"""Calibration uncertainty: per-camera standard deviations from the covariance, and warnings.

A low reprojection RMS does not mean a well-determined camera: with boards that all face a camera
squarely, focal length trades off against board distance almost freely (tracker issue 12: 25 boards
within 1 deg of fronto-parallel gave fx 3059 px for a true 900 at 0.265 px RMS). The covariance of
the bundle adjustment says so; `uncertainty_warnings` turns it, and the orientation spread of each
camera's views, into messages naming the camera.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cellkit.core.calib.calibration import CameraModel, CameraStd
from cellkit.core.calib.adjustment.jacobian import SparseProblem
from cellkit.core.calib.adjustment.rotations import left_jacobian, skew
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.core.lens import DEFAULT_MODEL, n_coefficients

#: Relative focal-length std (the larger of fx, fy) above which a camera gets a warning.
FOCAL_STD_LIMIT = 0.01
#: A camera whose views' orientation spread (`tilt_spread_deg`, deg) is below this gets a warning.
TILT_SPREAD_MIN_DEG = 10.0


def covariance(problem: SparseProblem, x: np.ndarray, n_fitted: int | None = None) -> tuple[np.ndarray, float]:
    """Covariance of the global parameters (free intrinsics, free camera poses) at a least-squares solution.

    ``sigma^2 S^-1``, with S the reduced normal matrix J^T W J after eliminating the board poses (its
    inverse is the global block of the full inverse) and the residual variance
    ``sigma^2 = sum_i w_i |e_i|^2 / (n_residuals - n_params)``. The gauge is the problem's: parameters
    it holds fixed (the reference camera's pose) have no column. Only meaningful for the plain
    least-squares loss at a converged solution.

    Parameters
    ----------
    problem : SparseProblem
        Weights are ``problem.obs_weight`` (1 / noise variance up to the common scale sigma^2).
    x : ndarray, shape (n_params,)
    n_fitted : int, optional
        Parameters the solution was fitted with, for the residual variance's degrees of freedom: fewer
        than ``problem.n_params`` when the covariance also spans entries the fit held
        (`cellkit.core.calib.adjustment.problem.BundleProblem.uncertain_intrinsics`). Default: all of them.

    Returns
    -------
    cov : ndarray, shape (n_global, n_global)
        In px^2, px * rad, mm^2 ... as the parameters; ``inf`` on the diagonal of parameters the
        data do not determine (a singular or indefinite reduced matrix).
    sigma2 : float
        Residual variance per coordinate, px^2 (NaN with no redundancy).
    """
    w = problem.obs_weight
    parts = problem.normal_equations(x, w)
    S = problem.blocks.reduced(parts, 0.0)[0]
    e = problem.residuals(x).reshape(-1, 2)
    dof = problem.n_residuals - (problem.n_params if n_fitted is None else n_fitted)
    sigma2 = float(np.sum(w * np.sum(e * e, axis=1)) / dof) if dof > 0 else float("nan")
    diag = np.diag(S).copy()
    # Jacobi scaling before inverting: columns differ by orders of magnitude (px per mm vs px per rad).
    scale = 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0))
    try:
        inv = np.linalg.inv(S * scale[:, None] * scale[None, :]) * scale[:, None] * scale[None, :]
    except np.linalg.LinAlgError:
        inv = np.full_like(S, np.inf)
    cov = sigma2 * inv
    undetermined = (diag <= 0) | ~(np.diag(inv) > 0)
    cov[undetermined, :] = np.inf
    cov[:, undetermined] = np.inf
    return cov, sigma2


def camera_std(cov: np.ndarray, intr_col: np.ndarray, pose_col: np.ndarray,
               cam_pose: np.ndarray, models=None) -> tuple[CameraStd, ...]:
    """Standard deviations of each camera's intrinsics and pose from the global covariance.

    Parameters
    ----------
    cov : ndarray, shape (G, G)
        Covariance of the free global parameters (`covariance`).
    intr_col : int ndarray, shape (C, W)
        Column of each intrinsic in ``cov`` (`intrinsic_names` order of the camera's model), -1 where
        held fixed.
    pose_col : int ndarray, shape (C, 6)
        Column of each camera's rotation vector (rad) and translation (mm), -1 where fixed.
    cam_pose : ndarray, shape (C, 6)
        The camera poses (world -> camera rotation vector and t) at the solution.
    models : sequence of str, optional
        Lens model per camera (all radtan by default): ``dist`` gets one std per coefficient.

    Returns
    -------
    tuple of CameraStd, one per camera
        Fixed intrinsics are NaN; a fixed pose (the reference camera, which defines the world) is 0.
    """
    out = []
    models = models or (DEFAULT_MODEL,) * len(intr_col)
    for c in range(len(intr_col)):
        cols = intr_col[c]
        # (a problem with every global parameter held has an empty covariance: all its entries are NaN)
        var = np.where(cols >= 0, np.append(np.diag(cov), np.nan)[np.where(cols >= 0, cols, len(cov))], np.nan)
        intr_std = np.sqrt(var)
        rot = trans = centre = np.zeros(3)
        if (pose_col[c] >= 0).all():
            rot, trans, centre = _pose_std(cov[np.ix_(pose_col[c], pose_col[c])], cam_pose[c])
        n = 4 + n_coefficients(models[c])
        out.append(CameraStd(*map(float, intr_std[:4]), dist=tuple(map(float, intr_std[4:n])),
                             rotation_deg=tuple(map(float, rot)), translation_mm=tuple(map(float, trans)),
                             center_mm=tuple(map(float, centre))))
    return tuple(out)


def widened_by_step(stds: Sequence[CameraStd], step: np.ndarray, intr_col: np.ndarray, pose_col: np.ndarray,
                    cam_pose: np.ndarray) -> tuple[CameraStd, ...]:
    """Each camera's 1 sigma widened by a parameter shift: ``sqrt(std^2 + shift^2)`` per reported quantity.

    The expected squared error of an estimate that lies ``shift`` from the maximum-likelihood one is the latter's
    variance plus the shift's square (as `cellkit.core.calib.rig.evidence.widened_std` for a simpler model).

    Parameters
    ----------
    stds : sequence of CameraStd, one per camera
        `camera_std` of the covariance.
    step : ndarray, shape (G,)
        The shift of the global parameters (`cellkit.core.calib.adjustment.bundle._shift_when_freed`).
    intr_col, pose_col, cam_pose : ndarray
        As for `camera_std`: (C, W) and (C, 6) columns (-1 held), (C, 6) poses at the solution.

    Returns
    -------
    tuple of CameraStd
        Held entries stay NaN, the reference camera's pose 0.
    """
    padded = np.append(step, 0.0)
    out = []
    for c, s in enumerate(stds):
        d = padded[np.where(intr_col[c] >= 0, intr_col[c], len(step))]
        rot = trans = centre = np.zeros(3)
        if (pose_col[c] >= 0).all():
            dp = step[pose_col[c]]
            r, t = cam_pose[c, :3], cam_pose[c, 3:]
            R, J = rotvec_to_matrix(r), left_jacobian(r)
            rot, trans = np.degrees(J @ dp[:3]), dp[3:]
            centre = np.hstack([-R.T @ skew(t) @ J, -R.T]) @ dp  # centre = -R^T t, as in `_pose_std`
        wide = lambda std, shift: tuple(map(float, np.hypot(std, np.asarray(shift)[: len(std)])))  # noqa: E731
        out.append(CameraStd(*wide((s.fx, s.fy, s.cx, s.cy), d[:4]), dist=wide(s.dist, d[4:]),
                             rotation_deg=wide(s.rotation_deg, rot), translation_mm=wide(s.translation_mm, trans),
                             center_mm=wide(s.center_mm, centre)))
    return tuple(out)


def _pose_std(cov6: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rotation about the camera axes deg, t mm, camera centre mm) std from a (6, 6) pose covariance."""
    if not np.isfinite(np.diag(cov6)).all():
        inf = np.full(3, np.inf)
        return inf, inf, inf
    r, t = pose[:3], pose[3:]
    J = left_jacobian(r)
    R = rotvec_to_matrix(r)
    # Rotation error as a left perturbation exp([d]) R: d is about the camera's own axes.
    rot = np.degrees(np.sqrt(np.diag(J @ cov6[:3, :3] @ J.T)))
    # centre = -R^T t: d(centre) = -R^T [t]_x d - R^T dt
    A = np.hstack([-R.T @ skew(t) @ J, -R.T])
    centre = np.sqrt(np.diag(A @ cov6 @ A.T))
    return rot, np.sqrt(np.diag(cov6[3:, 3:])), centre


def tilt_spread_deg(board_R: np.ndarray) -> float:
    """Width of the spread of board-plane orientations over one camera's views.

    Parallel board planes, however tilted, are the degenerate configuration of plane-based
    calibration (Zhang): they share one vanishing line, so focal length is not separable from board
    distance. The spread of the plane normals measures that directly (the tilt towards the camera
    alone would miss boards all turned the same way). The width is twice the RMS angle of the
    normals from their mean direction (about the full range for an even spread): a maximum over
    pairs would be ruled by pose noise, which reaches degrees for small, distant boards.

    Parameters
    ----------
    board_R : ndarray, shape (V, 3, 3)
        Board -> camera rotations of the views (rows with NaN are ignored).

    Returns
    -------
    float
        Degrees; NaN with fewer than two views.
    """
    normals = np.asarray(board_R, dtype=np.float64)[..., 2]
    normals = normals[np.isfinite(normals).all(axis=1)]
    if len(normals) < 2:
        return float("nan")
    mean = normals.mean(axis=0)
    mean /= np.linalg.norm(mean)
    angle = np.arccos(np.clip(normals @ mean, -1.0, 1.0))
    return float(np.degrees(2.0 * np.sqrt(np.mean(angle * angle))))


def uncertainty_warnings(
    cameras: Sequence[CameraModel],
    spread_deg: Sequence[float],
    *,
    focal_limit: float = FOCAL_STD_LIMIT,
    spread_min_deg: float = TILT_SPREAD_MIN_DEG,
) -> list[dict]:
    """Warnings for cameras with a poorly determined focal length or views that lack tilt diversity.

    Parameters
    ----------
    cameras : sequence of CameraModel
        With ``std`` where the refinement computed one (None skips the focal check).
    spread_deg : sequence of float, one per camera
        `tilt_spread_deg` of the views its intrinsics rest on; NaN skips the check (e.g. for
        intrinsics held at factory values).
    focal_limit : float
        Relative focal std that is too large.
    spread_min_deg : float
        Orientation spread below which the views are called near-parallel.

    Returns
    -------
    list of dict
        ``{"camera": name, "kind": "focal_std" | "tilt_diversity", "message": str}``.
    """
    out = []
    for cam, spread in zip(cameras, spread_deg):
        if cam.std is not None:
            rel = cam.std.focal_relative(cam.K)
            if rel > focal_limit:  # NaN (focal held fixed) compares False
                what = ("is not determined by the views" if not np.isfinite(rel) else
                        f"is poorly determined: fx {cam.K[0, 0]:.1f} +- {cam.std.fx:.1f} px, "
                        f"fy {cam.K[1, 1]:.1f} +- {cam.std.fy:.1f} px ({100 * rel:.1f} % at 1 sigma, "
                        f"limit {100 * focal_limit:g} %)")
                out.append({"camera": cam.name, "kind": "focal_std",
                            "message": f"camera {cam.name}: focal length {what}; add views of the board "
                                       "tilted 20-45 deg in different directions, across the image"})
        if spread < spread_min_deg:
            out.append({"camera": cam.name, "kind": "tilt_diversity",
                        "message": f"camera {cam.name}: its board views span only {spread:.1f} deg of "
                                   f"orientation (less than {spread_min_deg:g} deg): near-parallel boards "
                                   "cannot separate focal length from board distance; tilt the board "
                                   "(20-45 deg, towards different sides)"})
    return out
