"""Bundle-adjustment numerics: projection with analytic derivatives and a Schur-complement LM solver.

The bundle adjustment projects board corners through two rigid transforms,
``x_cam = R_cam (R_board X + t_board) + t_cam``, then the pinhole and distortion model.
Everything here is vectorised over observations: one row per (camera, board pose, corner).
Rotations are rotation vectors; their derivative uses the left Jacobian of SO(3),
``d(R(r) v)/dr = -[R(r) v]_x J_l(r)``. `SparseProblem` lays the parameters out and assembles the
normal equations block by block and eliminates the board poses (the Schur complement the solver in
`cellkit.core.calib.adjustment.solver` steps with; the same reduced system gives the covariance,
`cellkit.core.calib.adjustment.uncertainty.covariance`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse

from cellkit.core.geometry import rotvec_to_matrix
from cellkit.core.calib.adjustment.normal_equations import CHUNK_ROWS, BlockLayout
from cellkit.core.calib.adjustment.rotations import left_jacobian, skew
from cellkit.core.calib.adjustment.sensor_residuals import board_point_residuals
from cellkit.core.lens import COEFFICIENT_NAMES, DEFAULT_MODEL, distort, n_coefficients, require_model

#: Order of the nine intrinsic parameters of one radtan camera (other models: `intrinsic_names`).
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def intrinsic_names(model: str = DEFAULT_MODEL) -> tuple[str, ...]:
    """fx, fy, cx, cy and the coefficient names of ``model`` (the first columns of its intrinsics row)."""
    return ("fx", "fy", "cx", "cy") + COEFFICIENT_NAMES[require_model(model)]


def intrinsics_width(models) -> int:
    """Columns of an intrinsics array holding cameras of ``models``: 4 + the most coefficients (9 for radtan)."""
    return 4 + max(n_coefficients(m) for m in models)


def intrinsics_vector(K: np.ndarray, dist, width: int | None = None) -> np.ndarray:
    """Pack camera matrices (C, 3, 3) and distortions into (C, width): fx, fy, cx, cy, coefficients.

    ``dist`` is a (C, n) array or a sequence of C vectors of each camera's model length; shorter rows
    are padded with zeros (those columns are never free). ``width`` defaults to 4 + the longest.
    """
    K = np.asarray(K, dtype=np.float64)
    rows = [np.asarray(d, dtype=np.float64).ravel() for d in dist]
    width = width or 4 + max(len(d) for d in rows)
    out = np.zeros((len(K), width))
    out[:, :4] = np.stack([K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]], axis=1)
    for c, d in enumerate(rows):
        out[c, 4 : 4 + len(d)] = d
    return out


def intrinsics_matrices(intr: np.ndarray, models=None):
    """Inverse of `intrinsics_vector`: (C, width) -> K (C, 3, 3) (zero skew) and the distortions.

    Without ``models`` (all radtan) the distortions are a (C, 5) array; with them, a (C, n) array when
    every camera has the same model, else a tuple of each camera's (n_c,) vector.
    """
    K = np.zeros((len(intr), 3, 3))
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = intr[:, 0], intr[:, 1], intr[:, 2], intr[:, 3], 1.0
    models = models or (DEFAULT_MODEL,) * len(intr)
    dist = tuple(intr[c, 4 : 4 + n_coefficients(m)].copy() for c, m in enumerate(models))
    return K, (np.stack(dist) if len({len(d) for d in dist}) == 1 else dist)


def project_observations(
    board_points: np.ndarray,
    intr: np.ndarray,
    cam_rotvec: np.ndarray,
    cam_t: np.ndarray,
    board_rotvec: np.ndarray,
    board_t: np.ndarray,
    index: tuple[np.ndarray, np.ndarray, np.ndarray],
    with_jacobian: bool = False,
    models=None,
):
    """Project board corners through a board pose and a camera pose, optionally with derivatives.

    Parameters
    ----------
    board_points : ndarray, shape (N, 3), mm
        Corner coordinates on the board, one row per observation.
    intr : ndarray, shape (C, W)
        fx, fy, cx, cy and the lens coefficients per camera (`intrinsic_names`; zero padded to W).
    cam_rotvec, cam_t : ndarray, shape (Q, 3)
        World -> camera poses (rotation vector, radians; translation, mm).
    board_rotvec, board_t : ndarray, shape (B, 3)
        Board -> world poses.
    index : (camera, camera pose, board pose), each an int ndarray of shape (N,)
        Which intrinsics, camera pose and board pose each observation uses.
    with_jacobian : bool
        Also return the derivatives.
    models : sequence of str, length C, optional
        Lens model of each camera (`cellkit.core.lens`); all radtan by default.

    Returns
    -------
    uv : ndarray, shape (N, 2), pixels
    d_intr : ndarray, shape (N, 2, W)
        Only with ``with_jacobian``: d(u, v)/d(intrinsics).
    d_cam : ndarray, shape (N, 2, 6)
        d(u, v)/d(camera rotvec, camera t).
    d_board : ndarray, shape (N, 2, 6)
        d(u, v)/d(board rotvec, board t).
    """
    cam_i, pose_i, board_i = index
    # Rotations are computed once per pose and gathered: far cheaper than once per observation.
    R_c = rotvec_to_matrix(cam_rotvec)[pose_i]
    R_b = rotvec_to_matrix(board_rotvec)[board_i]
    rotated_b = np.einsum("nij,nj->ni", R_b, board_points)
    world = rotated_b + board_t[board_i]
    rotated_c = np.einsum("nij,nj->ni", R_c, world)
    cam = rotated_c + cam_t[pose_i]
    inv_z = 1.0 / cam[:, 2]
    x = cam[:, 0] * inv_z
    y = cam[:, 1] * inv_z
    xy = np.stack([x, y], axis=1)
    n, width = len(x), intr.shape[1]
    models = models or (DEFAULT_MODEL,) * len(intr)
    xd = np.empty((n, 2))
    if with_jacobian:
        d_xy, d_coef = np.empty((n, 2, 2)), np.zeros((n, 2, width - 4))
    for model in sorted(set(models)):
        rows = np.isin(cam_i, [c for c, m in enumerate(models) if m == model])
        nc = n_coefficients(model)
        got = distort(xy[rows], intr[cam_i[rows], 4 : 4 + nc], model, with_jacobian)
        if with_jacobian:
            xd[rows], d_xy[rows], d_coef[rows, :, :nc] = got
        else:
            xd[rows] = got
    fx, fy = intr[cam_i, 0], intr[cam_i, 1]
    uv = np.stack([fx * xd[:, 0] + intr[cam_i, 2], fy * xd[:, 1] + intr[cam_i, 3]], axis=1)
    if not with_jacobian:
        return uv

    d_intr = np.zeros((n, 2, width))
    d_intr[:, 0, 0] = xd[:, 0]
    d_intr[:, 1, 1] = xd[:, 1]
    d_intr[:, 0, 2] = 1.0
    d_intr[:, 1, 3] = 1.0
    d_intr[:, 0, 4:] = d_coef[:, 0] * fx[:, None]
    d_intr[:, 1, 4:] = d_coef[:, 1] * fy[:, None]

    # d(u, v)/d(camera-frame point) with x = X/Z, y = Y/Z: shape (N, 2, 3).
    d_uv = d_xy * np.stack([fx, fy], axis=1)[:, :, None]
    d_point = np.empty((n, 2, 3))
    d_point[:, :, :2] = d_uv * inv_z[:, None, None]
    d_point[:, :, 2] = -(d_uv[:, :, 0] * x[:, None] + d_uv[:, :, 1] * y[:, None]) * inv_z[:, None]

    d_cam = np.empty((n, 2, 6))
    J_c = left_jacobian(cam_rotvec)[pose_i]
    d_cam[:, :, :3] = -d_point @ skew(rotated_c) @ J_c
    d_cam[:, :, 3:] = d_point
    d_world = d_point @ R_c
    J_b = left_jacobian(board_rotvec)[board_i]
    d_board = np.empty((n, 2, 6))
    d_board[:, :, :3] = -d_world @ skew(rotated_b) @ J_b
    d_board[:, :, 3:] = d_world
    return uv, d_intr, d_cam, d_board


class SparseProblem:
    """Parameter layout, residuals and sparse Jacobian of one bundle-adjustment problem.

    Parameters are laid out as [free intrinsics, free camera poses, board poses (6 each)]. Board poses
    never share an observation's row with each other, so the normal equations have a block-diagonal
    board part that `solve_levenberg_marquardt` eliminates by the Schur complement.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Board coordinates of each observed corner, mm.
    uv : ndarray, shape (N, 2)
        Detected pixels.
    index : (camera, camera pose, board pose) int arrays of shape (N,)
    intr : ndarray, shape (C, W)
        Intrinsics (initial values, and the values of fixed entries), `intrinsics_vector` layout.
    cam_pose, board_pose : ndarray, shapes (Q, 6), (B, 6)
        Rotation vector and translation of each camera pose and board pose.
    intr_free, pose_free : bool ndarray, shapes (C, W), (Q, 6)
        Which intrinsics and camera-pose entries are optimised.
    obs_weight : ndarray, shape (N,), optional
        Prior weight of each observation (1 / its noise variance, up to a common scale); default 1.
    models : sequence of str, length C, optional
        Lens model of each camera; all radtan by default.
    tied : bool ndarray, shape (C,), optional
        Cameras with square pixels: fy is fx (one column; ``intr_free`` must hold fy and free fx).
    """

    def __init__(self, points, uv, index, intr, cam_pose, board_pose, intr_free, pose_free, obs_weight=None,
                 models=None, sensors=None, tied=None):
        self.models = tuple(models or (DEFAULT_MODEL,) * len(intr))
        self.tied = np.zeros(len(intr), dtype=bool) if tied is None else np.asarray(tied, dtype=bool)
        if self.tied.any():
            if (intr_free[self.tied, 1] | ~intr_free[self.tied, 0]).any():
                raise ValueError("a camera with square pixels needs fx free and fy held")
            intr = intr.copy()
            intr[self.tied, 1] = intr[self.tied, 0]
        self.points, self.uv, self.index = points, uv, index
        self.sensors = sensors  # SensorRows (`cellkit.core.calib.adjustment.sensor_residuals`) or None: colour corners only
        n_rows = len(uv) + (0 if sensors is None else len(sensors))
        self.obs_weight = np.ones(n_rows) if obs_weight is None else np.asarray(obs_weight, dtype=np.float64)
        #: Per row, the scale of a soft-L1 loss it keeps in every pass (NaN: the pass's loss); None: none does.
        self.robust_scale = None
        self.intr, self.cam_pose, self.board_pose = intr, cam_pose, board_pose
        self.intr_free, self.pose_free = intr_free, pose_free
        n_i, n_c = int(intr_free.sum()), int(pose_free.sum())
        n_s = 0 if sensors is None else int(sensors.free.sum())
        self.n_global = n_i + n_c + n_s
        intr_col = np.full(intr.shape, -1)
        intr_col[intr_free] = np.arange(n_i)
        intr_col[self.tied, 1] = intr_col[self.tied, 0]  # fy's derivatives add to fx's column (the chain rule)
        pose_col = np.full(cam_pose.shape, -1)
        pose_col[pose_free] = n_i + np.arange(n_c)
        board_col = self.n_global + np.arange(board_pose.size).reshape(board_pose.shape)
        self.intr_col, self.pose_col = intr_col, pose_col  # column of each entry, -1 = fixed
        self.n_params = self.n_global + board_pose.size
        self.n_residuals = 2 * len(uv) + n_rows - len(uv)  # a sensor row is one residual (its second is 0)
        cam_i, pose_i, board_i = index
        cols = np.concatenate([intr_col[cam_i], pose_col[pose_i], board_col[board_i]], axis=1)
        keep = np.repeat((cols >= 0)[:, None, :], 2, axis=1)
        # Block entries are laid out row by row, so the masked values are already in CSR order.
        self._keep = keep
        self._indices = np.broadcast_to(cols[:, None, :], keep.shape)[keep]
        self._indptr = np.concatenate([[0], np.cumsum(keep.sum(axis=2).ravel())])
        if sensors is None:
            self.blocks = BlockLayout(cam_i, pose_i, board_i, intr_col, pose_col, self.n_global, len(board_pose))
            return
        # A sensor's 7 parameters take the place of a camera's intrinsics in its rows' group (sensor, camera
        # pose): the block layout and its Schur complement over the board poses stay as they are.
        self.sensor_col = np.full(sensors.free.shape, -1)
        self.sensor_col[sensors.free] = n_i + n_c + np.arange(n_s)
        padded = np.full((len(sensors.free), intr.shape[1]), -1)
        padded[:, : sensors.free.shape[1]] = self.sensor_col
        self.blocks = BlockLayout(np.concatenate([cam_i, len(intr) + sensors.sensor]),
                                  np.concatenate([pose_i, sensors.pose]), np.concatenate([board_i, sensors.board]),
                                  np.vstack([intr_col, padded]), pose_col, self.n_global, len(board_pose))

    def pack(self) -> np.ndarray:
        """The parameter vector of the current values."""
        if self.sensors is None:
            return np.concatenate([self.intr[self.intr_free], self.cam_pose[self.pose_free], self.board_pose.ravel()])
        return np.concatenate([self.intr[self.intr_free], self.cam_pose[self.pose_free],
                               self.sensors.params[self.sensors.free], self.board_pose.ravel()])

    def unpack(self, x: np.ndarray):
        """(intrinsics (C, 9), camera poses (Q, 6), board poses (B, 6)) from a parameter vector."""
        n_i = int(self.intr_free.sum())
        n_c = n_i + int(self.pose_free.sum())
        intr = self.intr.copy()
        intr[self.intr_free] = x[:n_i]
        intr[self.tied, 1] = intr[self.tied, 0]
        cam_pose = self.cam_pose.copy()
        cam_pose[self.pose_free] = x[n_i:n_c]
        return intr, cam_pose, x[self.n_global :].reshape(self.board_pose.shape)

    def unpack_sensors(self, x: np.ndarray) -> np.ndarray:
        """Sensor parameters (K, 8) from a parameter vector (empty without sensors)."""
        if self.sensors is None:
            return np.zeros((0, 8))
        params = self.sensors.params.copy()
        params[self.sensors.free] = x[self.n_global - int(self.sensors.free.sum()) : self.n_global]
        return params

    def _sensor_terms(self, x: np.ndarray, with_jacobian: bool = False):
        _, cam, board = self.unpack(x)
        return board_point_residuals(self.sensors, self.unpack_sensors(x), cam, board, with_jacobian)

    def project(self, x: np.ndarray, with_jacobian: bool = False):
        intr, cam, board = self.unpack(x)
        return project_observations(
            self.points, intr, cam[:, :3], cam[:, 3:], board[:, :3], board[:, 3:], self.index, with_jacobian,
            self.models,
        )

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Projection minus detection, flattened (2N,); then each sensor row's residual and a 0 (2M,)."""
        corners = (self.project(x) - self.uv).ravel()
        if self.sensors is None:
            return corners
        r = self._sensor_terms(x)
        return np.concatenate([corners, np.stack([r, np.zeros_like(r)], axis=1).ravel()])

    def jacobian(self, x: np.ndarray) -> scipy.sparse.csr_matrix:
        """Analytic d(residuals)/d(parameters), sparse (2N + 2M, n_params)."""
        _, d_intr, d_cam, d_board = self.project(x, with_jacobian=True)
        data = np.concatenate([d_intr, d_cam, d_board], axis=2)[self._keep]
        J = scipy.sparse.csr_matrix((data, self._indices, self._indptr), shape=(2 * len(self.uv), self.n_params))
        if self.tied.any():
            J.sum_duplicates()  # a tied camera's fx and fy entries share a column
        if self.sensors is None:
            return J
        _, d_sensor, d_cam, d_board = self._sensor_terms(x, True)
        rows = self.sensors
        cols = np.concatenate([self.sensor_col[rows.sensor], self.pose_col[rows.pose],
                               self.n_global + 6 * rows.board[:, None] + np.arange(6)], axis=1)
        dense = np.zeros((2 * len(rows), self.n_params))
        values = np.concatenate([d_sensor, d_cam, d_board], axis=1)
        keep = cols >= 0
        r_i = np.repeat(2 * np.arange(len(rows))[:, None], cols.shape[1], axis=1)
        dense[r_i[keep], cols[keep]] = values[keep]
        return scipy.sparse.vstack([J, scipy.sparse.csr_matrix(dense)]).tocsr()

    def normal_equations(self, x: np.ndarray, weights: np.ndarray, chunk_rows: int = CHUNK_ROWS):
        """Weighted Gauss-Newton system in blocks: see `BlockLayout.assemble`.

        Observations are projected and summed ``chunk_rows`` at a time (0: all at once), so the
        temporaries (derivatives, per-observation 15 x 15 products) stay the size of one chunk: the
        peak memory no longer grows with the number of observations.
        """
        intr, cam, board = self.unpack(x)
        n = len(self.uv)
        step = n if chunk_rows <= 0 else int(chunk_rows)
        total = None
        for start in range(0, n, max(step, 1)):
            rows = slice(start, min(start + step, n))
            uv, d_intr, d_cam, d_board = project_observations(
                self.points[rows], intr, cam[:, :3], cam[:, 3:], board[:, :3], board[:, 3:],
                tuple(i[rows] for i in self.index), True, self.models)
            part = self.blocks.assemble(np.concatenate([d_intr, d_cam], axis=2), d_board, uv - self.uv[rows],
                                        weights[rows], rows)
            if total is None:
                total = part
            else:
                for acc, add in zip(total, part):
                    acc += add
        if self.sensors is not None and len(self.sensors):
            for acc, add in zip(total, self._sensor_normal_equations(x, weights)):
                acc += add
        return total

    def _sensor_normal_equations(self, x: np.ndarray, weights: np.ndarray):
        """The sensor rows' blocks: their derivatives sit in the first coordinate of each row, the second is 0."""
        r, d_sensor, d_cam, d_board = self._sensor_terms(x, True)
        n, width, offset = len(r), self.intr.shape[1], len(self.uv)
        A = np.zeros((n, 2, width + 6))
        A[:, 0, : d_sensor.shape[1]] = d_sensor
        A[:, 0, width:] = d_cam
        B = np.zeros((n, 2, 6))
        B[:, 0] = d_board
        e = np.stack([r, np.zeros(n)], axis=1)
        return self.blocks.assemble(A, B, e, weights[offset:], slice(offset, offset + n))

    def subset(self, rows: np.ndarray, x: np.ndarray) -> "SparseProblem":
        """The same problem restricted to rows ``rows`` (bool: corners, then sensor rows), starting from ``x``."""
        intr, cam, board = self.unpack(x)
        corners, sensors = rows[: len(self.uv)], None
        if self.sensors is not None:
            sensors = self.sensors.take(rows[len(self.uv):], self.unpack_sensors(x))
        index = tuple(i[corners] for i in self.index)
        problem = SparseProblem(self.points[corners], self.uv[corners], index, intr, cam, board, self.intr_free,
                                self.pose_free, self.obs_weight[rows], self.models, sensors, self.tied)
        if self.robust_scale is not None:
            problem.robust_scale = self.robust_scale[rows]
        return problem
