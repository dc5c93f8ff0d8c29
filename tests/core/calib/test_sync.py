import numpy as np
import pytest

from cellkit.core.errors import CalibrationError
from cellkit.core.calib.sync import (board_motion_px, board_speed, continuous_frames, distinct_sets,
                                     estimate_clock_offset,
                                     moving_sets, require_overlap, set_times, synchronise)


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


PERIOD = 1000.0 / 30.0  # continuous video at 30 fps


def test_a_late_camera_is_paired_with_the_nearest_frame_not_the_earlier_one():
    a = np.arange(60) * PERIOD
    b = np.arange(60) * PERIOD + 30.0  # 30 ms late: its frame k is 3.3 ms before a's frame k + 1
    sets = synchronise([a, b], 60.0)
    both = sets[(sets >= 0).all(axis=1)]
    assert len(both) == 59
    np.testing.assert_array_equal(both[:, 0], both[:, 1] + 1)
    assert np.abs(a[both[:, 0]] - b[both[:, 1]]).max() < 3.4
    # one-to-one: every frame in exactly one set
    assert sorted(sets[sets[:, 0] >= 0, 0]) == list(range(60)) and sorted(sets[sets[:, 1] >= 0, 1]) == list(range(60))


def test_clock_offsets_align_cameras_whose_clocks_disagree():
    rng = np.random.default_rng(2)
    a = np.arange(40) * PERIOD
    b = a + 517.0 + rng.uniform(-3, 3, a.size)  # b's clock runs 517 ms ahead
    c = a - 250.0 + rng.uniform(-3, 3, a.size)
    sets = synchronise([a, b, c], 60.0, offsets_ms=np.array([0.0, 517.0, -250.0]))
    np.testing.assert_array_equal(sets, np.tile(np.arange(40)[:, None], (1, 3)))
    wrong = synchronise([a, b, c], 60.0)  # without the offsets frames pair with the wrong moments
    assert not ((wrong[:, 0] >= 0) & (wrong[:, 0] == wrong[:, 1])).any()
    with pytest.raises(ValueError, match="offsets_ms"):
        synchronise([a, b], 60.0, offsets_ms=np.array([0.0]))


def test_sets_where_the_board_moved_between_neighbouring_frames_are_found():
    # a board standing still for 20 frames, moving 3 px per frame for 10, still again; a second camera
    # 10 ms late; and stills 500 ms apart, whose big jumps say nothing about motion in an exposure
    grid = np.stack(np.meshgrid(np.arange(7) * 20.0, np.arange(4) * 20.0), axis=-1).reshape(-1, 2) + 100.0
    shift = np.concatenate([np.zeros(20), 3.0 * np.arange(1, 11), np.full(20, 30.0)])
    rng = np.random.default_rng(0)
    corners = grid[None] + shift[:, None, None] * [1.0, 0.5] + rng.normal(0, 0.1, (50, 28, 2))
    corners[5] = np.nan  # board not found in one frame: its neighbours still have the other one
    a = np.arange(50) * PERIOD
    b = a + 10.0
    motion = [board_motion_px(corners, a, 60.0), board_motion_px(corners, b, 60.0)]
    assert np.nanmax(motion[0][:19]) < 1.0 and np.isnan(motion[0][5]) and motion[0][4] < 1.0
    sets = synchronise([a, b], 60.0)
    moving = moving_sets(sets, motion, max_motion_px=1.0)
    np.testing.assert_array_equal(np.flatnonzero(moving), np.arange(19, 30))  # 19 borders frame 20, moved
    stills = board_motion_px(corners, np.arange(50) * 500.0, 60.0)
    assert np.isnan(stills).all()


def test_distinct_sets_compare_partial_views_on_the_corners_they_share():
    base = np.stack(np.meshgrid(np.arange(4.0), np.arange(3.0)), -1).reshape(-1, 2) * 40 + 100
    views = np.repeat(base[None, None], 4, axis=1)  # (1 camera, 4 sets, 12 corners, 2)
    views[0, 1, :6] = np.nan          # the same pose with half the board hidden: nothing new
    views[0, 2, 6:] = np.nan
    views[0, 2, :6] += 25.0           # half the board, moved: new
    views[0, 3, 3:] = np.nan          # three corners: too few to tell
    np.testing.assert_array_equal(distinct_sets(views, 10.0), [True, False, True, False])


