import numpy as np
import pytest

from cellkit.core.errors import CalibrationError
from cellkit.core.calib.sync import require_overlap, set_times, synchronise


def test_jittered_captures_group_into_sets():
    rng = np.random.default_rng(1)
    base = np.arange(20) * 500.0
    times = [base + rng.uniform(-20, 20, base.size) for _ in range(4)]
    sets = synchronise(times, 60.0)
    assert sets.shape == (20, 4)
    np.testing.assert_array_equal(sets, np.tile(np.arange(20)[:, None], (1, 4)))
    np.testing.assert_allclose(set_times(sets, times), base, atol=20)


def test_tolerance_is_strict_and_missing_frames_are_minus_one():
    times = [np.array([0.0, 1000.0]), np.array([59.9, 1060.0]), np.array([2000.0])]
    sets = synchronise(times, 60.0)
    # 1000 vs 1060 differ by exactly the tolerance: not synchronised (|t1 - t2| < 60 ms)
    assert sets.tolist() == [[0, 0, -1], [1, -1, -1], [-1, 1, -1], [-1, -1, 0]]


def test_two_frames_of_one_camera_never_share_a_set():
    sets = synchronise([np.array([0.0, 10.0]), np.array([5.0])], 60.0)
    assert sets.tolist() == [[0, 0], [1, -1]]


def test_timestamps_that_never_match_are_a_clear_error():
    times = [np.arange(5) * 1000.0, np.arange(5) * 1000.0 + 400.0]
    sets = synchronise(times, 60.0)
    with pytest.raises(CalibrationError, match="never match within 60 ms.*camA 0..4000 ms"):
        require_overlap(sets, ("camA", "camB"), times, 60.0)


def test_nan_times_refused():
    with pytest.raises(ValueError, match="finite"):
        synchronise([np.array([np.nan])], 60.0)
