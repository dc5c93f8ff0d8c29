"""Board specifications (checkerboard or ChArUco) and their corner coordinates.

Both kinds are described by their inner corners (``cols`` x ``rows``), so every stage works on the same
(n_corners,) corner order.  A ChArUco board of ``squares_x`` x ``squares_y`` squares has
(squares_x - 1) x (squares_y - 1) inner corners, and OpenCV's ChArUco corner id ``i`` is inner corner
``i`` in that row-major order (x fastest), so a partial detection is the (P, 2) array with NaN rows for
the ids it did not see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellkit.core.errors import BoardError

KINDS = ("checkerboard", "charuco")
DICTIONARIES = ("DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_250", "DICT_4X4_1000", "DICT_5X5_50", "DICT_5X5_100",
                "DICT_5X5_250", "DICT_5X5_1000", "DICT_6X6_50", "DICT_6X6_100", "DICT_6X6_250", "DICT_6X6_1000",
                "DICT_7X7_50", "DICT_7X7_100", "DICT_7X7_250", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL",
                "DICT_APRILTAG_16h5", "DICT_APRILTAG_25h9", "DICT_APRILTAG_36h10", "DICT_APRILTAG_36h11")


@dataclass(frozen=True)
class Board:
    """A planar calibration board described by its inner corners.

    Parameters
    ----------
    cols, rows : int
        Inner corners along the board's x axis (columns) and y axis (rows).
        The seeds' board is 7 x 4 (28 corners).
    square_mm : float
        Side of one square in millimetres (any consistent unit works).
    kind : {"checkerboard", "charuco"}
        A plain checkerboard (seen whole) or a ChArUco board (seen in any part).
    marker_mm : float, optional
        ChArUco only: side of one ArUco marker, mm (default 0.75 of a square).
    dictionary : str
        ChArUco only: the OpenCV ArUco dictionary name, e.g. ``"DICT_4X4_1000"``.
    legacy_pattern : bool
        ChArUco only: OpenCV < 4.6 layout of boards with an even number of rows (the first square is
        black instead of white).
    inverted : bool
        ChArUco only: printed white-on-black; images are inverted before detection.
    """

    cols: int
    rows: int
    square_mm: float
    kind: str = "checkerboard"
    marker_mm: float | None = None
    dictionary: str = "DICT_4X4_50"
    legacy_pattern: bool = False
    inverted: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise BoardError(f"board type must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.cols < 2 or self.rows < 2:
            raise BoardError(f"a board needs at least 2 x 2 inner corners, got {self.cols} x {self.rows}")
        if not np.isfinite(self.square_mm) or self.square_mm <= 0:
            raise BoardError(f"square size must be a positive number, got {self.square_mm}")
        if self.kind == "charuco":
            if self.dictionary not in DICTIONARIES:
                raise BoardError(f"unknown ArUco dictionary {self.dictionary!r} (one of {', '.join(DICTIONARIES)})")
            if self.marker_mm is None:
                object.__setattr__(self, "marker_mm", 0.75 * float(self.square_mm))
            if not (0 < self.marker_mm < self.square_mm):
                raise BoardError(f"marker size must lie between 0 and the square size ({self.square_mm} mm), "
                                 f"got {self.marker_mm}")

    @classmethod
    def charuco(cls, squares_x: int, squares_y: int, square_mm: float, *, marker_mm: float | None = None,
                marker_ratio: float | None = None, dictionary: str = "DICT_4X4_50", legacy_pattern: bool = False,
                inverted: bool = False) -> "Board":
        """A ChArUco board from its squares (as OpenCV's ``CharucoBoard((squares_x, squares_y), ...)``).

        Parameters
        ----------
        squares_x, squares_y : int
            Squares along x (columns) and y (rows); at least 3 each.
        square_mm : float
        marker_mm : float, optional
            Marker side, mm; or give ``marker_ratio`` (marker side / square side). Default 0.75.
        marker_ratio : float, optional
        dictionary, legacy_pattern, inverted
            As in the class.
        """
        if squares_x < 3 or squares_y < 3:
            raise BoardError(f"a ChArUco board needs at least 3 x 3 squares, got {squares_x} x {squares_y}")
        if marker_mm is None and marker_ratio is not None:
            marker_mm = float(marker_ratio) * float(square_mm)
        return cls(int(squares_x) - 1, int(squares_y) - 1, float(square_mm), "charuco",
                   None if marker_mm is None else float(marker_mm), dictionary, bool(legacy_pattern), bool(inverted))

    @property
    def is_charuco(self) -> bool:
        return self.kind == "charuco"

    @property
    def squares(self) -> tuple[int, int]:
        """(squares_x, squares_y): one more than the inner corners each way."""
        return (self.cols + 1, self.rows + 1)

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
        """True when a 180-degree turn maps the board onto itself (both dimensions of equal parity).

        Never for ChArUco boards: every marker has its own id. Such a board's corner order within an
        image is only defined up to that half turn (`cellkit.core.calib.half_turn` settles it).
        """
        return not self.is_charuco and self.cols % 2 == self.rows % 2

    @property
    def is_square(self) -> bool:
        """True for a checkerboard with as many inner corners each way: a quarter turn maps it onto itself."""
        return not self.is_charuco and self.cols == self.rows

    def require_orderable(self) -> None:
        """Raise `BoardError` for a square checkerboard, whose rows and columns cannot be told apart.

        Boards that only a half turn maps onto themselves (8 x 6, 7 x 5) are taken: their corner order is
        settled by geometry (`cellkit.core.calib.half_turn`).
        """
        if self.is_square:
            raise BoardError(
                f"a {self.cols} x {self.rows} checkerboard looks the same after a quarter turn, so its rows "
                "cannot be told from its columns; use a board with different numbers of inner corners each "
                "way (e.g. 9 x 6) or a ChArUco board"
            )

    def describe(self) -> str:
        """One line for people, e.g. ``"ChArUco 4 x 5 squares (3 x 4 inner corners), 54 mm, DICT_4X4_1000"``."""
        if not self.is_charuco:
            return f"checkerboard {self.cols} x {self.rows} inner corners, {self.square_mm:g} mm squares"
        extra = (", legacy pattern" if self.legacy_pattern else "") + (", inverted" if self.inverted else "")
        return (f"ChArUco {self.squares[0]} x {self.squares[1]} squares ({self.cols} x {self.rows} inner corners), "
                f"{self.square_mm:g} mm squares, {self.marker_mm:g} mm markers, {self.dictionary}{extra}")

    def object_points(self) -> np.ndarray:
        """Corner coordinates on the board plane.

        Returns
        -------
        points : ndarray, shape (cols * rows, 3), float64, millimetres
            Row-major (x fastest), z = 0; the order OpenCV's detectors report (ChArUco: corner id order,
            with the origin at corner 0 rather than at the board's outer corner).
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


def usable_corners(views: np.ndarray, board: Board, min_points: int = 4) -> np.ndarray:
    """Views whose finite corners can fix a board pose: at least ``min_points`` of them, not all on one line.

    Collinear corners (one row or column of the board) leave the rotation about that line free, so
    such a view is refused for pose estimates however many corners it has.

    Parameters
    ----------
    views : ndarray, shape (..., P, 2), px; NaN = unseen
    board : Board
    min_points : int

    Returns
    -------
    ndarray, shape (...), bool
    """
    ok = np.isfinite(views).all(axis=-1)
    plane = board.object_points()[:, :2] / board.square_mm
    n = ok.sum(axis=-1)
    # the board-plane spread of the seen corners: the smaller principal extent is 0 on a line
    w = ok.astype(np.float64)
    mean = np.einsum("...p,pk->...k", w, plane) / np.maximum(n, 1)[..., None]
    d = plane - mean[..., None, :]
    cov = np.einsum("...p,...pi,...pj->...ij", w, d, d)
    smallest = np.linalg.eigvalsh(cov)[..., 0]
    return (n >= min_points) & (smallest > 1e-6)
