"""The depth camera of an RGB-D camera against its colour camera, from ATOM's depth residuals.

A second stage after the colour bundle adjustment: the board poses in the colour camera are held, and the
depth camera's pose relative to the colour camera (x_depth = R x_colour + t) and, optionally, its depth
scale (measured = scale x true) are fitted to every labelled view (`cellkit.core.sensors.depth_label`):

- orthogonal residual: the board-frame z of each board-plane depth point (its distance to the board plane),
  in units of the depth noise at its distance (`DepthNoise`);
- longitudinal residual: the board-plane distance of each limit point to the board's physical edge, signed
  (inside positive) less half the pixel's footprint on the board (a contour pixel's centre lies 0-1 footprint
  inside the edge, so ATOM's unsigned distance pulls the depth cloud outwards and biases the depth scale), in
  units of that footprint.

Soft-L1 loss (a depth outlier or a mislabelled pixel costs linearly), started from the device's extrinsics.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.optimize import least_squares

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.sensors.depth_label import DepthLabel, DepthNoise, border_rectangle, board_border
from cellkit.core.errors import CalibrationError
from cellkit.core.geometry import matrix_to_rotvec, project_points, rotvec_to_matrix

MIN_VIEWS = 3


@dataclass(frozen=True)
class DepthErrors:
    """ATOM's depth figures for one camera under one set of extrinsics.

    Attributes
    ----------
    orthogonal_mm : float
        RMS distance of the board-plane depth points to the board plane (from the colour camera's pose).
    longitudinal_mm : float
        RMS board-plane distance of the limit points to the board's physical edge.
    depth_to_colour_px : float
        RMS distance, in the colour image, of the limit points projected into it to the board's edge
        projected from the colour detection's board pose.
    n_plane_points, n_limit_points : int
    view_orthogonal_mm, view_longitudinal_mm : tuple of float
        The same two RMS figures per labelled view, in the order of the labels (NaN: no points in that
        view; empty when not computed, e.g. read from an older file).
    """

    orthogonal_mm: float
    longitudinal_mm: float
    depth_to_colour_px: float
    n_plane_points: int
    n_limit_points: int
    view_orthogonal_mm: tuple[float, ...] = ()
    view_longitudinal_mm: tuple[float, ...] = ()


@dataclass(frozen=True)
class DepthResult:
    """One RGB-D camera's depth calibration.

    Attributes
    ----------
    camera : str
        The colour camera's name.
    depth : CameraModel
        Depth intrinsics and x_depth = R x_colour + t (mm), the fitted pose.
    nominal_R, nominal_t : ndarray
        The device's extrinsics the fit started from (and the "before" figures use).
    scale : float
        Measured depth = scale x true depth (1 when not fitted).
    aligned : bool
        The depth images are registered to the colour image (depth intrinsics = colour's).
    before, after : DepthErrors
    n_views : int
        Views labelled in depth with a colour board pose.
    rotation_std_deg, translation_std_mm, scale_std : tuple, tuple, float
        1 sigma from the fit's Jacobian (NaN when not computed).
    views : tuple of str
        The labelled depth frames (file names), in the order of ``before.view_orthogonal_mm`` and
        ``after.view_orthogonal_mm``; empty when not recorded.
    """

    camera: str
    depth: CameraModel
    nominal_R: np.ndarray
    nominal_t: np.ndarray
    scale: float
    aligned: bool
    before: DepthErrors
    after: DepthErrors
    n_views: int
    rotation_std_deg: tuple[float, ...] = (float("nan"),) * 3
    translation_std_mm: tuple[float, ...] = (float("nan"),) * 3
    scale_std: float = float("nan")
    views: tuple[str, ...] = ()


def _edge_distance(xy: np.ndarray, rect: tuple[float, float, float, float]) -> np.ndarray:
    """Distance (mm) of board-plane points (n, 2) to the rectangle's edge, inside or out."""
    x0, y0, x1, y1 = rect
    x, y = xy[:, 0], xy[:, 1]
    inside = np.minimum(np.minimum(x - x0, x1 - x), np.minimum(y - y0, y1 - y))
    outside = np.hypot(np.maximum(np.maximum(x0 - x, x - x1), 0.0), np.maximum(np.maximum(y0 - y, y - y1), 0.0))
    return np.where(inside > 0, inside, outside)


def _signed_edge_distance(xy: np.ndarray, rect: tuple[float, float, float, float]) -> np.ndarray:
    """As `_edge_distance`, positive inside the rectangle and negative outside."""
    x0, y0, x1, y1 = rect
    inside = np.minimum(np.minimum(xy[:, 0] - x0, x1 - xy[:, 0]), np.minimum(xy[:, 1] - y0, y1 - xy[:, 1]))
    return np.where(inside > 0, inside, -_edge_distance(xy, rect))


def _to_board(points: np.ndarray, R: np.ndarray, t: np.ndarray, scale: float, R_b: np.ndarray, t_b: np.ndarray) -> np.ndarray:
    """Measured depth points -> board frame: undo the scale, depth -> colour, colour -> board."""
    colour = (points / scale - t) @ R
    return (colour - t_b) @ R_b


def _segment_distance(p: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Distance of points (n, 2) to a closed polygon (m, 2), px."""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    ab = b - a
    s = np.clip(np.einsum("nmk,mk->nm", p[:, None] - a, ab) / np.maximum((ab * ab).sum(axis=1), 1e-12), 0.0, 1.0)
    closest = a + s[..., None] * ab
    return np.sqrt(((p[:, None] - closest) ** 2).sum(axis=-1)).min(axis=1)


def depth_errors(labels: Sequence[DepthLabel], board_R: np.ndarray, board_t: np.ndarray, board: Board, margin_mm: float,
                 colour: CameraModel, R: np.ndarray, t: np.ndarray, scale: float = 1.0) -> DepthErrors:
    """ATOM's orthogonal, longitudinal (mm) and depth-to-colour (px) RMS errors under extrinsics (R, t, scale).

    Parameters
    ----------
    labels : sequence of DepthLabel
        One per view.
    board_R, board_t : ndarray, shapes (n, 3, 3) and (n, 3)
        Board -> colour camera poses of the same views.
    board : Board
    margin_mm : float
    colour : CameraModel
        The colour camera's intrinsics (pose unused).
    R, t : ndarray
        x_depth = R x_colour + t, mm.
    scale : float

    Returns
    -------
    DepthErrors
        Over all views, and per view (``view_orthogonal_mm``, ``view_longitudinal_mm``).
    """
    rect = border_rectangle(board, margin_mm)
    border = board_border(board, margin_mm, 65)
    orth, longi, px = [], [], []
    eye, zero = np.eye(3), np.zeros(3)
    for label, R_b, t_b in zip(labels, board_R, board_t):
        orth.append(_to_board(label.plane_points, R, t, scale, R_b, t_b)[:, 2])
        limit = _to_board(label.limit_points, R, t, scale, R_b, t_b)
        longi.append(_edge_distance(limit[:, :2], rect))
        colour_points = (label.limit_points / scale - t) @ R
        projected = _project(colour, colour_points, eye, zero)
        edge = _project(colour, border @ R_b.T + t_b, eye, zero)
        seen = np.isfinite(projected).all(axis=1)
        px.append(_segment_distance(projected[seen], edge))
    rms = lambda parts: float(np.sqrt(np.mean(np.concatenate(parts) ** 2))) if sum(map(len, parts)) else float("nan")  # noqa: E731
    return DepthErrors(rms(orth), rms(longi), rms(px), int(sum(map(len, orth))), int(sum(map(len, longi))),
                       tuple(rms([v]) for v in orth), tuple(rms([v]) for v in longi))


def _project(camera: CameraModel, points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return project_points(points, camera.K, camera.dist, R, t, camera.model)


def residual_weights(labels: Sequence[DepthLabel], depth: CameraModel, noise: DepthNoise) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per view, (1 / depth sigma of each plane point (mm^-1), f / z of each limit point (px / mm))."""
    focal = float(np.sqrt(depth.K[0, 0] * depth.K[1, 1]))
    return [(1.0 / noise.sigma_mm(lab.plane_points[:, 2]), focal / lab.limit_points[:, 2]) for lab in labels]


def view_residuals(label: DepthLabel, R_b: np.ndarray, t_b: np.ndarray, weights: tuple[np.ndarray, np.ndarray],
                   rect: tuple[float, float, float, float], R: np.ndarray, t: np.ndarray, scale: float,
                   longitudinal: bool = True) -> list[np.ndarray]:
    """One view's whitened orthogonal (N,) and, with ``longitudinal``, longitudinal (M,) residuals."""
    plane_w, limit_w = weights
    out = [_to_board(label.plane_points, R, t, scale, R_b, t_b)[:, 2] * plane_w]
    if longitudinal:
        limit = _to_board(label.limit_points, R, t, scale, R_b, t_b)
        # a contour pixel's centre lies 0-1 footprint inside the edge: half a footprint on average,
        # the footprint on the board being the pixel's z / f over the cosine of the ray's incidence
        normal = R @ R_b[:, 2]
        cosine = np.abs(label.limit_points @ normal) / np.linalg.norm(label.limit_points, axis=1)
        footprint = 1.0 / (limit_w * np.maximum(cosine, 0.2))
        out.append((_signed_edge_distance(limit[:, :2], rect) - 0.5 * footprint) / footprint)
    return out


def fit_depth_extrinsics(labels: Sequence[DepthLabel], board_R: np.ndarray, board_t: np.ndarray, board: Board,
                         margin_mm: float, depth: CameraModel, noise: DepthNoise = DepthNoise(), *,
                         fit_scale: bool = True, longitudinal: bool = True) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Fit the depth camera's pose relative to the colour camera (and its depth scale) to labelled views.

    Parameters
    ----------
    labels : sequence of DepthLabel
    board_R, board_t : ndarray, shapes (n, 3, 3) and (n, 3)
        Board -> colour camera poses (held), mm.
    board : Board
    margin_mm : float
    depth : CameraModel
        Depth intrinsics and the starting pose (x_depth = R x_colour + t).
    noise : DepthNoise
        Weights of the orthogonal residuals.
    fit_scale : bool
        Fit the depth scale too (else it stays 1).
    longitudinal : bool
        Use the limit points (False: plane points only, a point-to-plane registration; in-plane
        translation then rests on the boards' tilts alone).

    Returns
    -------
    R (3, 3), t (3,) mm, scale, std (7,)
        std: 1 sigma of rotation vector (deg, 3), t (mm, 3) and scale, from the Jacobian at the solution
        with the residuals' own spread.

    Raises
    ------
    CalibrationError
        Fewer than three labelled views.
    """
    if len(labels) < MIN_VIEWS:
        raise CalibrationError(f"camera {depth.name!r}: the board was labelled in {len(labels)} depth images; "
                               f"at least {MIN_VIEWS} views at different tilts are needed")
    weights = residual_weights(labels, depth, noise)
    rect = border_rectangle(board, margin_mm)

    def residuals(p: np.ndarray) -> np.ndarray:
        R, t, scale = rotvec_to_matrix(p[:3]), p[3:6], float(np.exp(p[6])) if fit_scale else 1.0
        return np.concatenate([r for lab, R_b, t_b, w in zip(labels, board_R, board_t, weights)
                               for r in view_residuals(lab, R_b, t_b, w, rect, R, t, scale, longitudinal)])

    start = np.concatenate([matrix_to_rotvec(depth.R), depth.t, [0.0]])
    free = np.arange(7 if fit_scale else 6)

    def free_residuals(q):
        p = start.copy()
        p[free] = q
        return residuals(p)

    result = least_squares(free_residuals, start[free], loss="soft_l1", f_scale=2.0, x_scale="jac", method="trf")
    p = start.copy()
    p[free] = result.x
    std = np.full(7, np.nan)
    std[free] = parameter_std(result, fit_scale, p[6])[: len(free)]
    return rotvec_to_matrix(p[:3]), p[3:6], float(np.exp(p[6])) if fit_scale else 1.0, std


def parameter_std(result, fit_scale: bool, log_scale: float) -> np.ndarray:
    """1 sigma of a least-squares result's parameters from its Jacobian and residual spread; the first three
    (a rotation vector) in degrees, the seventh (log scale, when fitted) as scale. NaN when singular."""
    J = result.jac.toarray() if hasattr(result.jac, "toarray") else result.jac
    dof = max(len(result.fun) - J.shape[1], 1)
    try:
        cov = np.linalg.inv(J.T @ J) * float(np.sum(result.fun**2) / dof)
    except np.linalg.LinAlgError:
        return np.full(J.shape[1], np.nan)
    s = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    s[:3] = np.degrees(s[:3])
    if fit_scale:
        s[6] = s[6] * np.exp(log_scale)
    return s

