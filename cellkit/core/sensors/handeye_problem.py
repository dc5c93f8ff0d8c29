"""The residuals and Jacobian of the joint hand-eye fit (`cellkit.core.sensors.handeye_fit`).

Parameters: [X (6), B (6), intrinsics (4 + the lens model's coefficients, when free), then per view
delta_i (6) and, when a view pose noise is modelled, eps_i (6)]. Rotations are right perturbations
R0 exp([w]x) of a start (rotation about the frame's own axes), translations absolute (mm).

Residuals, all whitened (unit variance under the noise model): every seen corner (x, y) / sigma_view, with
a Huber loss on its whitened distance (quadratic within `LOSS_SCALE`, so good corners keep their full
weight and the fit is the maximum-likelihood one under Gaussian corner noise), then per view
delta_i / robot_sigma (and eps_i / view_sigma), Gaussian priors.

The Jacobian differentiates the smooth whitened residuals (forward differences of the projection) and
applies the robust loss's chain rule analytically: differencing the robust residuals themselves put the
step (1e-7 of a 500 mm translation) within a few thousandths of the loss's bend when the corners are
good to 0.02 px, and errors of 1e-4 in the columns that move X, B and every robot correction together
(the fit's long, narrow valley) stopped the solver with a gradient of 1e3 at a cost still falling.
"""

from __future__ import annotations

import numpy as np

from cellkit.core.lens import distort, n_coefficients
from cellkit.core.sensors.handeye import chain_motions

LOSS_SCALE = 3.0  # whitened px: Huber's corner; a Gaussian corner lies beyond it with probability exp(-4.5) = 1.1 %


def rodrigues(v: np.ndarray) -> np.ndarray:
    """exp([v]x) for (..., 3) rotation vectors, (..., 3, 3); as `rotvec_to_matrix`, with less overhead."""
    theta = np.sqrt(np.sum(v * v, axis=-1))[..., None, None]
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1.0 - np.cos(safe)) / (safe * safe))
    return np.eye(3) + a * K + b * (K @ K)


