"""Train / test evaluation of a calibration, as ATOM does: calibrate on a random part of the synchronised
sets, score on the sets it never saw.

On a held-out set the board pose is unknown: it is fitted to every camera that saw the set with the
calibration held fixed (PnP in the camera that sees the most corners, then `cellkit.core.calib.stereo.
fit_board_poses`), and each camera's reprojection RMS is measured against that pose.  Board rigidity
(`cellkit.core.calib.evaluation.rigidity`) needs no board pose at all.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import Calibration, CameraModel
from cellkit.core.calib.intrinsics import estimate_board_poses
from cellkit.core.calib.metrics import per_camera_rms, rms
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.evaluation.rigidity import board_rigidity
from cellkit.core.calib.half_turn import settle_half_turns
from cellkit.core.calib.stereo import fit_board_poses
from cellkit.core.errors import CalibrationError


def split_sets(seen: np.ndarray, test_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random train / test split of the synchronised sets that at least two cameras saw.

    Parameters
    ----------
    seen : ndarray, shape (C, S), bool
        `Observations.seen`.
    test_fraction : float
        In (0, 1): the share of those sets held out (at least one, at most all but two).
    seed : int

    Returns
    -------
    train, test : ndarray of int
        Set indices, sorted; sets fewer than two cameras saw are in neither.
    """
    if not 0.0 < test_fraction < 1.0:
        raise CalibrationError(f"the test fraction must lie between 0 and 1, got {test_fraction}")
    usable = np.flatnonzero(np.asarray(seen).sum(axis=0) >= 2)
    if usable.size < 3:
        raise CalibrationError(f"only {usable.size} sets are seen by two or more cameras: too few to split")
    n_test = int(np.clip(round(test_fraction * usable.size), 1, usable.size - 2))
    order = np.random.default_rng(seed).permutation(usable)
    return np.sort(order[n_test:]), np.sort(order[:n_test])


def subset(observations: Observations, sets: np.ndarray) -> Observations:
    """The observations of ``sets`` only (close-ups kept)."""
    sets = np.asarray(sets, dtype=int)
    return Observations(observations.cameras, observations.image_sizes, observations.corners[:, sets],
                        observations.set_times_ms[sets], observations.closeups)


@dataclass(frozen=True)
class HeldOutScore:
    """How a calibration does on sets it was not fitted to.

    Parameters
    ----------
    rms_px : float
        Reprojection RMS over every camera's held-out corners, px.
    per_camera_rms_px : dict of str -> float
    rigidity : dict
        `Rigidity.summary` over all cameras.
    per_pair_rigidity : dict of str -> dict
        ``"a-b"`` -> `Rigidity.summary` triangulating from those two cameras only.
    n_sets : int
    """

    rms_px: float
    per_camera_rms_px: dict
    rigidity: dict
    per_pair_rigidity: dict
    n_sets: int

    def as_dict(self) -> dict:
        return {"rms_px": self.rms_px, "per_camera_rms_px": dict(self.per_camera_rms_px), "rigidity": dict(self.rigidity),
                "per_pair_rigidity": dict(self.per_pair_rigidity), "n_sets": self.n_sets}


def score_held_out(corners: np.ndarray, board: Board, cameras: Sequence[CameraModel]) -> HeldOutScore:
    """Reprojection and rigidity of a fixed calibration on held-out sets (module notes).

    Parameters
    ----------
    corners : ndarray, shape (C, S, P, 2), px; NaN = unseen
        The held-out sets only, cameras in the order of ``cameras``.
    board : Board
    cameras : sequence of CameraModel
        One world frame; none of them is changed.

    Returns
    -------
    HeldOutScore
    """
    corners = np.asarray(corners, dtype=np.float64)
    C, S = corners.shape[:2]
    K = np.stack([c.K for c in cameras])
    dist = np.stack([c.dist for c in cameras])
    R = np.stack([c.R for c in cameras])
    t = np.stack([c.t for c in cameras])
    if board.is_ambiguous:  # the held-out sets' corner orders, settled against the calibrated rig
        poses = [estimate_board_poses(corners[c], board, cam.K, cam.dist, cam.model) for c, cam in enumerate(cameras)]
        corners = settle_half_turns(corners, board, np.stack([p[0] for p in poses]), np.stack([p[1] for p in poses]),
                                    rig_R=R).corners
    counts = np.isfinite(corners).all(axis=-1).sum(axis=-1)
    board_R = np.full((S, 3, 3), np.nan)
    board_t = np.full((S, 3), np.nan)
    for s in range(S):
        best = int(np.argmax(counts[:, s]))
        Rc, tc, _ = estimate_board_poses(corners[best, s][None], board, K[best], dist[best], cameras[best].model)
        if np.isfinite(Rc).all() and (counts[:, s] >= 4).sum() >= 1:
            board_R[s] = R[best].T @ Rc[0]
            board_t[s] = (tc[0] - t[best]) @ R[best]
    board_R, board_t = fit_board_poses(corners, board, K, dist, R, t, board_R, board_t)
    residuals = np.full(corners.shape, np.nan)
    obj = board.object_points()
    for s in np.flatnonzero(np.isfinite(board_t).all(axis=1)):
        world = obj @ board_R[s].T + board_t[s]
        for c, cam in enumerate(cameras):
            if counts[c, s] >= 4:
                residuals[c, s] = cam.project(world) - corners[c, s]
    names = [c.name for c in cameras]
    pairs = {}
    for a in range(C):
        for b in range(a + 1, C):
            r = board_rigidity(corners[[a, b]], board, [cameras[a], cameras[b]])
            if r.n_sets:
                pairs[f"{names[a]}-{names[b]}"] = r.summary()
    return HeldOutScore(float(rms(residuals)), {n: float(v) for n, v in zip(names, per_camera_rms(residuals))},
                        board_rigidity(corners, board, cameras).summary(), pairs, int(S))


def with_held_out(calibration: Calibration, score: HeldOutScore, *, seed: int, test_fraction: float,
                  train: np.ndarray, test: np.ndarray) -> Calibration:
    """``calibration`` with ``metrics["held_out"]``: ``score`` (`HeldOutScore.as_dict`), the split's seed and
    test fraction, and the train and test set indices (`split_sets`)."""
    held = {**score.as_dict(), "seed": int(seed), "test_fraction": float(test_fraction),
            "train_sets": np.asarray(train).tolist(), "test_sets": np.asarray(test).tolist()}
    return replace(calibration, metrics={**calibration.metrics, "held_out": held})
