"""Writing the commands' files: OS refusals as one-line errors, earlier versions kept, what was done printed."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from cellkit.core.errors import InputError


@contextlib.contextmanager
def writing(path):
    """Turn an OS refusal to write ``path`` (a folder in the way, no permission...) into an InputError."""
    try:
        yield
    except OSError as exc:
        raise InputError(f"{path}: cannot write here ({exc.strerror or exc})") from None


def keep_and_say(path: str | os.PathLike) -> Path | None:
    """Keep the file about to be replaced in ``<folder>/.cellkit/history/`` and say so (`cellkit.io.history`)."""
    from cellkit.io.history import keep_previous

    with writing(path):
        copy = keep_previous(path)
    if copy is not None:
        print(f"the previous {Path(path).name} is kept as {copy}")
    return copy


def write_calibration_over(calibration, path: str | os.PathLike) -> Path:
    """Write ``calibration`` to ``path``; a file already there is kept in the history first."""
    from cellkit.io.calibration_file import write_calibration

    keep_and_say(path)
    with writing(path):
        return write_calibration(calibration, path)
