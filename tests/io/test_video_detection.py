"""Detection over videos: decoded in order, clock offsets from cellkit.toml, sets where the board moved
between frames left out, and of the still ones only those with a new board pose kept."""

import json
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import pytest

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.errors import InputError
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.core.synth.render import render_view
from cellkit.io.calib.detection import build_observations, clock_offsets, detect_session
from cellkit.io.calib.detection_cache import write_detections
from cellkit.io.calib.session_detections import unused_views
from cellkit.io.calib.session import read_session
from cellkit.io.images import load_gray, load_gray_many, read_video_frames

BOARD = Board(7, 4, 30.0)
SIZE = (480, 360)
CAMERA = CameraModel("cam", SIZE, np.array([[450.0, 0, 239.5], [0, 450.0, 179.5], [0, 0, 1]]), np.zeros(5))
FPS = 30.0
# board x position per frame, mm: still for 6 frames, 3 frames moving 12 mm each, still again
SHIFT = np.array([0, 0, 0, 0, 0, 0, 12, 24, 36, 36, 36, 36], dtype=float)


def write_video(path, shift_mm, rotvec, rng):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, SIZE)
    R = rotvec_to_matrix(np.asarray(rotvec))
    for dx in shift_mm:
        t = np.array([dx - 60.0, 0.0, 600.0]) - R @ BOARD.object_points().mean(axis=0)
        gray = render_view(CAMERA, BOARD, R, t, rng=rng, noise_sigma=1.0)
        writer.write(cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR))
    writer.release()


@pytest.fixture(scope="module")
def video_session(tmp_path_factory):
    root = tmp_path_factory.mktemp("video") / "cell"
    root.mkdir()
    rng = np.random.default_rng(0)
    write_video(root / "camA.avi", SHIFT, [0.2, -0.1, 0.0], rng)
    write_video(root / "camB.avi", SHIFT, [-0.2, 0.15, 0.05], rng)
    (root / "cellkit.toml").write_text("[board]\ncols = 7\nrows = 4\nsquare_mm = 30\n")
    session = read_session(root)
    with ThreadPoolExecutor(2) as pool:
        detections = detect_session(session, BOARD, executor=pool)
    return root, session, detections


def test_sets_where_the_board_moved_are_marked_and_left_out(video_session):
    _, session, detections = video_session
    assert all(d.found for cam in session.cameras for d in detections.detections[cam])
    np.testing.assert_array_equal(detections.sets, np.tile(np.arange(12)[:, None], (1, 2)))
    # frame 5 precedes the first move, 9 follows the last: 5-8 saw a board that moved to a neighbour
    np.testing.assert_array_equal(np.flatnonzero(detections.moving), [5, 6, 7, 8])
    # of the still frames only those showing the board somewhere new are kept: 0, and 9 (27 px on)
    np.testing.assert_array_equal(np.flatnonzero(detections.redundant), [1, 2, 3, 4, 10, 11])
    seen = np.isfinite(build_observations(detections).corners).all(axis=(-1, -2))
    np.testing.assert_array_equal(np.flatnonzero(seen.any(axis=0)), [0, 9])
    assert np.isfinite(build_observations(detections, keep_all=True).corners).all()


def test_video_frames_decoded_in_order_are_the_frames_a_seek_gives(video_session):
    root, session, _ = video_session
    frames = session.frames["camA"]
    wanted = [frames[i] for i in (0, 3, 4, 11, 7)] + [session.root / "missing.png"]
    images = load_gray_many(wanted)
    for frame, image in zip(wanted[:-1], images):
        np.testing.assert_array_equal(image, load_gray(frame))
    assert isinstance(images[-1], InputError)
    got = dict(read_video_frames(root / "camA.avi", [2, 40], color=False))
    assert got[2].shape == SIZE[::-1] and isinstance(got[40], InputError) and "frame 40" in str(got[40])


