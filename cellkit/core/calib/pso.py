"""The seed's global refinement: particle-swarm optimisation of the camera extrinsics.

What is optimised and what is held fixed (seed section 4.1.5):

- optimised: the pose of every non-reference camera, 6 numbers each, as an offset from the initial
  guess: ``R = exp([dr]_x) R0``, ``t = t0 + dt``;
- fixed: the reference camera (identity, it is the world frame), every camera's intrinsics (K and
  distortion as given), and each set's board -> world pose as given (the chained initial estimate);
- cost: the seed's eq. 4.11, the mean over every observed corner of every camera of the squared
  reprojection error, px^2;
- search box: ``dr`` within +-``box_rad`` (default 0.05 rad, about 2.9 degrees) per rotation-vector
  component and ``dt`` within +-``box_mm`` (default 50 mm) per translation component around the
  initial guess. One particle starts exactly at the initial guess, so the result is never worse.

Swarm: global-best PSO with the seed's 100 particles, 100 iterations, inertia 0.7 and c1 = c2 = 1.5;
positions are clipped to the box (the velocity component that hits a wall is zeroed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.adjustment.bundle import to_reference_frame
from cellkit.core.errors import CalibrationError
from cellkit.core.geometry import distort_normalized, rotvec_to_matrix


@dataclass(frozen=True)
class PSOResult:
    """Extrinsics refined by `pso_refine`.

    Attributes
    ----------
    R, t : ndarray, shapes (C, 3, 3), (C, 3), mm
        World -> camera poses in the reference camera's frame.
    board_R, board_t : ndarray, shapes (S, 3, 3), (S, 3), mm
        The fixed board -> world poses, in the same frame (NaN where not given).
    residuals : ndarray, shape (C, S, P, 2), px
        Projection minus detection at the best particle; NaN where unseen.
    mse_history : ndarray, shape (n_iterations + 1,), px^2
        Best cost after initialisation and after each iteration.
    mse_px2 : float
        Final cost, eq. 4.11.
    initial_mse_px2 : float
        Cost of the initial guess.
    """

    R: np.ndarray
    t: np.ndarray
    board_R: np.ndarray
    board_t: np.ndarray
    residuals: np.ndarray
    mse_history: np.ndarray
    mse_px2: float
    initial_mse_px2: float


def _camera_cost(world, uv, K, dist, R, t):
    """Sum of squared errors of one camera for many candidate poses: R (N, 3, 3), t (N, 3) -> (N,)."""
    # One BLAS product per camera axis for all particles: (points, 3) @ (3, N) -> (points, N).
    X, Y, Z = (world @ R[:, i, :].T + t[:, i] for i in range(3))
    front = Z > 0
    inv_z = 1.0 / np.where(front, Z, 1.0)
    x, y = X * inv_z, Y * inv_z
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    two_xy = 2.0 * x * y
    du = K[0, 0] * (x * radial + p1 * two_xy + p2 * (r2 + 2.0 * x * x)) + (K[0, 2] - uv[:, 0:1])
    dv = K[1, 1] * (y * radial + p1 * (r2 + 2.0 * y * y) + p2 * two_xy) + (K[1, 2] - uv[:, 1:2])
    # A point behind a candidate camera costs as much as a far miss.
    return np.where(front, du * du + dv * dv, 1e8).sum(axis=0)


def pso_refine(
    corners: np.ndarray,
    board: Board,
    K: np.ndarray,
    dist: np.ndarray,
    R0: np.ndarray,
    t0: np.ndarray,
    board_R: np.ndarray,
    board_t: np.ndarray,
    *,
    reference: int = 0,
    n_particles: int = 100,
    n_iterations: int = 100,
    inertia: float = 0.7,
    c1: float = 1.5,
    c2: float = 1.5,
    box_rad: float = 0.05,
    box_mm: float = 50.0,
    seed: int = 0,
) -> PSOResult:
    """Refine the non-reference camera poses by particle-swarm optimisation (the seed's baseline).

    Parameters
    ----------
    corners : ndarray, shape (C, S, P, 2), px, NaN = unseen
    board : Board
    K, dist : ndarray, shapes (C, 3, 3), (C, 5)
        Intrinsics, held fixed.
    R0, t0 : ndarray, shapes (C, 3, 3), (C, 3), mm
        Initial world -> camera poses (any world; the result is in camera ``reference``'s frame).
    board_R, board_t : ndarray, shapes (S, 3, 3), (S, 3), mm
        Board -> world pose per set, held fixed; sets with NaN poses are ignored.
    reference : int
    n_particles, n_iterations : int
    inertia, c1, c2 : float
        Inertia weight, cognitive and social factors.
    box_rad, box_mm : float
        Half-widths of the search box around the initial guess (per rotation-vector component, rad;
        per translation component, mm).
    seed : int
        Seed of the random generator: equal seeds give equal results.

    Returns
    -------
    PSOResult
    """
    corners = np.asarray(corners, dtype=np.float64)
    n_cam, n_sets = corners.shape[:2]
    for name, value in (("K", K), ("dist", dist), ("R0", R0), ("t0", t0)):
        if not np.isfinite(value).all():
            raise CalibrationError(f"{name} contains NaN or inf")
    if not 0 <= reference < n_cam:
        raise CalibrationError(f"reference camera index {reference} is out of range for {n_cam} cameras")
    R_cam, t_cam, R_set, t_set = to_reference_frame(
        np.asarray(R0, float), np.asarray(t0, float), np.asarray(board_R, float), np.asarray(board_t, float), reference
    )
    world_pts = np.einsum("sij,pj->spi", R_set, board.object_points()) + t_set[:, None, :]
    usable = np.isfinite(corners).all(axis=-1) & np.isfinite(world_pts).all(axis=-1)[None]
    n_obs = int(usable.sum())
    if n_obs == 0:
        raise CalibrationError("no observed corner has a board pose: nothing to optimise")
    per_cam = [(world_pts[usable[c]], corners[c][usable[c]]) for c in range(n_cam)]
    free = [c for c in range(n_cam) if c != reference]
    ref_sse = float(_camera_cost(*per_cam[reference], K[reference], dist[reference], R_cam[reference][None],
                                 t_cam[reference][None])[0])

    def poses(offsets):  # offsets (N, n_free, 6) -> per free camera R (N, 3, 3), t (N, 3)
        return [(rotvec_to_matrix(offsets[:, k, :3]) @ R_cam[c], t_cam[c] + offsets[:, k, 3:]) for k, c in enumerate(free)]

    def cost(offsets):
        sse = ref_sse + sum(_camera_cost(*per_cam[c], K[c], dist[c], R, t) for c, (R, t) in zip(free, poses(offsets)))
        return sse / n_obs

    rng = np.random.default_rng(seed)
    half = np.tile(np.r_[np.full(3, box_rad), np.full(3, box_mm)], (len(free), 1))
    x = rng.uniform(-half, half, size=(n_particles, len(free), 6))
    x[0] = 0.0  # the initial guess itself
    v = rng.uniform(-half, half, size=x.shape) * 0.1
    f = cost(x)
    initial = float(f[0])
    best_x, best_f = x.copy(), f.copy()
    g = int(np.argmin(best_f))
    history = [float(best_f[g])]
    for _ in range(n_iterations):
        r1, r2 = rng.random(x.shape), rng.random(x.shape)
        v = inertia * v + c1 * r1 * (best_x - x) + c2 * r2 * (best_x[g] - x)
        x = x + v
        hit = np.abs(x) > half
        x, v = np.clip(x, -half, half), np.where(hit, 0.0, v)
        f = cost(x)
        better = f < best_f
        best_x[better], best_f[better] = x[better], f[better]
        g = int(np.argmin(best_f))
        history.append(float(best_f[g]))

    R_out, t_out = R_cam.copy(), t_cam.copy()
    for c, (R, t) in zip(free, poses(best_x[g][None])):
        R_out[c], t_out[c] = R[0], t[0]
    residuals = np.full(corners.shape, np.nan)
    for c in range(n_cam):
        cam = world_pts @ R_out[c].T + t_out[c]
        xd = distort_normalized(cam[..., :2] / cam[..., 2:3], dist[c])
        proj = np.stack([K[c][0, 0] * xd[..., 0] + K[c][0, 2], K[c][1, 1] * xd[..., 1] + K[c][1, 2]], axis=-1)
        residuals[c][usable[c]] = (proj - corners[c])[usable[c]]
    return PSOResult(R_out, t_out, R_set, t_set, residuals, np.array(history), history[-1], initial)
