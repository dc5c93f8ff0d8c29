"""Bundle-adjustment numerics: projection with analytic derivatives and a Schur-complement LM solver.

The bundle adjustment projects board corners through two rigid transforms,
``x_cam = R_cam (R_board X + t_board) + t_cam``, then the pinhole and distortion model.
Everything here is vectorised over observations: one row per (camera, board pose, corner).
Rotations are rotation vectors; their derivative uses the left Jacobian of SO(3),
``d(R(r) v)/dr = -[R(r) v]_x J_l(r)``. `SparseProblem` lays the parameters out and assembles the
normal equations block by block and eliminates the board poses (the Schur complement the solver in
`cellkit.core.calib.solver` steps with; the same reduced system gives the covariance,
`cellkit.core.calib.uncertainty.covariance`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse

from cellkit.core.geometry import rotvec_to_matrix

#: Observations whose derivatives and normal-equation terms are formed at once (`SparseProblem.normal_equations`):
#: ~2.5 KB of temporaries each, so 8192 keep an iteration's peak near 20 MB at any problem size.
CHUNK_ROWS = 8192

#: Order of the nine intrinsic parameters of one camera.
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices [v]_x, shape (..., 3, 3), of vectors (..., 3)."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    return np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(v.shape[:-1] + (3, 3))


def left_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3), shape (..., 3, 3), for rotation vectors (..., 3) in radians."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    theta2 = np.sum(rotvec * rotvec, axis=-1)[..., None, None]
    theta = np.sqrt(theta2)
    small = theta2 < 1e-12
    safe = np.where(small, 1.0, theta)
    # Series expansions near zero avoid 0/0: (1 - cos)/t^2 -> 1/2, (t - sin)/t^3 -> 1/6.
    a = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    b = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (safe - np.sin(safe)) / (safe * safe * safe))
    S = skew(rotvec)
    return np.eye(3) + a * S + b * (S @ S)


def intrinsics_vector(K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Pack (C, 3, 3) camera matrices and (C, 5) distortions into (C, 9) in `INTRINSIC_NAMES` order."""
    K = np.asarray(K, dtype=np.float64)
    dist = np.asarray(dist, dtype=np.float64)
    return np.stack([K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], *dist[:, :5].T], axis=1)


