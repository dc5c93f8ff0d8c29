"""Refine camera extrinsics from the operator's keypoints: bundle adjustment with people as the target.

Unknowns: the pose of every camera being refined (6 each), every joint of every frame (3 each) and one
length per bone and operator (a clip may hold several people in turn). Residuals: the confidence-weighted
reprojection error of every confident detection (Cauchy loss, robust to wrong detections) and, per frame
and bone, the deviation of the bone from its operator's length. The cameras not refined stay where the
calibration puts them: they keep its world frame and scale, so at least two must stay fixed. The same fit
with every pose held, run first, gives the "before" of every figure.

What it reports: the cost it minimises, before and after (`RefinementCost`, its three terms), and the error
a user compares, the reprojection RMS of the operator's joints over all cameras, over the refined ones and
per camera, before and after, both times over the same detections (`Refinement`). The two need not move
together: the cost is robust and confidence-weighted and holds bone lengths and a prior, not an RMS.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from cellkit.core.people.lifting import triangulate_clip
from cellkit.core.people.refinement_result import Refinement, RefinementCost, RefinementError, compared_rms
from cellkit.core.geometry import rotation_angle_deg
from cellkit.core.triangulate import undistort_pixels


PRIOR_LEVER_MM = 2000.0


def _cauchy(r: np.ndarray, scale: float) -> np.ndarray:
    """Residuals whose squares sum to the Cauchy cost: r'^2 = s^2 log(1 + (r / s)^2)."""
    return np.sign(r) * scale * np.sqrt(np.log1p((r / scale) ** 2))


