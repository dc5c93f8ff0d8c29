"""Nothing a user has is silently replaced: earlier versions of replaced files, and folders that must be new.

`keep_previous` copies a file that is about to be replaced to ``<its folder>/.cellkit/history/``,
stamped with the time it was replaced (UTC), before a writer replaces it. For a session's
``calibration.json`` that is ``SESSION/.cellkit/history/calibration.<time>.json``.
"""

from __future__ import annotations

import os
import shutil
from datetime import datetime, timezone
from pathlib import Path

from cellkit.core.errors import InputError

__all__ = ["HISTORY_DIR", "KEEP_VERSIONS", "history_of", "keep_previous", "require_new_folder"]

HISTORY_DIR = Path(".cellkit") / "history"
KEEP_VERSIONS = 50  # per file name: a review app that recalibrates all day does not fill the disk


def history_of(path: str | os.PathLike) -> list[Path]:
    """Earlier versions of ``path`` kept by `keep_previous`, oldest first.

    Parameters
    ----------
    path : path-like
        The file (it need not exist any more).

    Returns
    -------
    list of Path
    """
    path = Path(path)
    folder = path.parent / HISTORY_DIR
    if not folder.is_dir():
        return []
    return sorted(folder.glob(f"{path.stem}.*{path.suffix}"))


def keep_previous(path: str | os.PathLike) -> Path | None:
    """Copy ``path`` into the history folder beside it before it is replaced.

    Parameters
    ----------
    path : path-like
        The file about to be replaced.

    Returns
    -------
    Path or None
        The copy, ``<folder>/.cellkit/history/<stem>.<YYYYmmddTHHMMSS.ffffffZ><suffix>``; None when there
        was no file to keep (or only an identical copy was kept last time).

    Raises
    ------
    InputError
        The copy cannot be written (the file is then not replaced by the callers).
    """
    path = Path(path)
    if not path.is_file():
        return None
    earlier = history_of(path)
    if earlier and _same_bytes(earlier[-1], path):
        return None
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
    copy = path.parent / HISTORY_DIR / f"{path.stem}.{stamp}{path.suffix}"
    try:
        copy.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, copy)
    except OSError as exc:
        raise InputError(f"{path}: cannot keep the previous version in {copy.parent} before replacing it "
                         f"({exc.strerror or exc}); nothing was written") from None
    for old in history_of(path)[:-KEEP_VERSIONS]:
        old.unlink(missing_ok=True)
    return copy


def require_new_folder(root: str | os.PathLike, what: str) -> Path:
    """``root`` as a Path when it does not exist or is an empty folder; else an `InputError` naming it.

    Parameters
    ----------
    root : path-like
    what : str
        What would be written there, for the message (e.g. "a synthetic people dataset").
    """
    root = Path(root)
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise InputError(f"{root}: the output folder for {what} must be new or empty (it holds files that would "
                         "be overwritten); choose another folder")
    return root


def _same_bytes(a: Path, b: Path) -> bool:
    if a.stat().st_size != b.stat().st_size:
        return False
    return a.read_bytes() == b.read_bytes()