def intrinsics_matrices(intr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `intrinsics_vector`: (C, 9) -> K (C, 3, 3), dist (C, 5) (zero skew)."""
    K = np.zeros((len(intr), 3, 3))
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = intr[:, 0], intr[:, 1], intr[:, 2], intr[:, 3], 1.0
    return K, intr[:, 4:9].copy()


def project_observations(
    board_points: np.ndarray,
    intr: np.ndarray,
    cam_rotvec: np.ndarray,
    cam_t: np.ndarray,
    board_rotvec: np.ndarray,
    board_t: np.ndarray,
    index: tuple[np.ndarray, np.ndarray, np.ndarray],
    with_jacobian: bool = False,
):
    """Project board corners through a board pose and a camera pose, optionally with derivatives.

    Parameters
    ----------
    board_points : ndarray, shape (N, 3), mm
        Corner coordinates on the board, one row per observation.
    intr : ndarray, shape (C, 9)
        fx, fy, cx, cy, k1, k2, p1, p2, k3 per camera.
    cam_rotvec, cam_t : ndarray, shape (Q, 3)
        World -> camera poses (rotation vector, radians; translation, mm).
    board_rotvec, board_t : ndarray, shape (B, 3)
        Board -> world poses.
    index : (camera, camera pose, board pose), each an int ndarray of shape (N,)
        Which intrinsics, camera pose and board pose each observation uses.
    with_jacobian : bool
        Also return the derivatives.

    Returns
    -------
    uv : ndarray, shape (N, 2), pixels
    d_intr : ndarray, shape (N, 2, 9)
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
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = intr[cam_i].T
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    uv = np.stack([fx * xd + cx, fy * yd + cy], axis=1)
    if not with_jacobian:
        return uv

    n = len(x)
    d_intr = np.zeros((n, 2, 9))
    d_intr[:, 0, 0] = xd
    d_intr[:, 1, 1] = yd
    d_intr[:, 0, 2] = 1.0
    d_intr[:, 1, 3] = 1.0
    r4 = r2 * r2
    d_intr[:, 0, 4:9] = np.stack([x * r2, x * r4, 2.0 * x * y, r2 + 2.0 * x * x, x * r4 * r2], axis=1) * fx[:, None]
    d_intr[:, 1, 4:9] = np.stack([y * r2, y * r4, r2 + 2.0 * y * y, 2.0 * x * y, y * r4 * r2], axis=1) * fy[:, None]

    # d(xd, yd)/d(x, y), then d(u, v)/d(camera-frame point) with x = X/Z, y = Y/Z: shape (N, 2, 3).
    d_radial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    dxd_dy = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
    du_dx = fx * (radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x)
    du_dy = fx * dxd_dy
    dv_dx = fy * dxd_dy
    dv_dy = fy * (radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x)
    d_point = np.empty((n, 2, 3))
    d_point[:, 0, 0] = du_dx * inv_z
    d_point[:, 0, 1] = du_dy * inv_z
    d_point[:, 0, 2] = -(du_dx * x + du_dy * y) * inv_z
    d_point[:, 1, 0] = dv_dx * inv_z
    d_point[:, 1, 1] = dv_dy * inv_z
    d_point[:, 1, 2] = -(dv_dx * x + dv_dy * y) * inv_z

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
    intr : ndarray, shape (C, 9)
        Intrinsics (initial values, and the values of fixed entries).
    cam_pose, board_pose : ndarray, shapes (Q, 6), (B, 6)
        Rotation vector and translation of each camera pose and board pose.
    intr_free, pose_free : bool ndarray, shapes (C, 9), (Q, 6)
        Which intrinsics and camera-pose entries are optimised.
    obs_weight : ndarray, shape (N,), optional
        Prior weight of each observation (1 / its noise variance, up to a common scale); default 1.
    """

    def __init__(self, points, uv, index, intr, cam_pose, board_pose, intr_free, pose_free, obs_weight=None):
        self.points, self.uv, self.index = points, uv, index
        self.obs_weight = np.ones(len(uv)) if obs_weight is None else np.asarray(obs_weight, dtype=np.float64)
        self.intr, self.cam_pose, self.board_pose = intr, cam_pose, board_pose
        self.intr_free, self.pose_free = intr_free, pose_free
        n_i, n_c = int(intr_free.sum()), int(pose_free.sum())
        self.n_global = n_i + n_c
        intr_col = np.full(intr.shape, -1)
        intr_col[intr_free] = np.arange(n_i)
        pose_col = np.full(cam_pose.shape, -1)
        pose_col[pose_free] = n_i + np.arange(n_c)
        board_col = n_i + n_c + np.arange(board_pose.size).reshape(board_pose.shape)
        self.intr_col, self.pose_col = intr_col, pose_col  # column of each entry, -1 = fixed
        self.n_params = n_i + n_c + board_pose.size
        cam_i, pose_i, board_i = index
        cols = np.concatenate([intr_col[cam_i], pose_col[pose_i], board_col[board_i]], axis=1)
        keep = np.repeat((cols >= 0)[:, None, :], 2, axis=1)
        # Block entries are laid out row by row, so the masked values are already in CSR order.
        self._keep = keep
        self._indices = np.broadcast_to(cols[:, None, :], keep.shape)[keep]
        self._indptr = np.concatenate([[0], np.cumsum(keep.sum(axis=2).ravel())])
        self.blocks = _BlockLayout(cam_i, pose_i, board_i, intr_col, pose_col, self.n_global, len(board_pose))

    def pack(self) -> np.ndarray:
        """The parameter vector of the current values."""
        return np.concatenate([self.intr[self.intr_free], self.cam_pose[self.pose_free], self.board_pose.ravel()])

    def unpack(self, x: np.ndarray):
        """(intrinsics (C, 9), camera poses (Q, 6), board poses (B, 6)) from a parameter vector."""
        n_i = int(self.intr_free.sum())
        intr = self.intr.copy()
        intr[self.intr_free] = x[:n_i]
        cam_pose = self.cam_pose.copy()
        cam_pose[self.pose_free] = x[n_i : self.n_global]
        return intr, cam_pose, x[self.n_global :].reshape(self.board_pose.shape)

    def project(self, x: np.ndarray, with_jacobian: bool = False):
        intr, cam, board = self.unpack(x)
        return project_observations(
            self.points, intr, cam[:, :3], cam[:, 3:], board[:, :3], board[:, 3:], self.index, with_jacobian
        )

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Projection minus detection, flattened (2N,)."""
        return (self.project(x) - self.uv).ravel()

    def jacobian(self, x: np.ndarray) -> scipy.sparse.csr_matrix:
        """Analytic d(residuals)/d(parameters), sparse (2N, n_params)."""
        _, d_intr, d_cam, d_board = self.project(x, with_jacobian=True)
        data = np.concatenate([d_intr, d_cam, d_board], axis=2)[self._keep]
        return scipy.sparse.csr_matrix((data, self._indices, self._indptr), shape=(2 * len(self.uv), self.n_params))

    def normal_equations(self, x: np.ndarray, weights: np.ndarray, chunk_rows: int = CHUNK_ROWS):
        """Weighted Gauss-Newton system in blocks: see `_BlockLayout.assemble`.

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
                tuple(i[rows] for i in self.index), True)
            part = self.blocks.assemble(np.concatenate([d_intr, d_cam], axis=2), d_board, uv - self.uv[rows],
                                        weights[rows], rows)
            if total is None:
                total = part
            else:
                for acc, add in zip(total, part):
                    acc += add
        return total

    def subset(self, rows: np.ndarray, x: np.ndarray) -> "SparseProblem":
        """The same problem restricted to observations ``rows``, starting from ``x``."""
        intr, cam, board = self.unpack(x)
        index = tuple(i[rows] for i in self.index)
        return SparseProblem(self.points[rows], self.uv[rows], index, intr, cam, board, self.intr_free, self.pose_free,
                             self.obs_weight[rows])


class _BlockLayout:
    """Which global columns and board pose each observation touches, for blockwise normal equations.

    Observations are grouped by (camera intrinsics, camera pose): a group's 15 global columns are the
    same for all its observations (-1 = fixed, sent to a dump column ``n_global``). A view is a
    (group, board pose) pair; the Schur complement couples the groups of views sharing a board.
    Sums over observations, views and pairs are sparse 0/1 aggregation matrices (built once).
    """

    def __init__(self, cam_i, pose_i, board_i, intr_col, pose_col, n_global, n_board):
        self.n_global, self.n_board = n_global, n_board
        key = cam_i * len(pose_col) + pose_i
        group_keys, group = np.unique(key, return_inverse=True)
        n_groups = self.n_groups = len(group_keys)
        cols = np.concatenate([intr_col[group_keys // len(pose_col)], pose_col[group_keys % len(pose_col)]], axis=1)
        cols = np.where(cols >= 0, cols, n_global).ravel()
        # Group space (n_groups * 15) -> global parameters (+ the dump column).
        self.to_global = np.zeros((15 * n_groups, n_global + 1))
        self.to_global[np.arange(15 * n_groups), cols] = 1.0
        view_keys, view = np.unique(group * n_board + board_i, return_inverse=True)
        self.view_group, self.view_board = view_keys // n_board, view_keys % n_board
        self.n_views = len(view_keys)
        self._group, self._view, self._board = group, view, np.asarray(board_i)  # per observation
        self.view_to_group = _aggregator(self.view_group, n_groups)
        self.view_to_board = _aggregator(self.view_board, n_board)
        # Every ordered pair of views on the same board (itself included): the Schur complement's terms.
        order = np.argsort(self.view_board, kind="stable")
        starts = np.searchsorted(self.view_board[order], np.arange(n_board + 1))
        pairs = [np.array(np.meshgrid(order[a:b], order[a:b], indexing="ij")).reshape(2, -1)
                 for a, b in zip(starts[:-1], starts[1:])]
        self.pair_a, self.pair_b = np.concatenate(pairs, axis=1) if pairs else np.zeros((2, 0), int)
        self.pair_to_groups = _aggregator(self.view_group[self.pair_a] * n_groups + self.view_group[self.pair_b],
                                          n_groups * n_groups).tocsc()  # sliced by columns (pairs) in chunks

    def assemble(self, A, B, e, w, rows=slice(None)):
        """Blocks of J^T W J and J^T W e over the observations ``rows`` (a slice; default all).

        A (n, 2, 15) global and B (n, 2, 6) board derivatives, e (n, 2) residuals, w (n,) weights of
        those rows. Returns U (n_groups, 15, 15), g_group (n_groups, 15), V (n_board, 6, 6),
        g_board (n_board, 6), W (n_views, 15, 6): sums over the rows, to be added up over chunks.
        """
        n = len(A)
        to_group = _aggregator(self._group[rows], self.n_groups)
        to_board = _aggregator(self._board[rows], self.n_board)
        to_view = _aggregator(self._view[rows], self.n_views)
        AwT = (A * w[:, None, None]).transpose(0, 2, 1)
        BwT = (B * w[:, None, None]).transpose(0, 2, 1)
        U = (to_group @ (AwT @ A).reshape(n, 225)).reshape(-1, 15, 15)
        g_group = to_group @ (AwT @ e[:, :, None]).reshape(n, 15)
        V = (to_board @ (BwT @ B).reshape(n, 36)).reshape(-1, 6, 6)
        g_board = to_board @ (BwT @ e[:, :, None]).reshape(n, 6)
        W = (to_view @ (AwT @ B).reshape(n, 90)).reshape(-1, 15, 6)
        return U, g_group, V, g_board, W

    def reduced(self, parts, lam):
        """The damped normal equations with the board poses eliminated (Schur complement).

        Returns S (n_global, n_global), the right-hand side rhs (n_global,) of S dx = rhs, and the
        inverted damped board blocks V_inv (n_board, 6, 6). With ``lam = 0``, S is the reduced
        J^T W J whose inverse is the global block of the full inverse (the covariance up to sigma^2).
        """
        U, g_group, V, g_board, W = parts
        ng, k = self.n_global, self.n_groups
        P = self.to_global
        H_diag = (P.T @ np.einsum("gii->gi", U).ravel())[:ng]  # U is block-diagonal in group space
        V_diag = np.einsum("bii->bi", V)
        # The tiny ridge keeps a board pose whose observations were all dropped as outliers solvable.
        V_inv = np.linalg.inv(V + (lam * V_diag[:, :, None] + 1e-12) * np.eye(6))
        Y = W @ V_inv[self.view_board]  # (n_views, 15, 6)
        terms = np.zeros((k * k, 225))
        for start in range(0, len(self.pair_a), CHUNK_ROWS):  # chunks: a pair's product is 1.8 KB
            pairs = slice(start, start + CHUNK_ROWS)
            terms += self.pair_to_groups[:, pairs] @ (
                Y[self.pair_a[pairs]] @ W[self.pair_b[pairs]].transpose(0, 2, 1)).reshape(-1, 225)
        G = -terms.reshape(k, k, 15, 15).transpose(0, 2, 1, 3).reshape(15 * k, 15 * k)
        for g in range(k):
            G[15 * g : 15 * g + 15, 15 * g : 15 * g + 15] += U[g]
        S = (P.T @ G @ P)[:ng, :ng]
        S[np.diag_indices(ng)] += lam * H_diag
        rhs_group = -g_group + self.view_to_group @ np.einsum("vij,vj->vi", Y, g_board[self.view_board])
        rhs = (P.T @ rhs_group.ravel())[:ng]
        return S, rhs, V_inv

    def solve(self, parts, lam):
        """Damped step (global dx, board dx) for 0.5 |J dx + e|_W^2 + Marquardt damping ``lam``."""
        _, _, _, g_board, W = parts
        k, P = self.n_groups, self.to_global
        S, rhs, V_inv = self.reduced(parts, lam)
        # Jacobi scaling: columns differ by orders of magnitude (px per mm vs px per radian).
        scale = 1.0 / np.sqrt(np.maximum(np.diag(S), 1e-300))
        S_scaled = S * scale[:, None] * scale[None, :]
        try:
            dg = scale * np.linalg.solve(S_scaled, rhs * scale)
        except np.linalg.LinAlgError:
            dg = scale * np.linalg.lstsq(S_scaled, rhs * scale, rcond=None)[0]
        dg_group = (P @ np.concatenate([dg, [0.0]])).reshape(k, 15)
        coupling = self.view_to_board @ np.einsum("vij,vi->vj", W, dg_group[self.view_group])
        db = -np.einsum("bij,bj->bi", V_inv, g_board + coupling)
        return np.concatenate([dg, db.ravel()])


def _aggregator(target: np.ndarray, n_targets: int) -> scipy.sparse.csr_matrix:
    """0/1 matrix (n_targets, len(target)) that sums rows into their ``target``."""
    n = len(target)
    return scipy.sparse.csr_matrix((np.ones(n), (target, np.arange(n))), shape=(n_targets, n))
