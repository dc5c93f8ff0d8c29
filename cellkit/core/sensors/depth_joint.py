"""The depth camera of an RGB-D camera in the joint bundle adjustment: ATOM's depth residuals as point-sensor rows
(`cellkit.core.calib.adjustment.board_points`), so that the board poses feel the colour corners and the depth points at once.

Why a joint fit came out worse than the second stage (`cellkit.core.sensors.depth_fit`) at first, and what fixed it
(``python benchmarks/depth.py --seeds 3``): not the weights (each residual kind is weighted by its own measured
noise on the corners' scale), but a bias of the limit points. A contour pixel was assumed to sit half a footprint
inside the board's edge; holes on the board's side of its edge move a fifth of them one pixel further in, so the
board looks smaller in depth. With the board poses held the plane points resist that; with them free, the board
poses give way and the depth scale and the translation along the axis take up the bias (scale error 0.06 %,
0.7 mm). One more unknown per camera, where the contour pixels sit against the edge (``edge_offset``, in
footprints), removes it: fitted 0.10-0.13 footprint here.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.adjustment.board_points import PointSensor
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.sensors.depth_fit import _to_board
from cellkit.core.sensors.depth_label import DepthLabel, DepthNoise, border_rectangle


def depth_point_sensor(camera: int, labels: Sequence[DepthLabel], sets: Sequence[int], board_R: np.ndarray,
                       board_t: np.ndarray, board: Board, margin_mm: float, depth: CameraModel, scale: float = 1.0,
                       noise: DepthNoise = DepthNoise(), *, fit_scale: bool = True, longitudinal: bool = True,
                       edge_offset: bool = True, name: str = "") -> PointSensor:
    """ATOM's depth residuals of one RGB-D camera as rows of the joint bundle adjustment.

    Orthogonal rows: each plane point's board-frame z, a-priori sigma the depth noise at its depth.
    Longitudinal rows: each limit point's signed distance to the nearest edge of the board's physical border
    (inside positive) less half its pixel's footprint on the board, a-priori sigma that footprint; which edge
    and the footprint are taken once, under the given poses. The longitudinal kind keeps a robust loss in the
    joint pass: holes at the board's edges move contour pixels inwards, a bias no weight removes.

    Parameters
    ----------
    camera : int
        Index of the colour camera in the bundle adjustment.
    labels : sequence of DepthLabel
    sets : sequence of int
        The set of each labelled view.
    board_R, board_t : ndarray, shapes (n, 3, 3), (n, 3)
        Board -> colour camera poses of the views (to pick edges and footprints).
    board : Board
    margin_mm : float
    depth : CameraModel
        Depth intrinsics and the starting x_depth = R x_colour + t.
    scale : float
        Starting depth scale.
    noise : DepthNoise
    fit_scale, longitudinal : bool
        Refine the scale; use the limit points.
    edge_offset : bool
        Fit where the contour pixels sit against the edge (one offset per camera, in footprints, beyond the half
        footprint) rather than assuming it.
    name : str

    Returns
    -------
    PointSensor
    """
    rect = border_rectangle(board, margin_mm)
    focal = float(np.sqrt(depth.K[0, 0] * depth.K[1, 1]))
    parts = []
    for label, set_index, R_b, t_b in zip(labels, sets, board_R, board_t):
        plane = label.plane_points
        parts.append((plane, np.tile([0.0, 0.0, 1.0], (len(plane), 1)), np.zeros(len(plane)),
                      noise.sigma_mm(plane[:, 2]), np.zeros(len(plane), int), set_index))
        if not longitudinal or not len(label.limit_points):
            continue
        limit = label.limit_points
        xy = _to_board(limit, depth.R, depth.t, scale, R_b, t_b)[:, :2]
        cosine = np.abs(limit @ (depth.R @ R_b[:, 2])) / np.linalg.norm(limit, axis=1)
        footprint = limit[:, 2] / focal / np.maximum(cosine, 0.2)
        x0, y0, x1, y1 = rect
        inside = np.stack([xy[:, 0] - x0, x1 - xy[:, 0], xy[:, 1] - y0, y1 - xy[:, 1]], axis=1)
        edge = np.argmin(inside, axis=1)
        normals = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
        positions = np.array([x0, -x1, y0, -y1])  # n . X at the edge
        parts.append((limit, normals[edge], positions[edge] + 0.5 * footprint, footprint, np.ones(len(limit), int),
                      set_index))
    cat = lambda i: np.concatenate([p[i] for p in parts])  # noqa: E731
    kind = cat(4)
    gain = np.where(kind == 1, cat(3), 0.0) if edge_offset and longitudinal else None
    return PointSensor(camera, np.asarray(depth.R, float), np.asarray(depth.t, float), float(scale),
                       np.concatenate([np.full(len(p[0]), p[5]) for p in parts]), cat(0), cat(1), cat(2), cat(3), kind,
                       robust_kinds=(1,), bias_gain=gain, fit_scale=fit_scale, name=name or depth.name)


#: How the depth camera is fitted: jointly with the board poses (default) or with the colour board poses held.
DEPTH_PASSES = ("joint", "second_stage")


@dataclasses.dataclass(frozen=True)
class JointDepthFit:
    """One RGB-D camera from `fit_depth_joint`.

    Attributes
    ----------
    R, t : ndarray, mm
        x_depth = R x_colour + t.
    scale : float
    std : ndarray, shape (7,)
        1 sigma of rotation vector (deg), t (mm) and scale.
    edge_offset : float
        Where the contour pixels sit, in footprints beyond the half footprint assumed.
    board_R, board_t : ndarray, shapes (n, 3, 3), (n, 3)
        The board -> colour poses of the views after the fit (the start's with ``sensor_pass="second_stage"``
        refined by the corners alone).
    noise : dict
        Measured noise of the orthogonal (0) and longitudinal (1) rows in units of their a-priori sigma.
    """

    R: np.ndarray
    t: np.ndarray
    scale: float
    std: np.ndarray
    edge_offset: float
    board_R: np.ndarray
    board_t: np.ndarray
    noise: dict


def fit_depth_joint(labels: Sequence[DepthLabel], corners: np.ndarray, board_R: np.ndarray, board_t: np.ndarray,
                    board: Board, margin_mm: float, colour: CameraModel, depth: CameraModel, scale: float = 1.0,
                    noise: DepthNoise = DepthNoise(), *, fit_scale: bool = True,
                    sensor_pass: str = "joint") -> JointDepthFit:
    """Fit one RGB-D camera's depth extrinsics and scale with its board poses free, against its colour corners.

    A bundle adjustment of this camera alone, its intrinsics held at the calibration's (`bundle_adjust` with a
    point sensor; a rig calibration passes the sensors to `cellkit.core.calib.pipeline.calibrate_rig` instead).

    Parameters
    ----------
    labels : sequence of DepthLabel
        One per view.
    corners : ndarray, shape (n, P, 2), px
        The colour detections of the same views (NaN: unseen corner).
    board_R, board_t : ndarray, shapes (n, 3, 3), (n, 3)
        Starting board -> colour poses (PnP), mm.
    board : Board
    margin_mm : float
    colour : CameraModel
        Intrinsics (held).
    depth : CameraModel
        Depth intrinsics and the starting x_depth = R x_colour + t (the second stage's fit is a good one).
    scale : float
        Starting depth scale.
    noise : DepthNoise
    fit_scale : bool
    sensor_pass : {"joint", "second_stage"}
        See `bundle_adjust`.

    Returns
    -------
    JointDepthFit
    """
    from cellkit.core.calib.adjustment.bundle import bundle_adjust
    from cellkit.core.calib.adjustment.problem import BundleOptions, BundleProblem

    sensor = depth_point_sensor(0, labels, range(len(labels)), board_R, board_t, board, margin_mm, depth, scale, noise,
                                fit_scale=fit_scale)
    problem = BundleProblem(np.asarray(corners, float)[None], board, colour.K[None], np.asarray(colour.dist)[None],
                            np.eye(3)[None], np.zeros((1, 3)), board_R, board_t, held=True, models=(colour.model,),
                            sensors=[sensor])
    result = bundle_adjust(problem, BundleOptions(sensor_pass=sensor_pass))
    fit = result.sensors[0]
    return JointDepthFit(fit.R, fit.t, fit.scale, fit.std[:7], fit.edge_offset, result.board_R, result.board_t,
                         fit.noise)
