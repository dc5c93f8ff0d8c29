"""Corner observations of a rig: the array every calibration step works on."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


MIN_SEEN_CORNERS = 4  # fewest corners that fix a board pose (PnP)


@dataclass(frozen=True)
class Observations:
    """Detected board corners of every camera in every synchronised set.

    Parameters
    ----------
    cameras : tuple of str
        Camera names, the order of the first axis.
    image_sizes : tuple of (int, int)
        (width, height) per camera.
    corners : ndarray, shape (n_cameras, n_sets, n_points, 2), float64
        Pixel (x, y) of each board corner in board order; NaN where the camera did not see that corner.
        A view may hold any subset of the corners (ChArUco boards, corners dropped by hand).
    set_times_ms : ndarray, shape (n_sets,)
        Capture time of each synchronised set (the mean over its cameras), ms.
    closeups : dict of str -> ndarray, shape (n_views, n_points, 2)
        Optional per-camera close-up views used only for intrinsics (NaN rows allowed).
    """

    cameras: tuple[str, ...]
    image_sizes: tuple[tuple[int, int], ...]
    corners: np.ndarray
    set_times_ms: np.ndarray
    closeups: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n_cam = len(self.cameras)
        if self.corners.ndim != 4 or self.corners.shape[0] != n_cam or self.corners.shape[-1] != 2:
            raise ValueError(f"corners must be (n_cameras={n_cam}, n_sets, n_points, 2), got {self.corners.shape}")
        if len(self.image_sizes) != n_cam:
            raise ValueError("one image size per camera is required")

    @property
    def seen(self) -> np.ndarray:
        """Boolean (n_cameras, n_sets): the camera has a view of the board in that set (at least
        `MIN_SEEN_CORNERS` corners; the calibration drops views with fewer than 6 before it starts)."""
        return np.isfinite(self.corners).all(axis=-1).sum(axis=-1) >= MIN_SEEN_CORNERS

    @property
    def complete(self) -> np.ndarray:
        """Boolean (n_cameras, n_sets): the camera saw every corner of the board in that set."""
        return np.isfinite(self.corners).all(axis=(-1, -2))

    @property
    def n_sets(self) -> int:
        return self.corners.shape[1]

    def views(self, c: int) -> np.ndarray:
        """Every view of camera index ``c``, as its intrinsics rest on them: close-ups first, then the sets.

        Returns
        -------
        ndarray, shape (n_closeups + n_sets, n_points, 2), px; NaN = unseen
        """
        extra = self.closeups.get(self.cameras[c])
        return self.corners[c] if extra is None or len(extra) == 0 else np.concatenate([extra, self.corners[c]])

    def image_size_of(self, name: str, default: tuple[int, int] = (640, 480)) -> tuple[int, int]:
        """(width, height) of camera ``name``, or ``default`` for a camera not in the rig."""
        return tuple(self.image_sizes[self.cameras.index(name)]) if name in self.cameras else default

    def index(self, name: str) -> int:
        """Position of camera ``name`` on the first axis."""
        try:
            return self.cameras.index(name)
        except ValueError:
            raise KeyError(f"no camera {name!r} (cameras: {', '.join(self.cameras)})") from None