def _pose(R0: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return R0 @ rodrigues(p[:3]), p[3:6]


def huber_weights(d: np.ndarray, k: float = LOSS_SCALE) -> tuple[np.ndarray, np.ndarray]:
    """w(d) with (w d)^2 = Huber's 2 rho(d) (d^2 within k, 2 k d - k^2 beyond) and d w / d d; (m,) each."""
    far = d > k
    safe = np.where(far, d, 1.0)
    w = np.where(far, np.sqrt(np.maximum(2.0 * k / safe - (k / safe) ** 2, 0.0)), 1.0)
    dw = np.where(far, (-k / safe**2 + k * k / safe**3) / np.where(far, w, 1.0), 0.0)
    return w, dw


class HandEyeProblem:
    """Whitened residuals of the joint fit and their Jacobian (see the module's docstring).

    Parameters
    ----------
    views : ndarray, shape (n, P, 2), px
    points : ndarray, shape (P, 3), mm
        The board's corners in its frame.
    K, dist, model
        Intrinsics and lens model (`cellkit.core.lens`).
    robot_R, robot_t : ndarray, shapes (n, 3, 3), (n, 3)
        Reported flange -> base poses.
    mode : {"eye-in-hand", "eye-to-hand"}
    X, B : (R, t)
        Starts of the hand-eye transform and the board pose (their rotations are the linearisation points).
    sigma_px : ndarray, shape (n,)
        Corner noise per axis of each view, px.
    robot_sigma : (float, float)
    view_sigma : (float, float) or None
    free_intrinsics : bool
    """

    def __init__(self, views, points, K, dist, model, robot_R, robot_t, mode, X, B, sigma_px, robot_sigma,
                 view_sigma, free_intrinsics):
        self.obs = views
        self.seen = np.isfinite(views).all(axis=-1)
        self.points = points
        self.K, self.dist, self.model = K, np.asarray(dist, dtype=np.float64), model
        self.robot_R, self.robot_t, self.mode = robot_R, robot_t, mode
        self.X_R0, self.B_R0 = X[0], B[0]
        self.n = len(views)
        self.sigma_px = np.broadcast_to(np.asarray(sigma_px, dtype=np.float64), (self.n,)).copy()
        with_view = view_sigma is not None and np.any(np.asarray(view_sigma) > 0)
        sig = [robot_sigma] + ([view_sigma] if with_view else [])
        self.prior_sigma = np.repeat(np.asarray(sig, dtype=np.float64).ravel(), 3)  # (6,) or (12,)
        self.per_view = len(self.prior_sigma)
        self.free_intrinsics = free_intrinsics
        self.robust = True
        self.n_global = 12 + ((4 + n_coefficients(model)) if free_intrinsics else 0)
        self.view_of_corner = np.broadcast_to(np.arange(self.n)[:, None], self.seen.shape)[self.seen]
        self.row_view = np.concatenate([np.repeat(self.view_of_corner, 2),
                                        np.repeat(np.arange(self.n), self.per_view)])

    def x0(self, X_t, B_t) -> np.ndarray:
        intr = [self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2], *self.dist] if self.free_intrinsics else []
        return np.concatenate([np.zeros(3), X_t, np.zeros(3), B_t, intr, np.zeros(self.per_view * self.n)])

    def unpack(self, p):
        """((X_R, X_t), (B_R, B_t), per-view (n, 6 or 12), K, dist) of parameters ``p``."""
        X = _pose(self.X_R0, p[:6])
        B = _pose(self.B_R0, p[6:12])
        local = p[self.n_global:].reshape(self.n, self.per_view)
        if self.free_intrinsics:
            fx, fy, cx, cy = p[12:16]
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
            dist = p[16:self.n_global]
        else:
            K, dist = self.K, self.dist
        return X, B, local, K, dist

    def robot(self, delta) -> tuple[np.ndarray, np.ndarray]:
        """True flange -> base poses F~ exp(delta): (n, 3, 3), (n, 3)."""
        R = self.robot_R @ rodrigues(delta[:, :3])
        return R, self.robot_t + np.einsum("nij,nj->ni", self.robot_R, delta[:, 3:])

    def project(self, p) -> np.ndarray:
        """Corner pixels (n, P, 2) predicted by parameters ``p``."""
        (XR, Xt), (BR, Bt), local, K, dist = self.unpack(p)
        G_R, G_t = chain_motions(*self.robot(local[:, :6]), self.mode)
        R = XR.T @ G_R @ BR                                                 # board -> camera, (n, 3, 3)
        t = np.einsum("ij,nj->ni", XR.T, np.einsum("nij,j->ni", G_R, Bt) + G_t - Xt)
        if self.per_view == 12:  # the view's own pose error: rotation exp(eps) about the board origin, shift eps_t
            R, t = rodrigues(local[:, 6:9]) @ R, t + local[:, 9:12]
        cam = np.einsum("nij,pj->npi", R, self.points) + t[:, None, :]
        z = np.maximum(cam[..., 2:3], 1e-6)
        xd = distort(cam[..., :2] / z, dist, self.model)
        return np.stack([K[0, 0] * xd[..., 0] + K[0, 2], K[1, 1] * xd[..., 1] + K[1, 2]], axis=-1)

    def whitened(self, p) -> np.ndarray:
        """Corner residuals / sigma (2 m,) then the priors (per_view n,), before the robust loss."""
        local = p[self.n_global:].reshape(self.n, self.per_view)
        reproj = (self.project(p) - self.obs)[self.seen] / self.sigma_px[self.view_of_corner, None]
        return np.concatenate([reproj.ravel(), (local / self.prior_sigma).ravel()])

    def _robust(self, w_all: np.ndarray):
        m = 2 * len(self.view_of_corner)
        r = w_all[:m].reshape(-1, 2)
        d = np.sqrt(np.sum(r * r, axis=1))
        w, dw = huber_weights(d) if self.robust else (np.ones_like(d), np.zeros_like(d))
        return m, r, d, w, dw

    def residuals(self, p) -> np.ndarray:
        """Whitened residuals with the corners' Huber loss (half their sum of squares is the cost)."""
        w_all = self.whitened(p)
        m, r, _, w, _ = self._robust(w_all)
        return np.concatenate([(r * w[:, None]).ravel(), w_all[m:]])

    def cost(self, p) -> float:
        """The fit's cost, half the sum of squared `residuals`."""
        return 0.5 * float(np.sum(self.residuals(p) ** 2))

    def jacobian(self, p) -> np.ndarray:
        """d residuals / d p: forward differences of `whitened`, then the Huber chain rule per corner.

        A per-view parameter moves in every view at once (its rows are that view's alone).
        """
        w0 = self.whitened(p)
        m_all = len(self.row_view)
        J = np.zeros((m_all, len(p)))
        rows = np.arange(m_all)
        for k in range(self.n_global + self.per_view):
            step = np.zeros_like(p)
            if k < self.n_global:
                h = 1e-7 * max(1.0, abs(p[k]))
                step[k] = h
                J[:, k] = (self.whitened(p + step) - w0) / h
            else:
                h = 1e-7
                step[k::self.per_view] = h
                d = (self.whitened(p + step) - w0) / h
                J[rows, self.n_global + self.row_view * self.per_view + (k - self.n_global)] = d
        m, r, d, w, dw = self._robust(w0)
        J3 = J[:m].reshape(-1, 2, J.shape[1])                                   # dr per corner (a view of J)
        gain = np.einsum("ki,kij->kj", r / np.maximum(d, 1e-300)[:, None], J3)  # d(d) per parameter
        # f = w(d) r: df = w dr + r (dw/dd) d(d); dw = 0 within the loss scale
        J3 *= w[:, None, None]
        J3 += (r * dw[:, None])[:, :, None] * gain[:, None, :]
        return J
