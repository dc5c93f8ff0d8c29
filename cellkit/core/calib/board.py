"""Checkerboard specification and its corner coordinates."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellkit.core.errors import BoardError


@dataclass(frozen=True)
class Board:
    """A planar checkerboard described by its inner corners.

    Parameters
    ----------
    cols, rows : int
        Inner corners along the board's x axis (columns) and y axis (rows).
        The seeds' board is 7 x 4 (28 corners).
    square_mm : float
        Side of one square in millimetres (any consistent unit works).
    """

    cols: int
    rows: int
    square_mm: float

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2:
            raise BoardError(f"a board needs at least 2 x 2 inner corners, got {self.cols} x {self.rows}")
        if not np.isfinite(self.square_mm) or self.square_mm <= 0:
            raise BoardError(f"square size must be a positive number, got {self.square_mm}")

    @property
    def n_corners(self) -> int:
        """Number of inner corners, cols * rows."""
        return self.cols * self.rows

    @property
    def pattern_size(self) -> tuple[int, int]:
        """(cols, rows) as OpenCV's ``patternSize`` expects."""
        return (self.cols, self.rows)

    @property
    def is_ambiguous(self) -> bool:
        """True when a 180-degree turn maps the board onto itself (both dimensions of equal parity)."""
        return self.cols % 2 == self.rows % 2

    def require_unambiguous(self) -> None:
        """Raise `BoardError` when the corner order cannot be fixed from the image alone."""
        if self.is_ambiguous:
            raise BoardError(
                f"a {self.cols} x {self.rows} board looks the same after a half turn, so its corner order "
                "cannot be made consistent across cameras; use a board with one odd and one even number "
                "of inner corners (e.g. 7 x 4)"
            )

    def object_points(self) -> np.ndarray:
        """Corner coordinates on the board plane.

        Returns
        -------
        points : ndarray, shape (cols * rows, 3), float64, millimetres
            Row-major (x fastest), z = 0; the order OpenCV's detectors report.
        """
        xs, ys = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        pts = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
        return pts.astype(np.float64) * self.square_mm

    @classmethod
    def parse(cls, spec: str, square_mm: float) -> "Board":
        """Build a board from a ``"COLSxROWS"`` string, e.g. ``Board.parse("7x4", 25)``."""
        try:
            cols, rows = (int(v) for v in spec.lower().split("x"))
        except ValueError:
            raise BoardError(f"board must look like COLSxROWS (e.g. 7x4), got {spec!r}") from None
        return cls(cols, rows, float(square_mm))
