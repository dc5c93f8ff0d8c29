"""The calibration result: cameras with intrinsics and poses, pair results and metrics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.geometry import camera_center, project_points


@dataclass(frozen=True)
class CameraModel:
    """One calibrated camera.

    Parameters
    ----------
    name : str
    image_size : (int, int)
        (width, height) in pixels.
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (5,)
        k1, k2, p1, p2, k3 (OpenCV order).
    R : ndarray, shape (3, 3)
        World-to-camera rotation: x_cam = R @ x_world + t.
    t : ndarray, shape (3,), mm
    rms_px : float
        Reprojection RMS of this camera's observations in the final solution.
    n_views : int
        Number of board views that constrained this camera.
    """

    name: str
    image_size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rms_px: float = float("nan")
    n_views: int = 0

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project world points (n, 3) mm to pixels (n, 2); NaN behind the camera."""
        return project_points(np.asarray(points, dtype=np.float64), self.K, self.dist, self.R, self.t)

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, shape (3,), mm."""
        return camera_center(self.R, self.t)

    @property
    def projection_matrix(self) -> np.ndarray:
        """K [R | t], shape (3, 4), for undistorted pixels."""
        return self.K @ np.hstack([self.R, self.t[:, None]])


@dataclass(frozen=True)
class PairResult:
    """One edge of the camera-pair graph.

    Parameters
    ----------
    a, b : str
        Camera names.
    n_shared : int
        Synchronised sets in which both cameras saw the whole board.
    rms_px : float
        Stereo reprojection RMS of the pair (NaN when not computed).
    mse_px2 : float
        Cross-camera mean squared error, px^2: corners seen by ``a`` mapped through the board pose into
        ``b`` and compared with ``b``'s detections (the seed's Table 5.1 metric), final solution.
    enabled : bool
        False when the user disabled this edge.
    """

    a: str
    b: str
    n_shared: int
    rms_px: float = float("nan")
    mse_px2: float = float("nan")
    enabled: bool = True


@dataclass(frozen=True)
class Calibration:
    """A calibrated rig (the content of a ``cellkit.calibration/1`` file).

    Parameters
    ----------
    board : Board or None
        None for calibrations imported from tools that do not record one (e.g. Qualisys).
    reference : str
        Name of the camera whose frame is the world frame (unless a user frame was applied).
    cameras : tuple of CameraModel
    pairs : tuple of PairResult
    metrics : dict
        At least ``rms_px`` (float), ``per_camera_rms_px`` ({name: float}) and ``method`` (str).
    """

    board: Board | None
    reference: str
    cameras: tuple[CameraModel, ...]
    pairs: tuple[PairResult, ...] = ()
    metrics: dict = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        """Camera names in file order."""
        return [c.name for c in self.cameras]

    def camera(self, name: str) -> CameraModel:
        """The camera called ``name``; KeyError naming the known cameras otherwise."""
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"no camera {name!r} in this calibration (cameras: {', '.join(self.names)})")
