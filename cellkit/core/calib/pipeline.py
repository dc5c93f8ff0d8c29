"""The calibration pipeline: intrinsics -> pair graph -> chained poses -> global refinement -> metrics."""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from cellkit.core.calib.board import Board, usable_corners
from cellkit.core.calib.calibration import Calibration, CameraModel, PairResult
from cellkit.core.calib.gates import require_converged, require_usable, sanity_warnings, stereo_warnings
from cellkit.core.calib.lens_choice import compare_lens_models, lens_choice_warnings
from cellkit.core.calib.half_turn import half_turn_metrics, half_turn_warnings, settle_rig_half_turns
from cellkit.core.errors import CalibrationError
from cellkit.core.calib.intrinsics import (IntrinsicsResult, calibrate_intrinsics, compare_intrinsics,
                                           estimate_board_poses)
from cellkit.core.calib.camera_choices import camera_models, factory_in_models, held_cameras
from cellkit.core.calib.lens_fit import (fold_warnings, lens_fit_metrics, lens_warnings, pinhole_corners,
                                         pinhole_view)
from cellkit.core.calib.metrics import cross_camera_mse, per_camera_rms, rms
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.refinement import bundle_with_sensors, bundle_with_view_rejection
from cellkit.core.calib.evaluation.rigidity import board_rigidity
from cellkit.core.calib.adjustment.uncertainty import tilt_spread_deg, uncertainty_warnings
from cellkit.core.lens import DEFAULT_MODEL

METHODS = ("ba", "pso")
Progress = Callable[[str, float], None]


@dataclass(frozen=True)
class CalibrationRun:
    """Everything one calibration produced, for reports and the review widgets.

    Parameters
    ----------
    calibration : Calibration
        The refined rig (what gets written to ``calibration.json``).
    initial : Calibration
        The rig chained along the spanning tree, before global refinement.
    residuals : ndarray, shape (C, S, P, 2), px
        Reprojected minus detected corners in the final solution (NaN where unseen), outliers included; in
        each view's detected corner order (a half-turned view's are reversed back).
    outliers : ndarray, shape (C, S, P), bool
        Corners the refinement left out (gross detection errors, views rejected whole); the metrics
        are computed without them.
    board_R : ndarray, shape (S, 3, 3)
        Board -> world rotation of each set (NaN for sets no camera used).
    board_t : ndarray, shape (S, 3), mm
    tree : tuple of (str, str)
        The spanning-tree edges (parent, child) the initial poses were chained along.
    graph : object
        The `cellkit.core.calib.pairs.PairGraph` (co-visibility, stereo results, disabled edges).
    intrinsics : tuple of IntrinsicsResult
        Per-camera intrinsics before refinement, in camera order.
    sensors : tuple of SensorFit
        The point sensors' fits (`cellkit.core.calib.adjustment.board_points.SensorFit`) when ``point_sensors`` gave any.
    """

    calibration: Calibration
    initial: Calibration
    residuals: np.ndarray
    outliers: np.ndarray
    board_R: np.ndarray
    board_t: np.ndarray
    tree: tuple[tuple[str, str], ...]
    graph: object
    intrinsics: tuple[IntrinsicsResult, ...]
    sensors: tuple = ()

    @property
    def warnings(self) -> tuple[str, ...]:
        """What the caller should show about this calibration (each names the camera it concerns)."""
        return self.calibration.warnings


MIN_VIEW_CORNERS = 6


def _clean_corners(corners: np.ndarray, board: Board) -> np.ndarray:
    """NaN/inf never reach the solvers: a corner with a non-finite coordinate becomes unseen, and a view
    left with fewer than `MIN_VIEW_CORNERS` corners, or with its corners on one line (no board pose),
    becomes unseen as a whole. Partial views (ChArUco boards, corners removed by hand) keep the rest."""
    finite = np.isfinite(corners).all(axis=-1, keepdims=True)
    cleaned = np.where(finite, corners, np.nan)
    enough = usable_corners(cleaned, board, MIN_VIEW_CORNERS)
    return np.where(enough[..., None, None], cleaned, np.nan)


