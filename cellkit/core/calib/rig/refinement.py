"""The pipeline's bundle-adjustment passes: whole views rejected by their RMS, then the point sensors (depth) added."""

from __future__ import annotations

import numpy as np

from cellkit.core.calib.metrics import per_set_rms


def bundle_with_view_rejection(corners, board, K0, dist0, rig, closeups, ref, fix_intrinsics, fit_k3,
                               sigma: float = 5.0, rounds: int = 2, models=None, simpler=(False, False)):
    """Bundle adjustment, then drop whole views whose RMS is an outlier among the camera's views and refine again.

    A view can be consistently off by a pixel (a small, oblique board that the detector places with a
    bias) without any single corner looking like an outlier to the robust loss; left in, such views pull
    the principal points and with them the camera orientations. Each camera is judged against its own
    views and noise (`BundleResult.noise_px` of its synchronised views): one threshold for all cameras
    took 7 of 20 views from a camera with 1 px noise among 0.15 px ones. The spread assumed is at least
    what the noise alone gives a view's RMS, sigma / sqrt(2 n) for n corners of per-coordinate noise
    sigma. At most a fifth of a camera's views go per round, so no camera is starved.
    """

    # looked up at each call (tests stand a capped bundle adjustment in for it)
    from cellkit.core.calib.adjustment.bundle import bundle_adjust
    from cellkit.core.calib.adjustment.problem import BundleProblem
    from cellkit.core.calib.intrinsics import robust_threshold

    start = (K0, dist0, rig.R, rig.t, rig.board_R, rig.board_t)
    rejected: list[tuple[int, int, float]] = []
    for round_ in range(rounds + 1):
        result = bundle_adjust(BundleProblem(corners, board, *start, closeups=closeups, reference=ref,
                                             held=fix_intrinsics, fit_k3=fit_k3, models=models,
                                             square_pixels=simpler[0], centred=simpler[1]))
        if round_ == rounds:
            break
        view_rms = per_set_rms(result.residuals)
        n_corners = np.isfinite(result.residuals).all(axis=-1).sum(axis=-1)
        drop = np.zeros(view_rms.shape, dtype=bool)
        for c in range(view_rms.shape[0]):
            seen = n_corners[c] > 0
            floor = result.noise_px[c, 0] / np.sqrt(2.0 * np.median(n_corners[c, seen])) if seen.any() else 0.0
            limit = robust_threshold(view_rms[c], sigma, min_spread=floor)
            over = np.flatnonzero(np.nan_to_num(view_rms[c], nan=0.0) > limit)
            budget = int(np.isfinite(view_rms[c]).sum()) // 5
            drop[c, over[np.argsort(-view_rms[c, over])][:budget]] = True
        if not drop.any():
            break
        rejected += [(int(c), int(k), float(view_rms[c, k])) for c, k in np.argwhere(drop)]
        corners = np.where(drop[..., None, None], np.nan, corners)
        start = (result.K, result.dist, result.R, result.t, result.board_R, result.board_t)
    return result, rejected


def bundle_with_sensors(result, rejected, point_sensors, sensor_pass, cameras, corners, board, closeups, ref, held,
                        fit_k3, models, simpler=(False, False)):
    """The colour solution ``result`` refined once more with the point sensors ``point_sensors(cameras(result),
    board_R, board_t)`` returns (``result`` itself when none), the views ``rejected`` left out."""
    from cellkit.core.calib.adjustment.bundle import bundle_adjust
    from cellkit.core.calib.adjustment.problem import BundleOptions, BundleProblem

    sensors = tuple(point_sensors(cameras(result), result.board_R, result.board_t) or ())
    if not sensors:
        return result
    problem = BundleProblem(without_views(corners, rejected), board, result.K, result.dist, result.R, result.t, result.board_R, result.board_t,
                            closeups=closeups, reference=ref, held=held, fit_k3=fit_k3, models=models, sensors=sensors,
                            square_pixels=simpler[0], centred=simpler[1])
    return bundle_adjust(problem, BundleOptions(sensor_pass=sensor_pass))



def without_views(corners: np.ndarray, rejected) -> np.ndarray:
    """``corners`` (C, S, P, 2) with the views ``rejected`` ((camera, set, rms) each) set to NaN: they stay out."""
    kept = corners.copy()
    for c, k, _ in rejected:
        kept[c, k] = np.nan
    return kept