def refine_extrinsics(cameras, keypoints: np.ndarray, refine: list[str], bones=(), operators=None,
                      min_confidence: float = 0.3, loss_scale_px: float = 8.0, bone_weight: float = 1.0,
                      max_frames: int | None = None, max_iterations: int = 100, prior_weight: float | None = None,
                      prior_scale_mm: float = 2.0, progress=None) -> Refinement:
    """Bundle-adjust the poses of cameras ``refine`` over the operator's joints.

    Parameters
    ----------
    cameras : sequence of CameraModel (C)
    keypoints : ndarray (C, F, J, 3)
        The operator per camera and frame (distorted px, confidence).
    refine : list of str
        Cameras whose pose is refined; the others hold the world frame and scale.
    bones : sequence of (int, int)
        Joint pairs whose length is constant for one person (e.g. the schema's bones).
    operators : array-like (F,), optional
        Who the operator is in each frame (a track or person id, any labels): one length per bone and
        operator. Default: one operator for the whole clip. Several operators of different heights under
        one length per bone make it wrong (by +-6% on the synthetic cell) and the joints it holds biased;
        the refined cameras that did not move then follow them (benchmarks/drift.py).
    min_confidence : float
        Detections below it are not used.
    loss_scale_px : float
        Cauchy scale of the reprojection residuals, px.
    bone_weight : float
        Weight of 1 mm of bone-length deviation against 1 px of reprojection error.
    max_frames : int, optional
        Use at most this many frames, evenly spread over the clip.
    prior_weight, prior_scale_mm : float
        A robust prior holds every refined camera at its given pose: its centre's move and its turn (as
        the move of a point `PRIOR_LEVER_MM` away), px of cost per mm, under a Cauchy loss at
        ``prior_scale_mm``. A camera that moved pays almost nothing for leaving it (the loss flattens);
        one that did not stays put instead of wandering within what two fixed cameras hold. Default: 10
        when more than one camera is refined, else 0 (the fixed cameras hold a single one; the prior's pull,
        slight as it is, would cost a camera restored from a short clip 0.1 deg).
    max_iterations : int
        Levenberg-Marquardt iterations of each of the two fits from the triangulated joints: the joints and
        bone lengths with the given poses held (the "before" of every figure), then the poses too. Each
        eliminates the joints frame by frame (a Schur complement).
    progress : callable (done, total), optional
        Called before each iteration with (iteration, 2 ``max_iterations``): the first half fits the joints
        to the given poses, the second the poses too; and (total, total) at the end.

    Returns
    -------
    Refinement
        The cameras, the cost before and after term by term, and the reprojection RMS before and after
        over one set of detections (which, and why: `Refinement`).

    Raises
    ------
    RefinementError
        A camera name not in the rig, fewer than two fixed cameras, fewer than 20 frames with joints, or
        ``operators`` of another length than the clip.
    """
    names = [c.name for c in cameras]
    refine = list(refine)
    unknown = [n for n in refine if n not in names]
    if unknown:
        raise RefinementError(f"no camera {', '.join(unknown)} in the calibration (cameras: {', '.join(names)})")
    free = [names.index(n) for n in refine]
    prior_weight = (10.0 if len(free) > 1 else 0.0) if prior_weight is None else float(prior_weight)
    if len(cameras) - len(free) < 2:
        raise RefinementError(f"refining {len(free)} of {len(cameras)} cameras leaves fewer than two fixed: the fixed "
                              "cameras keep the calibration's world frame and scale, two at least are needed")
    kp = np.asarray(keypoints, dtype=np.float64)
    C, F, J = kp.shape[:3]
    operators = np.zeros(F, int) if operators is None else np.asarray(operators)
    if operators.shape != (F,):
        raise RefinementError(f"operators must name the operator of each of the {F} frames, "
                              f"got shape {operators.shape}")
    operators = np.unique(operators, return_inverse=True)[1].ravel()
    if max_frames is not None and F > max_frames:
        pick = np.linspace(0, F - 1, max_frames).round().astype(int)
        kp, operators = kp[:, pick], operators[pick]
        F = kp.shape[1]
    start = triangulate_clip(cameras, kp, min_confidence=min_confidence).joints
    obs = (kp[..., 2] >= min_confidence) & np.isfinite(start).all(-1)[None]
    frames = np.flatnonzero(obs.any(0).any(1))
    if len(frames) < 20:
        raise RefinementError(f"only {len(frames)} frames have joints seen by two cameras; 20 at least are needed")
    kp, start, obs, operators = kp[:, frames], start[frames], obs[:, frames], operators[frames]
    F = len(frames)
    und = np.stack([undistort_pixels(kp[c, ..., :2].reshape(-1, 2), cam.K, cam.dist).reshape(F, J, 2)
                    for c, cam in enumerate(cameras)])
    placed = np.isfinite(start).all(-1)                      # (F, J) joints that are unknowns
    pidx = -np.ones((F, J), dtype=int)
    pidx[placed] = np.arange(placed.sum())
    n_pts = int(placed.sum())
    oc, of, oj = np.nonzero(obs & placed[None])
    w_obs = kp[oc, of, oj, 2]
    uv_obs = und[oc, of, oj]
    bones = [(a, b) for a, b in bones if a < J and b < J]
    # one length unknown per (operator, bone) that the clip shows: bk indexes them, kb names their bone
    bf, bk, kb, lengths0 = [], [], [], []
    for op in np.unique(operators):
        for a, b in bones:
            both = np.flatnonzero(placed[:, a] & placed[:, b] & (operators == op))
            if len(both):
                bf.append(both)
                bk.append(np.full(len(both), len(kb)))
                kb.append((a, b))
                lengths0.append(np.median(np.linalg.norm(start[both, a] - start[both, b], axis=-1)))
    bf, bk = (np.concatenate(v) if v else np.zeros(0, int) for v in (bf, bk))
    ba = np.array([kb[k][0] for k in bk], dtype=int)
    bb = np.array([kb[k][1] for k in bk], dtype=int)
    lengths0 = np.array(lengths0)
    n_cam = 6 * len(free)
    slot = {c: i for i, c in enumerate(free)}
    sw = np.sqrt(bone_weight)
    n_obs, n_b = len(oc), len(bk)
    obs_rows = np.arange(n_obs)

    def posed(x):
        """Every camera with the free ones at the (Rodrigues vector, t) of ``x``, and dR/d(rvec) (3, 3, 3) of each."""
        out, jacs = [], {}
        for c, cam in enumerate(cameras):
            if c in slot:
                v = x[6 * slot[c]: 6 * slot[c] + 6]
                R, jac = cv2.Rodrigues(v[:3])
                out.append(replace(cam, R=R, t=v[3:].copy()))
                jacs[c] = jac.reshape(3, 3, 3)        # [k] = dR / d rvec_k
            else:
                out.append(cam)
        return out, jacs

    def project(x):
        X = x[n_cam: n_cam + 3 * n_pts].reshape(-1, 3)
        cams, jacs = posed(x)
        proj, P_all = np.empty((n_obs, 2)), np.empty((n_obs, 3))
        for c, cam in enumerate(cams):
            m = oc == c
            P = X[pidx[of[m], oj[m]]] @ cam.R.T + cam.t
            P_all[m] = P
            proj[m] = (P[:, :2] / P[:, 2:3]) @ cam.K[:2, :2].T + cam.K[:2, 2]
        return X, proj, P_all, cams, jacs

    centers0 = {c: cameras[c].center for c in free}
    rvec0 = {c: cv2.Rodrigues(cameras[c].R)[0].ravel() for c in free}

    def prior(x, cams, jacs):
        """Per free camera: its turn (rad x PRIOR_LEVER_MM) and the move of its centre (t + R c0 = -R (c - c0),
        mm) from the given pose, times ``prior_weight``, and their Jacobian (6, 6) per camera."""
        out, jac = [], []
        for c in free:
            v = x[6 * slot[c]: 6 * slot[c] + 6]
            e = np.r_[PRIOR_LEVER_MM * (v[:3] - rvec0[c]), v[3:] + cams[c].R @ centers0[c]]
            d = np.zeros((6, 6))
            d[:3, :3] = PRIOR_LEVER_MM * np.eye(3)
            d[3:, :3] = np.einsum("kij,j->ik", jacs[c], centers0[c])
            d[3:, 3:] = np.eye(3)
            out.append(prior_weight * e)
            jac.append(prior_weight * d)
        return (np.concatenate(out) if out else np.zeros(0)), jac

    def residuals(x):
        X, proj, _, cams, jacs = project(x)
        r = np.nan_to_num((w_obs[:, None] * (proj - uv_obs)).ravel(), nan=0.0)
        L = x[n_cam + 3 * n_pts:]
        r_b = sw * (np.linalg.norm(X[pidx[bf, ba]] - X[pidx[bf, bb]], axis=-1) - L[bk]) if n_b else np.zeros(0)
        return np.concatenate([_cauchy(r, loss_scale_px), r_b, _cauchy(prior(x, cams, jacs)[0], prior_scale_mm)])

    G = n_cam + len(kb)                                     # global unknowns: free poses, bone lengths
    by_camera = [np.flatnonzero(oc == c) for c in range(C)]
    by_bone = [np.flatnonzero(bk == k) for k in range(len(kb))]

    def linearised(x):
        """Residuals and the Jacobian's blocks: per frame (points) and global (poses, lengths), accumulated
        into the normal equations U (F, 3J, 3J), W (F, 3J, G), V (G, G), b (F, 3J), c (G)."""
        X, proj, P, cams, jacs = project(x)
        r = np.nan_to_num(w_obs[:, None] * (proj - uv_obs), nan=0.0)
        u = r / loss_scale_px
        with np.errstate(divide="ignore", invalid="ignore"):
            d_loss = np.where(np.abs(u) > 1e-6, np.abs(u) / ((1.0 + u * u) * np.sqrt(np.log1p(u * u))), 1.0)
        r = _cauchy(r, loss_scale_px)
        Ks, Rs = np.stack([c.K for c in cams])[oc], np.stack([c.R for c in cams])[oc]
        iz = 1.0 / P[:, 2]
        d_pi = np.zeros((n_obs, 2, 3))                       # d pixel / d camera-frame point
        d_pi[:, 0, 0], d_pi[:, 0, 1] = Ks[:, 0, 0] * iz, Ks[:, 0, 1] * iz
        d_pi[:, 0, 2] = -(Ks[:, 0, 0] * P[:, 0] + Ks[:, 0, 1] * P[:, 1]) * iz * iz
        d_pi[:, 1, 1], d_pi[:, 1, 2] = Ks[:, 1, 1] * iz, -Ks[:, 1, 1] * P[:, 1] * iz * iz
        d_pi *= (w_obs[:, None] * d_loss)[:, :, None]
        d_X = d_pi @ Rs                                      # (n_obs, 2, 3)
        d_g = np.zeros((n_obs, 2, G))
        Xo = X[pidx[of, oj]]
        for c in free:
            m = obs_rows[oc == c]
            dP_dr = np.einsum("kij,nj->nik", jacs[c], Xo[m])   # (n, 3, 3): d P / d rvec_k
            d_g[m, :, 6 * slot[c]: 6 * slot[c] + 6] = np.concatenate([d_pi[m] @ dP_dr, d_pi[m]], axis=-1)
        U = np.zeros((F, J, J, 3, 3))
        W = np.zeros((F, J, 3, G))
        bvec = np.zeros((F, J, 3))
        d_Xt = d_X.transpose(0, 2, 1)
        uu, wu, bu = d_Xt @ d_X, d_Xt @ d_g, (d_Xt @ r[..., None])[..., 0]
        for m in by_camera:                                   # a camera sees each joint of a frame once
            U[of[m], oj[m], oj[m]] += uu[m]
            W[of[m], oj[m]] += wu[m]
            bvec[of[m], oj[m]] += bu[m]
        flat_g = d_g.reshape(-1, G)
        V = flat_g.T @ flat_g
        cvec = flat_g.T @ r.ravel()
        X_now = X
        r_b = np.zeros(0)
        if n_b:
            L = x[n_cam + 3 * n_pts:]
            diff = X_now[pidx[bf, ba]] - X_now[pidx[bf, bb]]
            length = np.linalg.norm(diff, axis=-1)
            r_b = sw * (length - L[bk])
            e = sw * diff / np.maximum(length, 1e-9)[:, None]
            ee = e[:, :, None] * e[:, None, :]
            for k, m in enumerate(by_bone):                   # one bone joins a frame's two joints once
                f, a, b, g = bf[m], ba[m], bb[m], n_cam + k
                U[f, a, a] += ee[m]
                U[f, b, b] += ee[m]
                U[f, a, b] -= ee[m]
                U[f, b, a] -= ee[m]
                W[f, a, :, g] -= sw * e[m]
                W[f, b, :, g] += sw * e[m]
                bvec[f, a] += e[m] * r_b[m, None]
                bvec[f, b] -= e[m] * r_b[m, None]
                V[g, g] += sw * sw * len(m)
                cvec[g] -= sw * r_b[m].sum()
        e, d_e = prior(x, cams, jacs)
        if len(e):
            u = e / prior_scale_mm
            with np.errstate(divide="ignore", invalid="ignore"):
                d_loss_p = np.where(np.abs(u) > 1e-6, np.abs(u) / ((1.0 + u * u) * np.sqrt(np.log1p(u * u))), 1.0)
            e = _cauchy(e, prior_scale_mm)
            for i, c in enumerate(free):
                block = slice(6 * slot[c], 6 * slot[c] + 6)
                Jp = d_loss_p[6 * i: 6 * i + 6, None] * d_e[i]
                V[block, block] += Jp.T @ Jp
                cvec[block] += Jp.T @ e[6 * i: 6 * i + 6]
        U = U.transpose(0, 1, 3, 2, 4).reshape(F, 3 * J, 3 * J)
        cost = 0.5 * (float(np.sum(r * r)) + float(np.sum(r_b * r_b)) + float(np.sum(e * e)))
        return cost, U, W.reshape(F, 3 * J, G), V, bvec.reshape(F, 3 * J), cvec

    def cost_of(x):
        res = residuals(x)
        return 0.5 * float(res @ res)

    def cost_parts(x) -> RefinementCost:
        sq = residuals(x) ** 2
        k = 2 * n_obs
        return RefinementCost(0.5 * float(sq[:k].sum()), 0.5 * float(sq[k: k + n_b].sum()),
                              0.5 * float(sq[k + n_b:].sum()))

    def step(x, parts, lam, hold_poses):
        """The Levenberg-Marquardt step from ``x`` (the poses held where ``hold_poses``)."""
        _, U, W, V, bvec, cvec = parts
        Ud = U + (lam * np.einsum("fii->fi", U) + 1e-6)[..., None] * np.eye(3 * J)
        UW = np.linalg.solve(Ud, np.concatenate([W, bvec[..., None]], axis=-1))
        Wf = W.reshape(-1, G)
        S = V + lam * np.diag(np.diag(V)) + 1e-9 * np.eye(G) - Wf.T @ UW[..., :G].reshape(-1, G)
        rhs = -cvec + Wf.T @ UW[..., G].ravel()
        dg = np.zeros(G)
        g = slice(n_cam if hold_poses else 0, G)      # S over the kept globals: their Schur complement
        if G > g.start:
            dg[g] = np.linalg.solve(S[g, g], rhs[g])
        dp = -UW[..., G] - UW[..., :G] @ dg                    # (F, 3J)
        new = x.copy()
        new[:n_cam] += dg[:n_cam]
        new[n_cam + 3 * n_pts:] += dg[n_cam:]
        new[n_cam: n_cam + 3 * n_pts] += dp.reshape(F, J, 3)[placed].ravel()
        return new

    x0 = np.concatenate([np.concatenate([np.r_[cv2.Rodrigues(cameras[c].R)[0].ravel(), cameras[c].t] for c in free])
                         if free else np.zeros(0), start[placed].ravel(), lengths0])

    def errors(x):
        """Reprojection error of every detection, undistorted px."""
        return np.linalg.norm(project(x)[1] - uv_obs, axis=-1)

    def solve(x, hold_poses, on_iteration):
        """Levenberg-Marquardt from ``x``: (x, message, success)."""
        lam, message, success = 1e-3, f"maximum number of iterations ({max_iterations}) reached", False
        parts = linearised(x)
        for iteration in range(max_iterations):
            on_iteration(iteration)
            while True:
                trial = step(x, parts, lam, hold_poses)
                trial_cost = cost_of(trial)
                if np.isfinite(trial_cost) and trial_cost <= parts[0]:
                    break
                lam *= 10.0
                if lam > 1e8:
                    break
            if lam > 1e8:
                return x, "converged: no step decreases the cost", True
            gain = parts[0] - trial_cost
            x, lam = trial, max(lam / 10.0, 1e-9)
            parts = linearised(x)
            if gain <= 1e-7 * parts[0]:
                return x, "converged: cost change below 1e-7", True
        return x, message, success

    # before: the given calibration with the joints and lengths fitted to it (its poses held). The
    # triangulated joints are no "before": their bone term alone is thousands of times the fitted one. The
    # refinement starts from the triangulated joints too, not from the held fit: where the data hold an unmoved
    # refined camera only loosely the start decides where in that valley it ends (cam6 of
    # test_several_operators_each_keep_their_own_bones: 0.003 deg from here, 0.034 from the held fit).
    tick = (lambda i: None) if progress is None else (lambda i: progress(i, 2 * max_iterations))
    held, _, _ = solve(x0, True, tick)
    x, message, success = solve(x0, False, lambda i: tick(max_iterations + i))
    if progress is not None:
        progress(2 * max_iterations, 2 * max_iterations)
    new, _ = posed(x)
    rot, move = {}, {}
    for c in free:
        rot[names[c]] = float(rotation_angle_deg(new[c].R, cameras[c].R))
        move[names[c]] = float(np.linalg.norm(new[c].center - cameras[c].center))
    gate = 3.0 * loss_scale_px
    compared, rms = compared_rms(errors(held), errors(x), gate)
    free_obs = np.isin(oc, free)
    per_camera = {names[c]: rms(oc == c) for c in range(C)}
    return Refinement(tuple(new), tuple(refine), rot, move, rms(np.ones(n_obs, bool)), F, success, message,
                      (cost_parts(held), cost_parts(x)), rms(free_obs), rms(~free_obs), per_camera,
                      int(compared.sum()), n_obs, gate)