def calibrate_cameras(observations: Observations, board: Board, factory: dict | None = None,
                      fix_intrinsics: bool | Sequence[bool] = False,
                      models: Sequence[str] | None = None) -> tuple[IntrinsicsResult, ...]:
    """Intrinsics of every camera from its close-ups plus its synchronised views.

    A camera that never sees the board, or sees it too rarely, is a `CalibrationError` naming it.
    ``models`` gives each camera's lens model (radtan by default); ``fix_intrinsics`` (all cameras or
    one flag per camera) holds only cameras that have factory values.
    """
    models = models or (DEFAULT_MODEL,) * len(observations.cameras)
    fix = np.broadcast_to(np.asarray(fix_intrinsics, dtype=bool), (len(observations.cameras),))
    cleaned = replace(observations, corners=_clean_corners(observations.corners, board))
    results = []
    for c, name in enumerate(observations.cameras):
        views = cleaned.views(c)
        n_seen = int(np.isfinite(views).all(axis=-1).any(axis=-1).sum())
        if n_seen == 0:
            raise CalibrationError(f"camera '{name}' never sees the board (at least {MIN_VIEW_CORNERS} corners, not on one "
                                   "line) in any capture")
        K0, dist0 = (factory or {}).get(name, (None, None))
        try:
            results.append(calibrate_intrinsics(views, board, observations.image_sizes[c], K0=K0, dist0=dist0,
                                                fix_intrinsics=bool(fix[c]) and K0 is not None, model=models[c]))
        except CalibrationError as exc:
            raise CalibrationError(f"camera '{name}': {exc}") from None
    return tuple(results)


def _closeup_count(observations: Observations, name: str) -> int:
    closeups = observations.closeups.get(name)
    return 0 if closeups is None else len(closeups)


