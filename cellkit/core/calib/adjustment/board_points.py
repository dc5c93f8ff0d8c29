"""3-D points on the board measured by a sensor rigidly attached to a camera (a depth camera), as residuals of
the joint bundle adjustment.

A point sensor k sits on camera c: ``x_sensor = R_k x_camera + t_k`` (mm), and its measured points are
``scale_k`` times the true ones. A measured point p of set s is carried into the board frame,
``X = R_s^T (R_c^T (R_k^T (p / scale_k - t_k) - t_c) - t_s)``, and constrained to a line or plane of the
board: the residual is ``n . X - offset`` (mm), with n a unit board-frame direction: (0, 0, 1) and offset 0
for a point on the board's plane (ATOM's orthogonal residual), an edge's inward normal and its position
for a point on the board's border (the longitudinal residual). The sensor's parameters are 8 per sensor:
rotation vector, translation, log scale and an optional common offset of its edge rows (``bias_gain``). The board poses stay the only per-set unknowns, so the Schur
complement over them is unchanged (`cellkit.core.calib.adjustment.normal_equations`): a sensor's residuals belong to
the group (sensor, camera pose), its 8 parameters taking the place of a camera's intrinsics.

The rows and their residual with its derivatives are `cellkit.core.calib.adjustment.sensor_residuals`
(below `cellkit.core.calib.adjustment.jacobian`, which evaluates them); this module builds them and fits the sensors.
This module knows no sensor: `cellkit.core.sensors.depth_fit` turns labelled depth views into these rows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cellkit.core.calib.adjustment.jacobian import SparseProblem
from cellkit.core.calib.adjustment.sensor_residuals import SENSOR_WIDTH, SensorRows, board_point_residuals
from cellkit.core.errors import CalibrationError
from cellkit.core.geometry import rotvec_to_matrix


@dataclass(frozen=True)
class PointSensor:
    """A sensor on camera ``camera`` measuring points of the board, and its residual rows.

    Attributes
    ----------
    camera : int
        Index of the camera it is attached to.
    R, t : ndarray, shapes (3, 3) and (3,), mm
        Initial pose x_sensor = R x_camera + t.
    scale : float
        Initial scale: measured = scale x true.
    sets : int ndarray, shape (n,)
        Set of each row.
    points : ndarray, shape (n, 3), mm
        Measured points in the sensor frame.
    normal : ndarray, shape (n, 3)
        Unit board-frame direction of each row's constraint.
    offset : ndarray, shape (n,), mm
        The residual is normal . X_board - offset.
    sigma : ndarray, shape (n,), mm
        A-priori std of each residual (the noise model; each kind's level is then measured).
    kind : int ndarray, shape (n,)
        Residual kind (0 orthogonal, 1 longitudinal, ...): each kind gets its own measured noise level.
    robust_kinds : tuple of int
        Kinds that keep a robust loss in the final pass (biased measurements, e.g. edge pixels).
    bias_gain : ndarray, shape (n,), optional
        Each row's share of one common unknown offset b (residual n . X - offset - bias_gain * b), e.g. an
        edge pixel's footprint for an edge that the sensor sees a fraction of a pixel off; None: no offset.
    fit_scale : bool
        Refine the scale (else it stays at ``scale``).
    name : str
        For messages.
    """

    camera: int
    R: np.ndarray
    t: np.ndarray
    scale: float
    sets: np.ndarray
    points: np.ndarray
    normal: np.ndarray
    offset: np.ndarray
    sigma: np.ndarray
    kind: np.ndarray
    robust_kinds: tuple = (1,)
    bias_gain: np.ndarray | None = None
    fit_scale: bool = True
    name: str = ""

    def require(self, n_cam: int, n_sets: int) -> None:
        """Check shapes and indices; raise CalibrationError naming the sensor."""
        n = len(self.points)
        who = f"point sensor {self.name or self.camera!r}"
        if not 0 <= self.camera < n_cam:
            raise CalibrationError(f"{who}: camera index {self.camera} is out of range for {n_cam} cameras")
        shapes = {"points": (self.points, (n, 3)), "normal": (self.normal, (n, 3)), "offset": (self.offset, (n,)),
                  "sigma": (self.sigma, (n,)), "sets": (self.sets, (n,)), "kind": (self.kind, (n,))}
        if self.bias_gain is not None:
            shapes["bias_gain"] = (self.bias_gain, (n,))
        for key, (value, shape) in shapes.items():
            if np.shape(value) != shape:
                raise CalibrationError(f"{who}: {key} must have shape {shape}, got {np.shape(value)}")
        if n and (np.min(self.sets) < 0 or np.max(self.sets) >= n_sets):
            raise CalibrationError(f"{who}: set indices must lie in 0..{n_sets - 1}")
        if not (np.isfinite(self.points).all() and np.isfinite(self.offset).all() and (np.asarray(self.sigma) > 0).all()):
            raise CalibrationError(f"{who}: points and offsets must be finite and sigma positive")


@dataclass(frozen=True)
class SensorFit:
    """One point sensor after the joint bundle adjustment.

    Attributes
    ----------
    R, t : ndarray, mm
        x_sensor = R x_camera + t.
    scale : float
    std : ndarray, shape (8,)
        1 sigma of rotation vector (deg), t (mm), scale and edge offset (NaN: held or not determined).
    edge_offset : float
        The fitted common offset b of the rows with a ``bias_gain`` (0 when none).
    noise : dict of int -> float
        Measured noise of each residual kind, in units of its a-priori sigma.
    inliers : ndarray of bool, shape (n,)
        Rows kept in the final pass.
    residuals_mm : ndarray, shape (n,)
        Final residual of every row.
    """

    R: np.ndarray
    t: np.ndarray
    scale: float
    std: np.ndarray
    edge_offset: float = 0.0
    noise: dict = field(default_factory=dict)
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    residuals_mm: np.ndarray = field(default_factory=lambda: np.zeros(0))


def sensor_params(R: np.ndarray, t: np.ndarray, scale: float) -> np.ndarray:
    """(8,) parameter vector of a sensor pose and scale (edge offset 0)."""
    from cellkit.core.geometry import matrix_to_rotvec

    return np.concatenate([matrix_to_rotvec(np.asarray(R, float)), np.asarray(t, float), [np.log(scale), 0.0]])


def sensor_rows(sensors, set_slot: np.ndarray, n_cam: int) -> tuple[SensorRows, np.ndarray, np.ndarray, np.ndarray]:
    """Concatenate point sensors' rows for the sets that have a board pose.

    Parameters
    ----------
    sensors : sequence of PointSensor
    set_slot : int ndarray, shape (S,)
        Board-pose slot of each set, -1 where no camera saw the set (its sensor rows are left out).
    n_cam : int

    Returns
    -------
    rows : SensorRows
    used : bool ndarray, shape (sum of rows,)
        Which of each sensor's rows (concatenated) were kept.
    sigma : ndarray, shape (n,), mm
        A-priori std of the kept rows.
    kind : int ndarray, shape (n,)
        Their kind, offset per sensor (sensor k's kind j becomes k * 16 + j).
    """
    for s in sensors:
        s.require(n_cam, len(set_slot))
    used = np.concatenate([set_slot[np.asarray(s.sets, int)] >= 0 for s in sensors])

    def cat(values) -> np.ndarray:
        return np.concatenate([np.asarray(v) for v in values])[used]

    n = [len(s.points) for s in sensors]
    params = np.stack([sensor_params(s.R, s.t, s.scale) for s in sensors])
    free = np.ones((len(sensors), SENSOR_WIDTH), bool)
    free[:, 6] = [s.fit_scale for s in sensors]
    gains = [np.zeros(m) if s.bias_gain is None else np.asarray(s.bias_gain, float) for s, m in zip(sensors, n)]
    free[:, 7] = [bool(np.any(g != 0)) for g in gains]
    rows = SensorRows(cat(np.full(m, k) for k, m in enumerate(n)), cat(np.full(m, s.camera) for s, m in zip(sensors, n)),
                      set_slot[cat(np.asarray(s.sets, int) for s in sensors)],
                      cat(np.reshape(s.points, (-1, 3)) for s in sensors), cat(np.reshape(s.normal, (-1, 3)) for s in sensors),
                      cat(s.offset for s in sensors), params, free, cat(gains))
    kind = cat(np.asarray(s.kind, int) + 16 * k for k, s in enumerate(sensors))
    return rows, used, cat(s.sigma for s in sensors).astype(float), kind


def fit_sensors_alone(rows: SensorRows, sigma: np.ndarray, cam_pose: np.ndarray, board_pose: np.ndarray,
                      f_scale: float = 2.0) -> np.ndarray:
    """Sensor parameters (K, 8) fitted with the camera and board poses held (soft-L1 on residual / sigma):
    the start of the joint pass, and the second-stage estimate that the joint pass is compared with."""
    from scipy.optimize import least_squares

    free = rows.free

    def params_of(q):
        p = rows.params.copy()
        p[free] = q
        return p

    def fun(q):
        return board_point_residuals(rows, params_of(q), cam_pose, board_pose) / sigma

    def jac(q):
        _, d_sensor, _, _ = board_point_residuals(rows, params_of(q), cam_pose, board_pose, True)
        J = np.zeros((len(rows), *free.shape))
        J[np.arange(len(rows)), rows.sensor] = d_sensor
        return J.reshape(len(rows), -1)[:, free.ravel()] / sigma[:, None]

    result = least_squares(fun, rows.params[free], jac=jac, loss="soft_l1", f_scale=f_scale, x_scale="jac", method="trf")
    return params_of(result.x)


def kind_noise(whitened: np.ndarray, kind: np.ndarray) -> dict:
    """Noise of each residual kind in units of its a-priori sigma, from the median absolute residual
    (a Gaussian's is 0.6745 sigma): robust to the outliers the gate then drops."""
    return {int(k): float(np.median(np.abs(whitened[kind == k]))) / 0.6745 for k in np.unique(kind)}


@dataclass(frozen=True)
class JointStart:
    """The joint final pass's problem (corners and sensor rows) and what went into it."""

    problem: object  # SparseProblem with sensors
    inlier: np.ndarray  # (n,) sensor rows kept
    level: np.ndarray  # (n,) measured noise of each row's kind, in units of its sigma
    used: np.ndarray
    sigma: np.ndarray
    kind: np.ndarray


def _gate(rows: SensorRows, sigma, kind, cam, board, outlier_sigma: float):
    whitened = board_point_residuals(rows, rows.params, cam, board) / sigma
    noise = kind_noise(whitened, kind)
    level = np.array([noise[int(k)] for k in kind]) if len(kind) else np.zeros(0)
    return noise, level, np.abs(whitened) <= outlier_sigma * level


def joint_sensor_problem(problem, x, sensors, set_slot, n_cam: int, noise: np.ndarray, group: np.ndarray,
                         outlier_sigma: float) -> JointStart:
    """The colour problem (`SparseProblem`, weights set) at ``x`` with the point sensors' rows added.

    The sensors start from a fit with the camera and board poses held (`fit_sensors_alone`); each residual
    kind's noise is measured there and its rows beyond ``outlier_sigma`` times it are gated. Weights are
    1 / (measured sigma)^2 on the corners' scale (`cellkit.core.calib.adjustment.noise.noise_weights` divides the
    corners' 1 / sigma_px^2 by the geometric mean G over the camera groups; the sensor rows' 1 / sigma_mm^2
    by the same G), so that a corner and a depth point count by their own noise. The robust kinds keep a
    soft-L1 loss whose knee is at twice their noise.
    """
    rows, used, sigma, kind = sensor_rows(sensors, set_slot, n_cam)
    intr, cam, board = problem.unpack(x)
    rows = rows.take(slice(None), fit_sensors_alone(rows, sigma, cam, board))
    _, level, inlier = _gate(rows, sigma, kind, cam, board, outlier_sigma)
    corner_weight = 1.0 / np.maximum(noise**2, 1e-12)
    G = float(np.exp(np.mean(np.log(corner_weight[np.unique(group)]))))
    weight = 1.0 / (np.maximum(level * sigma, 1e-9) ** 2 * G)
    robust = np.isin(kind % 16, [k for s in sensors for k in s.robust_kinds])
    joint = SparseProblem(problem.points, problem.uv, problem.index, intr, cam, board, problem.intr_free,
                          problem.pose_free, np.concatenate([problem.obs_weight, weight]), problem.models, rows,
                          problem.tied)
    if robust.any():
        joint.robust_scale = np.concatenate([np.full(len(problem.uv), np.nan),
                                             np.where(robust, 2.0 / np.sqrt(G), np.nan)])
    return JointStart(joint, inlier, level, used, sigma, kind)


def _std_from(cov_block: np.ndarray, scale: float) -> np.ndarray:
    s = np.sqrt(np.clip(np.diag(cov_block), 0.0, None))
    s[:3] = np.degrees(s[:3])
    s[6] *= scale
    return s


def sensor_fits(sensors, set_slot, n_cam: int, final_problem, x, cov: np.ndarray, joint: JointStart | None,
                outlier_sigma: float) -> tuple[SensorFit, ...]:
    """Each sensor's `SensorFit` after the final pass: from the joint problem, or (``joint`` None) fitted now
    with the final pass's camera and board poses held (the second stage)."""
    intr, cam, board = final_problem.unpack(x)
    if joint is not None:
        rows, used, sigma, kind = sensor_rows(sensors, set_slot, n_cam)
        rows = rows.take(slice(None), final_problem.unpack_sensors(x))
        noise = {int(k): float(joint.level[kind == k][0]) for k in np.unique(kind)}
        inlier = joint.inlier
        cols = final_problem.sensor_col
        full_cov = np.full((len(sensors) * SENSOR_WIDTH,) * 2, np.nan)
        flat = cols.ravel()
        ok = flat >= 0
        full_cov[np.ix_(np.flatnonzero(ok), np.flatnonzero(ok))] = cov[np.ix_(flat[ok], flat[ok])]
    else:
        rows, used, sigma, kind = sensor_rows(sensors, set_slot, n_cam)
        rows = rows.take(slice(None), fit_sensors_alone(rows, sigma, cam, board))
        noise, level, inlier = _gate(rows, sigma, kind, cam, board, outlier_sigma)
        full_cov = _second_stage_cov(rows, sigma * level, inlier, cam, board)
    r = board_point_residuals(rows, rows.params, cam, board)
    fits, start = [], 0
    for k, s in enumerate(sensors):
        n = len(s.points)
        mine = np.flatnonzero(rows.sensor == k)
        keep = np.zeros(n, bool)
        residuals = np.full(n, np.nan)
        where = np.flatnonzero(used[start : start + n])
        keep[where], residuals[where] = inlier[mine], r[mine]
        p = rows.params[k]
        block = full_cov[SENSOR_WIDTH * k : SENSOR_WIDTH * (k + 1), SENSOR_WIDTH * k : SENSOR_WIDTH * (k + 1)]
        fits.append(SensorFit(rotvec_to_matrix(p[:3]), p[3:6].copy(), float(np.exp(p[6])), _std_from(block, np.exp(p[6])),
                              float(p[7]), {j - 16 * k: v for j, v in noise.items() if j // 16 == k}, keep, residuals))
        start += n
    return tuple(fits)


def _second_stage_cov(rows: SensorRows, sigma: np.ndarray, inlier: np.ndarray, cam, board) -> np.ndarray:
    """Covariance of the sensor parameters alone (poses held), rows whitened by their measured noise."""
    _, d_sensor, _, _ = board_point_residuals(rows, rows.params, cam, board, True)
    K = len(rows.free)
    J = np.zeros((len(rows), K, SENSOR_WIDTH))
    J[np.arange(len(rows)), rows.sensor] = d_sensor / sigma[:, None]
    J = J[inlier].reshape(int(inlier.sum()), -1)
    free = rows.free.ravel()
    cov = np.full((K * SENSOR_WIDTH,) * 2, np.nan)
    try:
        cov[np.ix_(free, free)] = np.linalg.inv(J[:, free].T @ J[:, free])
    except np.linalg.LinAlgError:
        pass
    return cov