def test_distinct_sets_keep_a_board_pose_only_once():
    grid = np.stack(np.meshgrid(np.arange(7) * 20.0, np.arange(4) * 20.0), axis=-1).reshape(-1, 2) + 100.0
    shift = np.array([0.0, 2.0, 4.0, 12.0, 13.0, 30.0, 1.0])
    corners = np.stack([grid[None] + shift[:, None, None] * [1.0, 0.0]] * 2)  # (2, 7, 28, 2)
    corners[1, :, :, 1] += 50.0
    corners[1, 6] += [0.0, 40.0]  # set 6: old in camera 1, a new pose in camera 2
    corners[0, 2] = np.nan
    corners[1, 2] = np.nan  # nobody saw set 2
    np.testing.assert_array_equal(distinct_sets(corners, 10.0), [True, False, False, True, False, True, True])


def test_only_continuous_video_frames_may_be_dropped_as_redundant():
    # 30 fps, then a pause, then caliscope's 6 fps; the sync tolerance (60 ms) is the window
    times = np.r_[np.arange(5) * 33.3, 1000.0 + np.arange(4) * 166.7]
    np.testing.assert_array_equal(continuous_frames(times[::-1], 60.0), [False] * 4 + [True] * 5)
    assert not continuous_frames(np.array([0.0]), 60.0).any()
    grid = np.stack(np.meshgrid(np.arange(7) * 20.0, np.arange(4) * 20.0), axis=-1).reshape(-1, 2) + 100.0
    shift = np.array([0.0, 2.0, 8.0, 17.0, 30.0, 31.0])
    corners = (grid[None] + shift[:, None, None] * [1.0, 0.0])[None]  # (1 camera, 6 sets, 28, 2)
    np.testing.assert_array_equal(distinct_sets(corners, 10.0), [True, False, False, True, True, False])
    # sets 2 and 4 are stills: kept, and compared with like any kept set (set 3 lies 9 px from set 2)
    droppable = np.array([True, True, False, True, False, True])
    np.testing.assert_array_equal(distinct_sets(corners, 10.0, droppable), [True, False, True, False, True, False])
    corners[0, 5] = np.nan
    assert not distinct_sets(corners, 10.0, np.zeros(6, bool))[5]  # unseen is never kept


def test_clock_offset_estimated_from_the_board_motion_both_cameras_saw():
    # the board moves and stops at random for 20 s; camera b sees it smaller and turned, its clock
    # 517.4 ms ahead and its frames not aligned with a's
    rng = np.random.default_rng(4)
    knots = np.arange(0, 20_001, 400.0)
    path = np.cumsum(rng.normal(0, 30, (len(knots), 2)) * (rng.random((len(knots), 1)) < 0.5), axis=0)
    grid = np.stack(np.meshgrid(np.arange(7) * 20.0, np.arange(4) * 20.0), axis=-1).reshape(-1, 2)

    def view(true_ms, scale, angle):
        R = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        where = np.stack([np.interp(true_ms, knots, path[:, i]) for i in (0, 1)], axis=1)
        return ((grid[None] + where[:, None]) @ R.T) * scale + 300 + rng.normal(0, 0.1, (len(true_ms), 28, 2))

    true_a = np.arange(0, 20_000, PERIOD)
    true_b = np.arange(11.0, 20_000, PERIOD)
    speed_a = board_speed(view(true_a, 1.0, 0.0), true_a, 60.0)
    speed_b = board_speed(view(true_b, 0.6, 0.7), true_b + 517.4, 60.0)
    assert estimate_clock_offset(speed_a, speed_b, 1000.0) == pytest.approx(517.4, abs=3.0)
    assert np.isnan(estimate_clock_offset(speed_a, (speed_b[0][:5], speed_b[1][:5]), 1000.0))