def calibrate_rig(
    observations: Observations,
    board: Board,
    *,
    method: str = "ba",
    reference: str | None = None,
    disabled_pairs: frozenset = frozenset(),
    factory: dict | None = None,
    fix_intrinsics: bool | Collection[str] = False,
    progress: Progress | None = None,
    lens: str | Mapping[str, str] = DEFAULT_MODEL,
    point_sensors: Callable[[tuple, np.ndarray, np.ndarray], Sequence] | None = None,
    sensor_pass: str = "joint",
) -> CalibrationRun:
    """Calibrate a rig from corner observations.

    Parameters
    ----------
    observations : Observations
        Corners (C, S, P, 2) of the synchronised sets plus optional close-ups per camera.
    board : Board
        Any board but a square checkerboard; one that looks the same after a half turn has its corner
        orders settled across cameras by geometry (`cellkit.core.calib.half_turn`; ``metrics["half_turns"]``).
    method : {"ba", "pso"}
        Global refinement: joint bundle adjustment (default) or the seed's particle swarm.
    reference : str, optional
        Camera whose frame is the world frame; the first camera by default.
    disabled_pairs : frozenset of (str, str)
        Pair-graph edges the user switched off.
    factory : dict of str -> (K (3, 3), dist (n,)), optional
        Factory intrinsics (in the camera's lens model), used as the initial guess (or held fixed with
        ``fix_intrinsics``).
    fix_intrinsics : bool or collection of str
        Hold the intrinsics of every camera that has factory values (True) or of the cameras named
        (each must have factory values); the others are calibrated.
    progress : callable(stage: str, fraction: float), optional
    lens : str or dict of str -> str
        Lens model of every camera ("radtan", "rational", "fisheye"), or per camera (radtan where
        not named).
    point_sensors : callable(cameras, board_R, board_t) -> sequence of PointSensor, optional
        Sensors on the cameras that measure board points (the depth cameras of RGB-D cameras,
        `cellkit.core.sensors.depth_joint.depth_point_sensor`). Called (method "ba" only) with the colour
        solution: its cameras (CameraModel, observation order) and board -> world poses (S, 3, 3), (S, 3);
        when it returns sensors, the bundle adjustment is run once more from that solution with them
        (`bundle_adjust(sensors=..., sensor_pass=...)`) and their fits are ``CalibrationRun.sensors``.
    sensor_pass : {"joint", "second_stage"}
        See `cellkit.core.calib.adjustment.bundle.bundle_adjust`.

    Returns
    -------
    CalibrationRun
        Its calibration's ``metrics["warnings"]`` names cameras whose focal length is poorly
        determined or whose views lack tilt diversity (`cellkit.core.calib.adjustment.uncertainty`), whose lens
        model misfits the lens or folds inside the image (`cellkit.core.calib.lens_fit`), and says
        when the bundle adjustment's robust pass or a pair's stereo fit did not converge (kind
        "not_converged").

    Raises
    ------
    CalibrationError
        Among others when the bundle adjustment's final pass does not converge.
    """
    from cellkit.core.calib.pairs import initial_rig

    report = progress or (lambda stage, fraction: None)
    if method not in METHODS:
        raise CalibrationError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    board.require_orderable()
    names = observations.cameras
    if not names:
        raise CalibrationError("no camera to calibrate")
    reference = reference or names[0]
    ref = observations.index(reference)
    models = camera_models(names, lens)
    held = held_cameras(names, factory or {}, fix_intrinsics)
    if method == "pso" and set(models) != {DEFAULT_MODEL}:
        raise CalibrationError("--method pso models radtan lenses only; use --method ba for rational or fisheye cameras")
    corners = _clean_corners(observations.corners, board)
    obs = Observations(names, observations.image_sizes, corners, observations.set_times_ms, observations.closeups)

    report("intrinsics", 0.0)
    intrinsics = calibrate_cameras(obs, board, factory_in_models(factory or {}, names, models), held, models)
    turns, intrinsics = settle_rig_half_turns(obs, board, intrinsics)
    corners = turns.corners
    obs = Observations(names, observations.image_sizes, corners, observations.set_times_ms, observations.closeups)
    report("pair graph", 0.3)
    pin_obs, pin_intrinsics = pinhole_view(obs, intrinsics)
    rig = initial_rig(pin_obs, board, list(pin_intrinsics), reference, frozenset(disabled_pairs))
    K0 = np.stack([r.K for r in intrinsics])
    dist0 = [r.dist for r in intrinsics]
    initial_cams = _cameras(obs, K0, dist0, rig.R, rig.t, intrinsics)
    report(f"refinement ({method})", 0.5)
    if method == "ba":
        closeups = {}
        for c, name in enumerate(names):
            n = _closeup_count(obs, name)
            if n:
                closeups[c] = (obs.closeups[name], intrinsics[c].board_R[:n], intrinsics[c].board_t[:n])
        # k3 stays free for each radtan camera whose intrinsics step found data to support it
        fit_k3 = np.array([m == "radtan" and d[4] != 0 for m, d in zip(models, dist0)])
        result, rejected = bundle_with_view_rejection(corners, board, K0, dist0, rig, closeups, ref, held,
                                                       fit_k3=fit_k3, models=models)
        if point_sensors is not None:
            cameras = lambda r: tuple(_cameras(obs, r.K, r.dist, r.R, r.t, intrinsics))  # noqa: E731
            result = bundle_with_sensors(result, rejected, point_sensors, sensor_pass, cameras, corners, board,
                                         closeups, ref, held, fit_k3, models)
        K, dist, R, t, std = result.K, result.dist, result.R, result.t, result.std
        board_R, board_t, residuals = result.board_R, result.board_t, result.residuals
        outliers = result.outliers.copy()
        for c, k, _ in rejected:
            outliers[c, k] = True
    else:
        rejected = []
        from cellkit.core.calib.pso import pso_refine

        result = pso_refine(corners, board, K0, dist0, rig.R, rig.t, rig.board_R, rig.board_t, reference=ref)
        K, dist, R, t, std = K0, dist0, result.R, result.t, None
        board_R, board_t, residuals = result.board_R, result.board_t, result.residuals
        outliers = np.zeros(residuals.shape[:3], dtype=bool)
    report("metrics", 0.9)
    inliers = np.where(outliers[..., None], np.nan, residuals)
    cams = _cameras(obs, K, dist, R, t, intrinsics, inliers, std)
    spread = _tilt_spreads(obs, board, K, dist, outliers, held, models)
    warnings = uncertainty_warnings(cams, spread) + stereo_warnings(rig, method) + half_turn_warnings(turns, names)
    lens_metrics = lens_fit_metrics(obs, board, cams, intrinsics, residuals, outliers,
                                    result.closeup_residuals if method == "ba" else {})
    warnings += lens_warnings(cams, [lens_metrics["radial_residual_px"][n] for n in names],
                              lens_metrics.pop("rejected_zones")) + fold_warnings(cams)
    comparisons = [{} if held[c] else compare_lens_models(obs.views(c), board, obs.image_sizes[c], models[c])
                   for c in range(len(names))]
    warned = {w["camera"] for w in warnings if w["kind"] == "lens_misfit"}  # one misfit warning a camera
    warnings += [w for w in lens_choice_warnings(names, models, comparisons, [c.rms_px for c in cams])
                 if w["camera"] not in warned]
    if method == "ba":
        require_converged(result, [w["message"] for w in warnings if w["kind"] == "tilt_diversity"])
        if not result.robust_converged:
            warnings.append({"camera": None, "kind": "not_converged", "message": (
                f"bundle adjustment: the robust pass did not converge ({result.message}); the final pass "
                "did, but the outlier corners were picked from an unconverged fit")})
    pairs, initial_mse = _pair_results(corners, board, rig, cams, initial_cams)
    # caliscope's score: corners triangulated from every camera that saw them against the board's shape
    rigidity = board_rigidity(corners, board, cams).summary()
    warnings += sanity_warnings(cams, pairs, rigidity, board, held)
    require_usable(rigidity, board, warnings, lambda: board_rigidity(np.where(outliers[..., None], np.nan, corners),
                                                                      board, cams).summary())
    rms_cam = per_camera_rms(inliers)
    metrics = {
        "rms_px": float(rms(inliers)),
        "n_outlier_corners": int(outliers.sum()),
        "per_camera_rms_px": {n: float(v) for n, v in zip(names, rms_cam)},
        "method": method,
        "tree": [list(edge) for edge in rig.tree_names],
        "n_sets": int(obs.n_sets),
        "intrinsics_rms_px": {n: float(r.rms_px) for n, r in zip(names, intrinsics)},
        "pair_mse_initial_px2": initial_mse,
        "rejected_views": [{"camera": names[c], "set": int(k), "rms_px": float(v)} for c, k, v in rejected],
        **half_turn_metrics(board, turns, names),
        "tilt_spread_deg": {n: v for n, v in zip(names, spread)},
        "lens_models": dict(zip(names, models)),
        "lens_model_rms_px": {n: rms for n, rms in zip(names, comparisons) if rms},
        **lens_metrics,
        "warnings": warnings,
        "board_rigidity": rigidity,
    }
    if method == "ba":
        metrics["residual_sigma_px"] = result.sigma_px
        metrics["noise_px"] = {n: {"sets": float(v[0]), "closeups": float(v[1])}
                               for n, v in zip(names, result.noise_px)}
    if factory:
        metrics["factory_comparison"] = {
            n: compare_intrinsics(r, *factory[n]) for n, r in zip(names, intrinsics) if n in factory
        }
    calibration = Calibration(board, reference, tuple(cams), tuple(pairs), metrics)
    initial = Calibration(board, reference, tuple(initial_cams), tuple(pairs), {"method": "chained"})
    report("done", 1.0)
    # residuals and outliers in each view's detected corner order, as the review widgets draw them
    residuals, outliers = residuals.copy(), outliers.copy()
    residuals[turns.turned] = residuals[turns.turned][:, ::-1]
    outliers[turns.turned] = outliers[turns.turned][:, ::-1]
    return CalibrationRun(calibration, initial, residuals, outliers, board_R, board_t, tuple(rig.tree_names), rig.graph,
                          intrinsics, result.sensors if method == "ba" else ())


