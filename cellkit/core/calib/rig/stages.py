"""The stages of a rig calibration, each taking what the one before produced.

`RigProblem` says what is calibrated from what (cameras, lens models, held intrinsics, the reference); then

    fit_intrinsics -> chain_poses -> refine_rig -> (`cellkit.core.calib.rig.assessment.assess_rig`)

`cellkit.core.calib.pipeline.calibrate_rig` runs them and reports progress between them.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from cellkit.core.calib.board import Board, usable_corners
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.calib.rig.camera_choices import camera_models, factory_in_models, held_cameras
from cellkit.core.calib.half_turn import HalfTurns, settle_rig_half_turns
from cellkit.core.calib.intrinsics import IntrinsicsResult, calibrate_intrinsics
from cellkit.core.calib.lens_fit import pinhole_view
from cellkit.core.calib.metrics import per_camera_rms
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.rig.evidence import simpler_where_weak
from cellkit.core.calib.rig.refinement import bundle_with_sensors, bundle_with_view_rejection, without_views
from cellkit.core.errors import CalibrationError
from cellkit.core.lens import DEFAULT_MODEL

METHODS = ("ba", "pso")
MIN_VIEW_CORNERS = 6


@dataclass(frozen=True)
class RigProblem:
    """What is calibrated, from what.

    Attributes
    ----------
    obs : Observations
        Corners (C, S, P, 2) cleaned (`clean_corners`), close-ups as given; after `fit_intrinsics` the
        corner orders of a half-turn-symmetric board are settled.
    board : Board
    method : {"ba", "pso"}
    reference : str
        The camera whose frame is the world frame.
    models : tuple of str
        Each camera's lens model.
    held : ndarray (C,) bool
        Cameras whose intrinsics stay at their factory values.
    factory : dict of str -> (K, dist)
        Factory intrinsics as given (the metrics compare with them).
    disabled_pairs : frozenset of (str, str)
    """

    obs: Observations
    board: Board
    method: str
    reference: str
    models: tuple[str, ...]
    held: np.ndarray
    factory: dict
    disabled_pairs: frozenset

    @property
    def names(self) -> list[str]:
        return self.obs.cameras

    @property
    def ref(self) -> int:
        return self.obs.index(self.reference)


def clean_corners(corners: np.ndarray, board: Board) -> np.ndarray:
    """NaN/inf never reach the solvers: a corner with a non-finite coordinate becomes unseen, and a view
    left with fewer than `MIN_VIEW_CORNERS` corners, or with its corners on one line (no board pose),
    becomes unseen as a whole. Partial views (ChArUco boards, corners removed by hand) keep the rest."""
    finite = np.isfinite(corners).all(axis=-1, keepdims=True)
    cleaned = np.where(finite, corners, np.nan)
    enough = usable_corners(cleaned, board, MIN_VIEW_CORNERS)
    return np.where(enough[..., None, None], cleaned, np.nan)


def rig_problem(observations: Observations, board: Board, *, method: str = "ba", reference: str | None = None,
                disabled_pairs: frozenset = frozenset(), factory: dict | None = None,
                fix_intrinsics: bool | Collection[str] = False,
                lens: str | Mapping[str, str] = DEFAULT_MODEL) -> RigProblem:
    """The problem `cellkit.core.calib.pipeline.calibrate_rig` solves, its arguments checked (see there)."""
    if method not in METHODS:
        raise CalibrationError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    board.require_orderable()
    names = observations.cameras
    if not names:
        raise CalibrationError("no camera to calibrate")
    reference = reference or names[0]
    observations.index(reference)
    models = camera_models(names, lens)
    held = held_cameras(names, factory or {}, fix_intrinsics)
    if method == "pso" and set(models) != {DEFAULT_MODEL}:
        raise CalibrationError("--method pso models radtan lenses only; use --method ba for rational or fisheye cameras")
    obs = Observations(names, observations.image_sizes, clean_corners(observations.corners, board),
                       observations.set_times_ms, observations.closeups)
    return RigProblem(obs, board, method, reference, models, held, factory or {}, frozenset(disabled_pairs))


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
    cleaned = replace(observations, corners=clean_corners(observations.corners, board))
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


def fit_intrinsics(problem: RigProblem) -> tuple[RigProblem, tuple[IntrinsicsResult, ...], HalfTurns]:
    """Stage 1: every camera's intrinsics, then a half-turn-symmetric board's corner orders made to agree.

    Returns the problem with the settled corners, the intrinsics (their view poses turned to match) and
    the `HalfTurns` record."""
    factory = factory_in_models(problem.factory, problem.names, problem.models)
    intrinsics = calibrate_cameras(problem.obs, problem.board, factory, problem.held, problem.models)
    turns, intrinsics = settle_rig_half_turns(problem.obs, problem.board, intrinsics)
    obs = problem.obs
    settled = Observations(obs.cameras, obs.image_sizes, turns.corners, obs.set_times_ms, obs.closeups)
    return replace(problem, obs=settled), intrinsics, turns


@dataclass(frozen=True)
class ChainedRig:
    """Stage 2's output: the pair graph's spanning tree chained into a first rig.

    ``rig`` is `cellkit.core.calib.pairs.InitialRig` (poses, board poses, pairs, tree, graph); ``K0`` (C, 3, 3)
    and ``dist0`` the intrinsics it starts from; ``cameras`` the chained rig as camera models.
    """

    rig: object
    K0: np.ndarray
    dist0: list
    cameras: list[CameraModel]


def chain_poses(problem: RigProblem, intrinsics: tuple[IntrinsicsResult, ...]) -> ChainedRig:
    """Stage 2: stereo per enabled pair (on pinhole views for fisheye lenses), a spanning tree from the
    reference, poses chained along it."""
    from cellkit.core.calib.pairs import initial_rig

    pin_obs, pin_intrinsics = pinhole_view(problem.obs, intrinsics)
    rig = initial_rig(pin_obs, problem.board, list(pin_intrinsics), problem.reference, problem.disabled_pairs)
    K0 = np.stack([r.K for r in intrinsics])
    dist0 = [r.dist for r in intrinsics]
    return ChainedRig(rig, K0, dist0, camera_models_of(problem.obs, K0, dist0, rig.R, rig.t, intrinsics))


@dataclass(frozen=True)
class RefinedRig:
    """Stage 3's output: the jointly refined rig.

    Attributes
    ----------
    K : ndarray (C, 3, 3)
    dist : sequence of ndarray
    R, t : ndarray (C, 3, 3), (C, 3)
        World -> camera, mm.
    std : list of CameraStd or None
        1 sigma per camera (bundle adjustment only).
    board_R, board_t : ndarray (S, 3, 3), (S, 3)
    residuals : ndarray (C, S, P, 2), px
    outliers : ndarray (C, S, P) bool
        Corners left out, views rejected whole included.
    rejected : list of (camera, set, rms px)
        Views rejected whole.
    bundle : BundleResult or None
        The bundle adjustment's result (None for the particle swarm).
    simpler : SimplerModels or None
        Which weakly determined cameras got fx = fy and a centred principal point (`cellkit.core.calib.rig.evidence`).
    """

    K: np.ndarray
    dist: Sequence
    R: np.ndarray
    t: np.ndarray
    std: list | None
    board_R: np.ndarray
    board_t: np.ndarray
    residuals: np.ndarray
    outliers: np.ndarray
    rejected: list
    bundle: object | None
    simpler: object | None = None

    @property
    def closeup_residuals(self) -> dict:
        return self.bundle.closeup_residuals if self.bundle is not None else {}

    @property
    def sensors(self) -> tuple:
        return self.bundle.sensors if self.bundle is not None else ()


def refine_rig(problem: RigProblem, intrinsics: tuple[IntrinsicsResult, ...], chained: ChainedRig,
               point_sensors: Callable | None = None, sensor_pass: str = "joint") -> RefinedRig:
    """Stage 3: the joint bundle adjustment (views rejected by their RMS, then the point sensors), or the
    seed's particle swarm."""
    if problem.method == "pso":
        from cellkit.core.calib.pso import pso_refine

        rig = chained.rig
        result = pso_refine(problem.obs.corners, problem.board, chained.K0, chained.dist0, rig.R, rig.t, rig.board_R,
                            rig.board_t, reference=problem.ref)
        return RefinedRig(chained.K0, chained.dist0, result.R, result.t, None, result.board_R, result.board_t,
                          result.residuals, np.zeros(result.residuals.shape[:3], dtype=bool), [], None)
    obs, names = problem.obs, problem.names
    closeups = {}
    for c, name in enumerate(names):
        n = closeup_count(obs, name)
        if n:
            closeups[c] = (obs.closeups[name], intrinsics[c].board_R[:n], intrinsics[c].board_t[:n])
    # k3 stays free for each radtan camera whose intrinsics step found data to support it
    fit_k3 = np.array([m == "radtan" and d[4] != 0 for m, d in zip(problem.models, chained.dist0)])
    args = (obs.corners, problem.board, chained.K0, chained.dist0, chained.rig, closeups, problem.ref, problem.held)
    result, rejected = bundle_with_view_rejection(*args, fit_k3=fit_k3, models=problem.models)
    kept = without_views(obs.corners, rejected)

    def refit(K0, square, centred):  # the rig again from the full fit, the weak cameras' intrinsics simpler
        return bundle_with_view_rejection(kept, problem.board, K0, result.dist, result, closeups, problem.ref,
                                          problem.held, fit_k3, rounds=0, models=problem.models,
                                          simpler=(square, centred))[0]

    result, simpler = simpler_where_weak(result, problem.held, obs.image_sizes, refit)
    flags = simpler.flags
    if point_sensors is not None:
        cameras = lambda r: tuple(camera_models_of(obs, r.K, r.dist, r.R, r.t, intrinsics))  # noqa: E731
        result = bundle_with_sensors(result, rejected, point_sensors, sensor_pass, cameras, obs.corners, problem.board,
                                     closeups, problem.ref, problem.held, fit_k3, problem.models, flags)
    outliers = result.outliers.copy()
    for c, k, _ in rejected:
        outliers[c, k] = True
    return RefinedRig(result.K, result.dist, result.R, result.t, result.std, result.board_R, result.board_t,
                      result.residuals, outliers, rejected, result, simpler)


def closeup_count(observations: Observations, name: str) -> int:
    closeups = observations.closeups.get(name)
    return 0 if closeups is None else len(closeups)


def camera_models_of(obs, K, dist, R, t, intrinsics, residuals=None, std=None) -> list[CameraModel]:
    """The rig as `CameraModel` s; their RMS from ``residuals`` (C, S, P, 2) when given, else the intrinsics'."""
    rms_cam = per_camera_rms(residuals) if residuals is not None else [r.rms_px for r in intrinsics]
    seen = obs.seen.sum(axis=1)
    return [
        CameraModel(name, tuple(obs.image_sizes[c]), np.asarray(K[c]), np.asarray(dist[c]), np.asarray(R[c]),
                    np.asarray(t[c]), float(rms_cam[c]), int(seen[c]) + closeup_count(obs, name),
                    std[c] if std else None, intrinsics[c].model)
        for c, name in enumerate(obs.cameras)
    ]
