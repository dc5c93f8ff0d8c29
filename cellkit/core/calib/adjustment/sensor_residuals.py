"""The residual rows of the point sensors (depth cameras) in the joint bundle adjustment, and their derivatives.

A measured point p of set s, from sensor k on camera c, is carried into the board frame,
``X = R_s^T (R_c^T (R_k^T (p / scale_k - t_k) - t_c) - t_s)``; its residual is ``n . X - offset`` (mm), minus
its ``gain`` times the sensor's edge offset. `SensorRows` holds every sensor's rows as
`cellkit.core.calib.adjustment.jacobian.SparseProblem` uses them; `cellkit.core.calib.adjustment.board_points`
builds them from `PointSensor` objects and fits the sensors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellkit.core.calib.adjustment.rotations import left_jacobian
from cellkit.core.geometry import rotvec_to_matrix

#: Parameters of one point sensor: rotation vector (3, rad), translation (3, mm), log of the depth scale, and
#: an offset of its edge measurements (mm per unit of their ``bias_gain``).
SENSOR_WIDTH = 8


@dataclass(frozen=True)
class SensorRows:
    """Every point sensor's rows, concatenated, as `cellkit.core.calib.adjustment.jacobian.SparseProblem` uses them.

    ``sensor``, ``pose`` and ``board`` index the sensor parameters, the camera pose and the board pose of
    each row; ``params`` (K, 8) the current sensor parameters and ``free`` (K, 8) which are refined.
    """

    sensor: np.ndarray
    pose: np.ndarray
    board: np.ndarray
    points: np.ndarray
    normal: np.ndarray
    offset: np.ndarray
    params: np.ndarray
    free: np.ndarray
    gain: np.ndarray

    def __len__(self) -> int:
        return len(self.points)

    def take(self, rows: np.ndarray, params: np.ndarray) -> "SensorRows":
        """The rows ``rows`` (bool or int), with parameters ``params``."""
        return SensorRows(self.sensor[rows], self.pose[rows], self.board[rows], self.points[rows], self.normal[rows],
                          self.offset[rows], params, self.free, self.gain[rows])


def board_point_residuals(rows: SensorRows, params: np.ndarray, cam_pose: np.ndarray, board_pose: np.ndarray,
                          with_jacobian: bool = False):
    """Residuals n . X - offset (mm) of sensor rows, optionally with derivatives.

    Parameters
    ----------
    rows : SensorRows
    params : ndarray, shape (K, 8)
        Sensor rotation vectors, translations (mm), log scales, edge offsets.
    cam_pose, board_pose : ndarray, shapes (Q, 6), (B, 6)
        World -> camera and board -> world poses (rotation vector, translation).

    Returns
    -------
    r : ndarray, shape (n,), mm
    d_sensor, d_cam, d_board : ndarray, shapes (n, 8), (n, 6), (n, 6)
        Only with ``with_jacobian``.
    """
    R_k, R_c, R_s = (rotvec_to_matrix(p[:, :3])[i] for p, i in
                     ((params, rows.sensor), (cam_pose, rows.pose), (board_pose, rows.board)))
    t_k, t_c, t_s = params[rows.sensor, 3:6], cam_pose[rows.pose, 3:], board_pose[rows.board, 3:]
    inv_scale = np.exp(-params[rows.sensor, 6])
    unscaled = rows.points * inv_scale[:, None]
    q = unscaled - t_k
    y = np.einsum("nji,nj->ni", R_k, q)  # camera frame
    v = y - t_c
    w = np.einsum("nji,nj->ni", R_c, v)  # world
    u = w - t_s
    X = np.einsum("nji,nj->ni", R_s, u)  # board frame
    r = np.einsum("ni,ni->n", rows.normal, X) - rows.offset - rows.gain * params[rows.sensor, 7]
    if not with_jacobian:
        return r
    # dr/du = (R_s n)^T, dr/dv = (R_c R_s n)^T, dr/dq = (R_k R_c R_s n)^T; a^T [b]_x = (a x b)^T
    g_w = np.einsum("nij,nj->ni", R_s, rows.normal)
    g_y = np.einsum("nij,nj->ni", R_c, g_w)
    g_p = np.einsum("nij,nj->ni", R_k, g_y)
    d_board = np.empty((len(r), 6))
    d_board[:, :3] = np.einsum("ni,nij->nj", np.cross(g_w, u), left_jacobian(board_pose[:, :3])[rows.board])
    d_board[:, 3:] = -g_w
    d_cam = np.empty((len(r), 6))
    d_cam[:, :3] = np.einsum("ni,nij->nj", np.cross(g_y, v), left_jacobian(cam_pose[:, :3])[rows.pose])
    d_cam[:, 3:] = -g_y
    d_sensor = np.empty((len(r), SENSOR_WIDTH))
    d_sensor[:, :3] = np.einsum("ni,nij->nj", np.cross(g_p, q), left_jacobian(params[:, :3])[rows.sensor])
    d_sensor[:, 3:6] = -g_p
    d_sensor[:, 6] = -np.einsum("ni,ni->n", g_p, unscaled)
    d_sensor[:, 7] = -rows.gain
    return r, d_sensor, d_cam, d_board