def _tilt_spreads(obs, board, K, dist, outliers, held, models) -> list[float]:
    """`tilt_spread_deg` of each camera's views (close-ups and kept sets), posed with the final intrinsics.

    Poses from the intrinsics step would do when its intrinsics are right, but near-parallel views are
    exactly when they are not (fx 2243 px for a true 900 measured), and wrong intrinsics tilt the poses.
    Intrinsics held at factory values do not rest on the views: NaN (no check) for them.
    """
    out = []
    for c, name in enumerate(obs.cameras):
        if held[c]:
            out.append(float("nan"))
            continue
        kept = np.where(outliers[c].all(axis=-1)[:, None, None], np.nan, obs.corners[c])
        closeups = obs.closeups.get(name)
        views = kept if closeups is None or len(closeups) == 0 else np.concatenate([closeups, kept])
        out.append(tilt_spread_deg(estimate_board_poses(views, board, K[c], dist[c], models[c])[0]))
    return out


def _cameras(obs, K, dist, R, t, intrinsics, residuals=None, std=None) -> list[CameraModel]:
    rms_cam = per_camera_rms(residuals) if residuals is not None else [r.rms_px for r in intrinsics]
    seen = obs.seen.sum(axis=1)
    return [
        CameraModel(name, tuple(obs.image_sizes[c]), np.asarray(K[c]), np.asarray(dist[c]), np.asarray(R[c]),
                    np.asarray(t[c]), float(rms_cam[c]), int(seen[c]) + _closeup_count(obs, name),
                    std[c] if std else None, intrinsics[c].model)
        for c, name in enumerate(obs.cameras)
    ]


def _pair_results(corners, board, rig, cams, initial_cams) -> tuple[list[PairResult], dict[str, float]]:
    """Pair results with the final cross-camera MSE, and the same MSE for the chained start (Table 5.1)."""
    index = {c.name: i for i, c in enumerate(cams)}
    out, initial = [], {}
    for pair in rig.pairs:
        a, b = index[pair.a], index[pair.b]
        # the board pose comes from camera a's PnP, which OpenCV runs on pinhole views for fisheye lenses
        pin_a, pin_cam = pinhole_corners(corners[a], cams[a])
        final = cross_camera_mse(pin_a, corners[b], board, pin_cam, cams[b])
        pin_a, pin_cam = pinhole_corners(corners[a], initial_cams[a])
        initial[f"{pair.a}-{pair.b}"] = cross_camera_mse(pin_a, corners[b], board, pin_cam, initial_cams[b])
        out.append(PairResult(pair.a, pair.b, pair.n_shared, pair.rms_px, final, pair.enabled))
    return out, initial