def test_clock_offsets_from_the_toml_and_the_command_line(video_session, tmp_path):
    root, session, detections = video_session
    (root / "cellkit.toml").write_text("[board]\ncols = 7\nrows = 4\nsquare_mm = 30\n"
                                       "[rig]\nclock_offsets_ms = {camB = 33.3}\n")
    try:
        assert clock_offsets(session) == {"camA": 0.0, "camB": 33.3}
        assert clock_offsets(session, {"camB": -5.0}) == {"camA": 0.0, "camB": -5.0}
        with pytest.raises(InputError, match="unknown camera 'camC'"):
            clock_offsets(session, {"camC": 1.0})
        # camB's clock runs a frame ahead: its frame i is camA's frame i - 1 (cached detections)
        with ThreadPoolExecutor(2) as pool:
            shifted = detect_session(session, BOARD, executor=pool)
        pairs = shifted.sets[(shifted.sets >= 0).all(axis=1)]
        np.testing.assert_array_equal(pairs[:, 0], pairs[:, 1] - 1)
        assert shifted.clock_offsets_ms == {"camA": 0.0, "camB": 33.3}
        # estimated from the board's motion: both videos saw it move at the same frames
        with ThreadPoolExecutor(2) as pool:
            estimated = detect_session(session, BOARD, executor=pool, clock_offsets_ms={"camB": "estimate"})
        assert estimated.clock_offsets_ms["camB"] == pytest.approx(0.0, abs=5.0)
        np.testing.assert_array_equal(estimated.sets, detections.sets)
        with pytest.raises(InputError, match="give one camera a number"):
            detect_session(session, BOARD, clock_offsets_ms={"camA": "estimate", "camB": "estimate"})
    finally:
        (root / "cellkit.toml").write_text("[board]\ncols = 7\nrows = 4\nsquare_mm = 30\n")


def test_written_detections_say_which_sets_are_left_out_and_why(video_session, tmp_path):
    """Issue 12: the JSON and the review app showed the moving and redundant sets as plain unseen ones."""
    _, session, detections = video_session
    doc = json.loads(write_detections(detections, tmp_path / "detections.json").read_text())
    assert doc["moving_sets"] == [5, 6, 7, 8] and doc["redundant_sets"] == [1, 2, 3, 4, 10, 11]
    assert doc["clock_offsets_ms"] == {"camA": 0.0, "camB": 0.0}
    reasons = unused_views(detections)
    assert reasons[("camB", 6)] == "board moving" and reasons[("camA", 10)] == "no new pose"
    assert set(reasons) == {(c, s) for c in session.cameras for s in [1, 2, 3, 4, 5, 6, 7, 8, 10, 11]}


def test_set_times_are_on_the_common_clock(video_session):
    """Issue 12: set times were the mean of the raw camera times, the clock offsets left in."""
    root, session, _ = video_session
    (root / "cellkit.toml").write_text("[board]\ncols = 7\nrows = 4\nsquare_mm = 30\n"
                                       "[rig]\nclock_offsets_ms = {camB = 33.3}\n")
    try:
        with ThreadPoolExecutor(2) as pool:
            shifted = detect_session(session, BOARD, executor=pool)  # cached detections
    finally:
        (root / "cellkit.toml").write_text("[board]\ncols = 7\nrows = 4\nsquare_mm = 30\n")
    times = {c: np.array([f.time_ms for f in session.frames[c]]) for c in session.cameras}
    both = (shifted.sets >= 0).all(axis=1)
    expected = (times["camA"][shifted.sets[both, 0]] + times["camB"][shifted.sets[both, 1]] - 33.3) / 2
    np.testing.assert_allclose(shifted.set_times_ms[both], expected, atol=1e-9)
    np.testing.assert_allclose(expected, times["camA"][shifted.sets[both, 0]], atol=0.1)  # camB a frame ahead
    np.testing.assert_allclose(build_observations(shifted, keep_all=True).set_times_ms, shifted.set_times_ms)
