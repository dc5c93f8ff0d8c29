"""Which paths of a session folder may be read: the one rule for symbolic links.

Nothing outside the session folder is read. A link whose target lies inside the session is followed;
a link that points outside it, or to nothing, is refused, and the refusal names the link and where it
points. Deciding never opens the target: only the links themselves are looked at (``lstat``/``readlink``).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["refuse_outside"]


def _resolved(path: Path) -> Path | None:
    """``path`` with every link followed; None when a link on the way is broken or loops."""
    try:
        return path.resolve(strict=True)
    except (OSError, RuntimeError):  # missing target; a link loop (RuntimeError before Python 3.13)
        return None


def refuse_outside(path: str | Path, root: str | Path) -> str | None:
    """Why ``path`` must not be read as part of session ``root``, or None when it may be.

    Parameters
    ----------
    path : path-like
        A file or folder of the session, given as ``root / ...`` (as the session reader lists it).
    root : path-like
        The session folder; it may itself be a link (the rule applies to where it resolves to).

    Returns
    -------
    str or None
        None when every link on the way from ``root`` to ``path`` resolves inside the resolved session
        folder, or when ``path`` simply does not exist (a missing file is the caller's business).
        Otherwise a message naming the first offending link and where it points, in the form
        ``"<link>: not read (a link to <target>, outside the session folder <root>)"`` or
        ``"<link>: not read (a broken link to <target>)"``.
    """
    path, root = Path(path), Path(root)
    base = root.resolve()
    try:
        parts = path.relative_to(root).parts
    except ValueError:  # one relative, one absolute: compare them as absolute paths
        try:
            parts = path.absolute().relative_to(root.absolute()).parts
            root = root.absolute()
        except ValueError:
            parts = ()
    current = root
    for part in parts:
        current = current / part
        if not current.is_symlink():
            continue
        target = _resolved(current)
        if target is None:
            return f"{current}: not read (a broken link to {os.readlink(current)})"
        if not target.is_relative_to(base):
            return f"{current}: not read (a link to {target}, outside the session folder {root})"
    if not os.path.lexists(path):
        return None  # nothing there, so no link to refuse
    target = _resolved(path)
    if target is None or not target.is_relative_to(base):  # through "..", or never under root
        return f"{path}: not read (it is not inside the session folder {root})"
    return None
