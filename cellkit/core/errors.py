"""Exceptions raised by the core; io and the CLI add file names to them."""


class CellkitError(Exception):
    """Base class of every error cellkit raises on purpose."""


class BoardError(CellkitError):
    """The board spec is invalid or ambiguous, or the board was not found as specified."""


class CalibrationError(CellkitError):
    """A calibration step cannot go on with the data it was given."""


class DisconnectedGraphError(CalibrationError):
    """The camera-pair graph has more than one connected component.

    Attributes
    ----------
    components : list of list of str
        The camera names of each component, largest first.
    """

    def __init__(self, components: list[list[str]]):
        self.components = components
        parts = "; ".join("{" + ", ".join(c) + "}" for c in components)
        super().__init__(
            f"the camera-pair graph is disconnected: {len(components)} components {parts}. "
            "Capture sets where cameras of different components see the board together, "
            "or re-enable a disabled pair."
        )


class InputError(CellkitError):
    """A file or folder given to cellkit is missing, unreadable or malformed; the message names it."""


class HandEyeError(CalibrationError):
    """Hand-eye calibration cannot go on: too few robot poses, or none matching a capture."""


class DegenerateMotionError(HandEyeError):
    """The robot's rotations do not determine the hand-eye transform (all about one axis, or too small)."""


class RobotPoseError(InputError):
    """A robot pose file is malformed (missing column, non-unit quaternion); the message names file and row."""
