"""The CLI's check that every camera's captures match the others', on the common clock."""

from types import SimpleNamespace

import numpy as np
import pytest

from cellkit.cli.calibrate import _require_synchronised
from cellkit.core.calib.sync import synchronise
from cellkit.core.errors import CalibrationError


def _frames(times):
    return tuple(SimpleNamespace(time_ms=float(t)) for t in times)


def test_the_message_gives_the_times_with_the_clock_offsets_taken_off():
    """Issue 12: the message quoted the raw times, so a wrong offset looked like a clock 10 s off."""
    times = {"camA": np.arange(10) * 100.0, "camB": 10_000.0 + np.arange(10) * 100.0}
    offsets = {"camA": 0.0, "camB": 5_000.0}  # the right offset would be 10 000 ms
    session = SimpleNamespace(cameras=("camA", "camB"), sync_tolerance_ms=60.0,
                              frames={c: _frames(t) for c, t in times.items()})
    sets = synchronise(list(times.values()), 60.0, np.array(list(offsets.values())))
    detections = SimpleNamespace(sets=sets, clock_offsets_ms=offsets)
    with pytest.raises(CalibrationError, match=r"camera camB: .* its times 5000\.\.5900 ms with its 5000 ms clock "
                       r"offset taken off, the others' 0\.\.900 ms"):
        _require_synchronised(session, detections)
    _require_synchronised(session, SimpleNamespace(  # the right offset: every capture matched
        sets=synchronise(list(times.values()), 60.0, np.array([0.0, 10_000.0])),
        clock_offsets_ms={"camA": 0.0, "camB": 10_000.0}))
