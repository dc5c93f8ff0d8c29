"""Levenberg-Marquardt over a `SparseProblem`, with robust losses, board poses eliminated by a Schur complement.

Each step solves the damped normal equations of `SparseProblem.normal_equations` through its block
layout (`cellkit.core.calib.adjustment.jacobian`), so an iteration costs one Jacobian and a dense solve of the
small camera system; the robust loss acts on each corner's residual length (iteratively reweighted).
"""

from __future__ import annotations

import numpy as np

from cellkit.core.calib.adjustment.jacobian import SparseProblem

#: Cost change per observation (px^2) that is rounding: a fit this close to exact has nothing left to gain.
ZERO_COST_PX2 = 1e-20


def _robust(loss: str, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """rho(s) and rho'(s) of scipy's losses, for s = (residual length / f_scale)^2."""
    if loss == "linear":
        return s, np.ones_like(s)
    if loss == "soft_l1":
        root = np.sqrt(1.0 + s)
        return 2.0 * (root - 1.0), 1.0 / root
    if loss == "huber":
        big = s > 1.0
        root = np.sqrt(np.where(big, s, 1.0))
        return np.where(big, 2.0 * root - 1.0, s), np.where(big, 1.0 / root, 1.0)
    if loss == "cauchy":
        return np.log1p(s), 1.0 / (1.0 + s)
    raise ValueError(f"unknown loss {loss!r}; use linear, soft_l1, huber or cauchy")


def solve_levenberg_marquardt(problem: SparseProblem, x0, *, loss="linear", f_scale=1.0, max_iterations=100,
                              ftol=1e-10, xtol=1e-10, callback=None):
    """Minimise 0.5 f^2 sum rho(|e_i|^2 / f^2) over corner residuals e_i by Levenberg-Marquardt.

    The robust loss acts on each corner's residual length (iteratively reweighted); rows with a finite
    ``problem.robust_scale`` keep a soft-L1 loss of that scale whatever ``loss`` is (a sensor's biased rows). Each step solves
    the damped normal equations by eliminating the 6 x 6 board-pose blocks (Schur complement), so the
    cost per iteration is one Jacobian and a dense solve of the small camera system.

    Returns
    -------
    x : ndarray (n_params,)
    cost : float
    n_iterations : int
    converged : bool
        False when the iteration cap is reached, or when the damping blows up (no step decreases the
        cost) while the undamped step still promises more than ``ftol`` of the cost.
    message : str
    """

    def evaluate(x):
        # the loss acts on whitened residuals (scaled by sqrt of the prior weight)
        e = problem.residuals(x).reshape(-1, 2)
        rho, drho = _robust(loss, problem.obs_weight * np.sum(e * e, axis=1) / f_scale**2)
        if problem.robust_scale is None:
            return 0.5 * f_scale**2 * float(np.sum(rho)), drho * problem.obs_weight
        # rows that keep their own soft-L1 loss in every pass (biased measurements: a sensor's edge points)
        own = np.isfinite(problem.robust_scale)
        f2 = np.where(own, problem.robust_scale, f_scale) ** 2
        rho_own, drho_own = _robust("soft_l1", problem.obs_weight * np.sum(e * e, axis=1) / f2)
        rho, drho = np.where(own, rho_own, rho), np.where(own, drho_own, drho)
        return 0.5 * float(np.sum(f2 * rho)), drho * problem.obs_weight

    x = np.asarray(x0, dtype=np.float64).copy()
    cost, w = evaluate(x)
    lam = 1e-4
    for it in range(1, max_iterations + 1):
        parts = problem.normal_equations(x, w)
        while True:
            dx = problem.blocks.solve(parts, lam)
            x_new = x + dx
            cost_new, w_new = evaluate(x_new)
            if np.isfinite(cost_new) and cost_new <= cost:
                break
            lam *= 10.0
            if lam > 1e10:
                # Damping that blows up is convergence only where nothing is left to gain: the undamped
                # step promises less than ftol (or less than rounding at a zero-residual optimum).
                # Elsewhere (a wrong or non-smooth model, a start in a NaN region) it is a failure.
                gain = _predicted_gain(problem, parts)
                if gain <= ftol * cost or gain <= ZERO_COST_PX2 * len(problem.obs_weight):
                    return x, cost, it, True, "converged: no step decreases the cost any more"
                return x, cost, it, False, (f"damping blew up at iteration {it}: no step decreases the cost "
                                            f"{cost:.6g} px^2 although the model promises {gain:.3g} px^2 less")
        small_step = np.linalg.norm(dx) <= xtol * (np.linalg.norm(x) + xtol)
        small_gain = cost - cost_new <= ftol * cost
        x, cost, w = x_new, cost_new, w_new
        lam = max(lam / 10.0, 1e-9)
        if callback is not None:
            callback(it, cost)
        if small_step or small_gain:
            return x, cost, it, True, "converged: " + ("step below xtol" if small_step else "cost change below ftol")
    return x, cost, max_iterations, False, (f"maximum number of iterations ({max_iterations}) reached "
                                            f"without converging (cost {cost:.6g} px^2)")


def _predicted_gain(problem: SparseProblem, parts) -> float:
    """Cost decrease the undamped Gauss-Newton step promises at the current point, 0.5 g^T H^-1 g."""
    _, g_group, _, g_board, _ = parts
    blocks = problem.blocks
    step = blocks.solve(parts, 0.0)
    g = np.concatenate([(blocks.to_global.T @ g_group.ravel())[: blocks.n_global], g_board.ravel()])
    return float(-0.5 * g @ step)
