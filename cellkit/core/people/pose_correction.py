"""A small pose correction of one camera, fitted to joints other cameras placed: the drift check's model.

The correction acts in the camera's frame, ``x' = exp([w]x) x + tau`` for a point ``x = R X + t`` of the
calibration, so the corrected pose is ``R' = exp([w]x) R``, ``t' = exp([w]x) t + tau``. Residuals are
measured in undistorted pixels (the calibration's K, distortion removed from the detections once), where
the model is a pinhole and its Jacobian is short.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from cellkit.core.geometry import rotation_angle_deg, rotvec_to_matrix

#: Iteratively reweighted robust loss of the correction fits: Cauchy at this many robust sigmas.
CAUCHY_SIGMAS = 3.0


def _skew(v: np.ndarray) -> np.ndarray:
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([z, -w, y, w, z, -x, -y, x, z], axis=-1).reshape(v.shape[:-1] + (3, 3))


def project_pinhole(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Undistorted pixels (..., 2) of camera-frame points (..., 3) mm; NaN at or behind the camera."""
    z = points_cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(z > 1e-9, points_cam[..., 0] / z, np.nan)
        y = np.where(z > 1e-9, points_cam[..., 1] / z, np.nan)
    return np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=-1)


def correction_jacobian(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """d(pixel)/d(w, tau) at the zero correction, shape (..., 2, 6), px per rad and px per mm.

    Parameters
    ----------
    points_cam : ndarray (..., 3), mm, in the camera's frame
    K : ndarray (3, 3)
    """
    x, y, z = points_cam[..., 0], points_cam[..., 1], points_cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        iz = 1.0 / z
    zero = np.zeros_like(z)
    d_pi = np.stack([K[0, 0] * iz, K[0, 1] * iz, -(K[0, 0] * x + K[0, 1] * y) * iz * iz,
                     zero, K[1, 1] * iz, -K[1, 1] * y * iz * iz], axis=-1).reshape(z.shape + (2, 3))
    d_point = np.concatenate([-_skew(points_cam), np.broadcast_to(np.eye(3), points_cam.shape + (3,))], axis=-1)
    return d_pi @ d_point


def corrected_points(points_cam: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Camera-frame points (..., 3) under correction ``delta`` = (w rad (3), tau mm (3))."""
    return points_cam @ rotvec_to_matrix(delta[:3]).T + delta[3:]


def compose_corrections(step: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """The correction ``step`` applied after ``delta`` (both (6,) = w rad, tau mm)."""
    R_step = rotvec_to_matrix(step[:3])
    R = R_step @ rotvec_to_matrix(delta[:3])
    return np.concatenate([cv2.Rodrigues(R)[0].ravel(), R_step @ delta[3:] + step[3:]])


def corrected_camera(camera, delta: np.ndarray):
    """``camera`` (a CameraModel) with correction ``delta`` (6,) applied to its pose."""
    dR = rotvec_to_matrix(np.asarray(delta[:3], dtype=np.float64))
    return replace(camera, R=dR @ camera.R, t=dR @ camera.t + np.asarray(delta[3:], dtype=np.float64))


def correction_size(camera, delta: np.ndarray, reference: np.ndarray | None = None) -> tuple[float, float]:
    """(rotation deg, move of the camera centre mm) from ``camera`` corrected by ``reference`` (6,; default
    none) to ``camera`` corrected by ``delta`` (6,)."""
    before = camera if reference is None else corrected_camera(camera, reference)
    after = corrected_camera(camera, delta)
    return float(rotation_angle_deg(after.R, before.R)), float(np.linalg.norm(after.center - before.center))


@dataclass(frozen=True)
class CorrectionFit:
    """A robust fit of one camera's pose correction.

    Parameters
    ----------
    delta : ndarray (6,)
        w (rad, axis-angle in the camera frame) and tau (mm).
    covariance : ndarray (6, 6)
        Sandwich covariance (zero rows and columns for what ``dof`` left out) with frames as independent units (joints of a frame share the errors of the
        other cameras' triangulation, so they are not independent).
    statistic : float
        ``delta^T covariance^-1 delta``: chi-square with 6 degrees of freedom for a camera that did not move
        (as far as frames are independent).
    shift_px : float
        Weighted RMS displacement of the observations the correction causes, px.
    sigma_px : float
        Robust residual scale per coordinate after the fit, px.
    n_frames, n_points : int
    """

    delta: np.ndarray
    covariance: np.ndarray
    statistic: float
    shift_px: float
    sigma_px: float
    n_frames: int
    n_points: int


def frame_normal_equations(A: np.ndarray, r: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame normal equations of weighted linear least squares ``A delta ~ r``.

    Parameters
    ----------
    A : ndarray (F, J, 2, 6)
    r : ndarray (F, J, 2), px
    w : ndarray (F, J)

    Returns
    -------
    H : ndarray (F, 6, 6)
        sum over the frame's joints of w A^T A.
    g : ndarray (F, 6)
        sum of w A^T r.
    """
    F = A.shape[0]
    flat = A.reshape(F, -1, A.shape[-1])
    weighted = flat * np.repeat(w, 2, axis=1)[..., None]
    return weighted.transpose(0, 2, 1) @ flat, (weighted.transpose(0, 2, 1) @ r.reshape(F, -1, 1))[..., 0]


def robust_sigma(residuals: np.ndarray) -> float:
    """Per-coordinate scale of 2-D residuals (N, 2) from the median residual length (Rayleigh), px."""
    lengths = np.linalg.norm(residuals, axis=-1)
    lengths = lengths[np.isfinite(lengths)]
    return float(np.median(lengths) / 1.1774) if lengths.size else float("nan")


def fit_correction(points_cam: np.ndarray, observed: np.ndarray, weights: np.ndarray, K: np.ndarray,
                   iterations: int = 6, sigma_floor_px: float = 1.0, dof: int = 6) -> CorrectionFit | None:
    """Fit the pose correction that brings joints placed by other cameras onto this camera's detections.

    Parameters
    ----------
    points_cam : ndarray (F, J, 3), mm
        Joints triangulated without this camera, in its calibrated frame; NaN = not placed.
    observed : ndarray (F, J, 2), undistorted px
        This camera's detections; NaN = not seen.
    weights : ndarray (F, J)
        Confidence of each detection (0 = unused).
    K : ndarray (3, 3)
    iterations : int
        Gauss-Newton steps, each reweighting with a Cauchy loss at `CAUCHY_SIGMAS` robust sigmas.
    sigma_floor_px : float
        Smallest robust sigma, px (noise-free data would otherwise weigh by rounding).
    dof : {6, 3}
        6: rotation and translation; 3: rotation only (tau = 0), for a camera so far from the joints that
        the two cannot be told apart.

    Returns
    -------
    CorrectionFit or None
        None when fewer than 2 frames or 12 joints are usable.
    """
    ok = np.isfinite(points_cam).all(-1) & np.isfinite(observed).all(-1) & (weights > 0)
    frames = np.flatnonzero(ok.any(axis=1))
    if len(frames) < 2 or ok.sum() < 12:
        return None
    P, uv, w0, ok = points_cam[frames], observed[frames], weights[frames], ok[frames]
    P = np.where(ok[..., None], P, 1.0)
    uv = np.where(ok[..., None], uv, 0.0)
    w0 = np.where(ok, w0, 0.0)
    delta = np.zeros(6)
    for _ in range(iterations):
        Pc = corrected_points(P, delta)
        r = np.where(ok[..., None], uv - project_pinhole(Pc, K), 0.0)
        sigma = max(robust_sigma(r[ok]), sigma_floor_px)
        w = w0 / (1.0 + np.sum(r * r, -1) / (CAUCHY_SIGMAS * sigma) ** 2)
        A = correction_jacobian(Pc, K)[..., :dof]
        H_f, g_f = frame_normal_equations(A, r, w)
        H = H_f.sum(0) + 1e-9 * np.eye(dof)
        step = np.r_[np.linalg.solve(H, g_f.sum(0)), np.zeros(6 - dof)]
        delta = compose_corrections(step, delta)
        if np.linalg.norm(step[:3]) < 1e-7 and np.linalg.norm(step[3:]) < 1e-4:
            break
    Pc = corrected_points(P, delta)
    r = np.where(ok[..., None], uv - project_pinhole(Pc, K), 0.0)
    A = correction_jacobian(Pc, K)[..., :dof]
    H_f, _ = frame_normal_equations(A, r, w)
    H_inv = np.linalg.inv(H_f.sum(0) + 1e-9 * np.eye(dof))
    n = len(frames)
    # scores at the zero correction, frame by frame: their spread is the noise of the estimate
    A0 = correction_jacobian(P, K)
    r0 = np.where(ok[..., None], uv - project_pinhole(P, K), 0.0)
    shift = A0 @ delta
    _, scores = frame_normal_equations(A0[..., :dof], r0 - shift, w)
    meat = scores.T @ scores * n / max(n - 1, 1)
    cov = np.zeros((6, 6))
    cov[:dof, :dof] = H_inv @ meat @ H_inv
    shift_px = float(np.sqrt(np.sum(w * np.sum(shift * shift, -1)) / max(np.sum(w), 1e-12)))
    try:
        statistic = float(delta[:dof] @ np.linalg.solve(cov[:dof, :dof], delta[:dof]))
    except np.linalg.LinAlgError:
        statistic = float("nan")
    return CorrectionFit(delta, cov, statistic, shift_px, max(robust_sigma(r[ok]), 0.0), n, int(ok.sum()))
