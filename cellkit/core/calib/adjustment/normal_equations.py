"""Blockwise normal equations of a bundle-adjustment problem, with the board poses eliminated.

`BlockLayout` groups observations by (camera intrinsics, camera pose) and by board pose, sums
J^T W J and J^T W e block by block in chunks (`CHUNK_ROWS`), and forms the Schur complement over the
board poses that `cellkit.core.calib.adjustment.solver` steps with and `cellkit.core.calib.adjustment.uncertainty` inverts.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse

#: Observations whose derivatives and normal-equation terms are formed at once (`SparseProblem.normal_equations`):
#: ~2.5 KB of temporaries each, so 8192 keep an iteration's peak near 20 MB at any problem size.
CHUNK_ROWS = 8192


class BlockLayout:
    """Which global columns and board pose each observation touches, for blockwise normal equations.

    Observations are grouped by (camera intrinsics, camera pose): a group's m global columns (the
    intrinsics width + 6 pose entries: 15 for radtan) are the same for all its observations (-1 = fixed,
    sent to a dump column ``n_global``). A view is a
    (group, board pose) pair; the Schur complement couples the groups of views sharing a board.
    Sums over observations, views and pairs are sparse 0/1 aggregation matrices (built once).
    """

    def __init__(self, cam_i, pose_i, board_i, intr_col, pose_col, n_global, n_board):
        self.n_global, self.n_board = n_global, n_board
        self.m = m = intr_col.shape[1] + pose_col.shape[1]  # global columns per group
        key = cam_i * len(pose_col) + pose_i
        group_keys, group = np.unique(key, return_inverse=True)
        n_groups = self.n_groups = len(group_keys)
        cols = np.concatenate([intr_col[group_keys // len(pose_col)], pose_col[group_keys % len(pose_col)]], axis=1)
        cols = np.where(cols >= 0, cols, n_global).ravel()
        # Group space (n_groups * m) -> global parameters (+ the dump column).
        self.to_global = np.zeros((m * n_groups, n_global + 1))
        self.to_global[np.arange(m * n_groups), cols] = 1.0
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

        A (n, 2, m) global and B (n, 2, 6) board derivatives, e (n, 2) residuals, w (n,) weights of
        those rows. Returns U (n_groups, m, m), g_group (n_groups, m), V (n_board, 6, 6),
        g_board (n_board, 6), W (n_views, m, 6): sums over the rows, to be added up over chunks.
        """
        n, m = len(A), A.shape[2]
        to_group = _aggregator(self._group[rows], self.n_groups)
        to_board = _aggregator(self._board[rows], self.n_board)
        to_view = _aggregator(self._view[rows], self.n_views)
        AwT = (A * w[:, None, None]).transpose(0, 2, 1)
        BwT = (B * w[:, None, None]).transpose(0, 2, 1)
        U = (to_group @ (AwT @ A).reshape(n, m * m)).reshape(-1, m, m)
        g_group = to_group @ (AwT @ e[:, :, None]).reshape(n, m)
        V = (to_board @ (BwT @ B).reshape(n, 36)).reshape(-1, 6, 6)
        g_board = to_board @ (BwT @ e[:, :, None]).reshape(n, 6)
        W = (to_view @ (AwT @ B).reshape(n, 6 * m)).reshape(-1, m, 6)
        return U, g_group, V, g_board, W

    def reduced(self, parts, lam):
        """The damped normal equations with the board poses eliminated (Schur complement).

        Returns S (n_global, n_global), the right-hand side rhs (n_global,) of S dx = rhs, and the
        inverted damped board blocks V_inv (n_board, 6, 6). With ``lam = 0``, S is the reduced
        J^T W J whose inverse is the global block of the full inverse (the covariance up to sigma^2).
        """
        U, g_group, V, g_board, W = parts
        ng, k, m = self.n_global, self.n_groups, self.m
        P = self.to_global
        H_diag = (P.T @ np.einsum("gii->gi", U).ravel())[:ng]  # U is block-diagonal in group space
        V_diag = np.einsum("bii->bi", V)
        # The tiny ridge keeps a board pose whose observations were all dropped as outliers solvable.
        V_inv = np.linalg.inv(V + (lam * V_diag[:, :, None] + 1e-12) * np.eye(6))
        Y = W @ V_inv[self.view_board]  # (n_views, m, 6)
        terms = np.zeros((k * k, m * m))
        for start in range(0, len(self.pair_a), CHUNK_ROWS):  # chunks: a pair's product is 1.8 KB
            pairs = slice(start, start + CHUNK_ROWS)
            terms += self.pair_to_groups[:, pairs] @ (
                Y[self.pair_a[pairs]] @ W[self.pair_b[pairs]].transpose(0, 2, 1)).reshape(-1, m * m)
        G = -terms.reshape(k, k, m, m).transpose(0, 2, 1, 3).reshape(m * k, m * k)
        for g in range(k):
            G[m * g : m * g + m, m * g : m * g + m] += U[g]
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
        dg_group = (P @ np.concatenate([dg, [0.0]])).reshape(k, self.m)
        coupling = self.view_to_board @ np.einsum("vij,vi->vj", W, dg_group[self.view_group])
        db = -np.einsum("bij,bj->bi", V_inv, g_board + coupling)
        return np.concatenate([dg, db.ravel()])


def _aggregator(target: np.ndarray, n_targets: int) -> scipy.sparse.csr_matrix:
    """0/1 matrix (n_targets, len(target)) that sums rows into their ``target``."""
    n = len(target)
    return scipy.sparse.csr_matrix((np.ones(n), (target, np.arange(n))), shape=(n_targets, n))
