"""The calibration pipeline: intrinsics -> pair graph -> chained poses -> global refinement -> metrics.

The stages live in `cellkit.core.calib.rig.stages` (`RigProblem`, `fit_intrinsics`, `chain_poses`,
`refine_rig`) and `cellkit.core.calib.rig.assessment` (`assess_rig`); `calibrate_rig` runs them in order and
reports each as it starts (the CLI's bar and the review app's indicator read the same events).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import Calibration
from cellkit.core.calib.intrinsics import IntrinsicsResult
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.rig.assessment import assess_rig
from cellkit.core.calib.rig.stages import chain_poses, fit_intrinsics, refine_rig, rig_problem
from cellkit.core.lens import DEFAULT_MODEL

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
    report = progress or (lambda stage, fraction: None)
    problem = rig_problem(observations, board, method=method, reference=reference, disabled_pairs=disabled_pairs,
                          factory=factory, fix_intrinsics=fix_intrinsics, lens=lens)
    report("intrinsics", 0.0)
    problem, intrinsics, turns = fit_intrinsics(problem)
    report("pair graph", 0.3)
    chained = chain_poses(problem, intrinsics)
    report(f"refinement ({method})", 0.5)
    refined = refine_rig(problem, intrinsics, chained, point_sensors, sensor_pass)
    report("metrics", 0.9)
    calibration, initial = assess_rig(problem, intrinsics, turns, chained, refined)
    report("done", 1.0)
    # residuals and outliers in each view's detected corner order, as the review widgets draw them
    residuals, outliers = refined.residuals.copy(), refined.outliers.copy()
    residuals[turns.turned] = residuals[turns.turned][:, ::-1]
    outliers[turns.turned] = outliers[turns.turned][:, ::-1]
    return CalibrationRun(calibration, initial, residuals, outliers, refined.board_R, refined.board_t,
                          tuple(chained.rig.tree_names), chained.rig.graph, intrinsics, refined.sensors)
