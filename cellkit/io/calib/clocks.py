"""Per-camera clock offsets of a session: ``cellkit.toml`` and the command line."""

from __future__ import annotations

import math

from cellkit.core.calib.sync import estimate_clock_offset
from cellkit.core.errors import InputError
from cellkit.io.calib.session import CONFIG_NAME, read_config


#: The value that asks for a camera's clock offset to be estimated from the board's motion.
ESTIMATE = "estimate"
#: Widest clock offset `estimate_offsets` searches, ms.
MAX_ESTIMATED_MS = 2000.0


def clock_offsets(session, override: dict | None = None) -> dict[str, float]:
    """Clock offset per camera, ms: ``[rig] clock_offsets_ms = {cam2 = 30.0}`` in ``cellkit.toml``, then
    ``override`` (e.g. from ``--clock-offset``) on top; 0 for cameras named nowhere.

    A camera whose clock runs ahead by 30 ms (its capture at 1030 ms happened at 1000 ms on the
    reference clock) has +30; ``"estimate"`` gives NaN, for `estimate_offsets`. InputError for an
    unknown camera or a value that is neither.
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
            if value == ESTIMATE:
                offsets[cam] = float("nan")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(f"{where}: clock offset of {cam} must be a number of milliseconds or "
                                 f"{ESTIMATE!r}, got {value!r}")
            offsets[cam] = float(value)
    return offsets


def estimate_offsets(offsets: dict[str, float], speeds: dict[str, tuple], where: str) -> dict[str, float]:
    """Fill in the offsets marked for estimation (NaN) from the board's motion (`board_speed` per camera).

    Each is estimated against the first camera whose offset is given (within +-`MAX_ESTIMATED_MS`);
    InputError naming the camera when there is none, or when the motion does not pin the offset.
    """
    fixed = [cam for cam, v in offsets.items() if math.isfinite(v)]
    out = dict(offsets)
    for cam, value in offsets.items():
        if math.isfinite(value):
            continue
        if not fixed:
            raise InputError(f"{where}: every camera's clock offset is {ESTIMATE!r}: give one camera a number "
                             "(usually 0) to estimate the others against")
        ref = fixed[0]
        found = estimate_clock_offset(speeds[ref], speeds[cam], MAX_ESTIMATED_MS)
        if not math.isfinite(found):
            raise InputError(f"{where}: cannot estimate the clock offset of camera {cam} against {ref}: "
                             "too few neighbouring frames of a moving board seen by both; give it in ms")
        out[cam] = offsets[ref] + found
    return out
