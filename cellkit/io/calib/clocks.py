"""Per-camera clock offsets of a session: ``cellkit.toml`` and the command line."""

from __future__ import annotations

import math

from cellkit.core.errors import InputError
from cellkit.io.calib.session import CONFIG_NAME, read_config


def clock_offsets(session, override: dict | None = None) -> dict[str, float]:
    """Clock offset per camera, ms: ``[rig] clock_offsets_ms = {cam2 = 30.0}`` in ``cellkit.toml``, then
    ``override`` (e.g. from ``--clock-offset``) on top; 0 for cameras named nowhere.

    A camera whose clock runs ahead by 30 ms (its capture at 1030 ms happened at 1000 ms on the
    reference clock) has +30. InputError for an unknown camera or a value that is not a number.
    """
    source = session.root / CONFIG_NAME
    table = read_config(session.root, []).get("rig", {}).get("clock_offsets_ms", {})
    if not isinstance(table, dict):
        raise InputError(f"{source}: [rig] clock_offsets_ms must be a table of camera = milliseconds")
    offsets = {cam: 0.0 for cam in session.cameras}
    for where, given in ((str(source), table), ("--clock-offset", override or {})):
        for cam, value in given.items():
            if cam not in offsets:
                raise InputError(f"{where}: clock offset for unknown camera {cam!r} "
                                 f"(cameras: {', '.join(session.cameras)})")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(f"{where}: clock offset of {cam} must be a number of milliseconds, got {value!r}")
            offsets[cam] = float(value)
    return offsets
