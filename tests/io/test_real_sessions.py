"""The shipped OpenCV stereo samples as a session: read_session -> load_gray -> detect -> sync -> calibrate_rig.

The numbers the calibration must reach are checked in tests/core/test_real_data.py; this file checks that
the session path (cellkit.toml, file stems as times, the image loader, synchronisation) delivers the same
observations as reading the files by hand.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from cellkit.core.calib.board import Board
from cellkit.core.calib.detection.detect import detect_corners
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.pipeline import calibrate_rig
from cellkit.core.calib.sync import set_times, synchronise
from cellkit.io.images import load_gray
from cellkit.io.calib.session import read_session

STEREO = Path(__file__).resolve().parents[2] / "sample_data" / "opencv_stereo"
TIMES_MS = [1000.0 * n for n in (1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14)]  # OpenCV never shipped pair 10


@pytest.fixture(scope="module")
def session():
    return read_session(STEREO)


@pytest.fixture(scope="module")
def observations(session):
    """Observations built the way a user's session is: detections per frame, then synchronised sets."""
    times = [np.array([f.time_ms for f in session.frames[c]]) for c in session.cameras]
    sets = synchronise(times, session.sync_tolerance_ms)
    n = session.board.n_corners
    per_camera = {c: [detect_corners(load_gray(f), session.board).corners for f in session.frames[c]]
                  for c in session.cameras}
    corners = np.full((len(session.cameras), len(sets), n, 2), np.nan)
    for s, row in enumerate(sets):
        for c, (name, index) in enumerate(zip(session.cameras, row)):
            if index >= 0 and per_camera[name][index] is not None:
                corners[c, s] = per_camera[name][index]
    sizes = tuple(load_gray(session.frames[c][0]).shape[::-1] for c in session.cameras)
    return Observations(session.cameras, sizes, corners, set_times(sets, times))


def test_session_config_and_frames(session):
    assert session.cameras == ("left", "right")
    assert session.board == Board(9, 6, 1.0)
    assert session.reference == "left" and session.sync_tolerance_ms == 60.0
    assert session.closeups == {} and session.warnings == ()
    for camera in session.cameras:
        assert [f.time_ms for f in session.frames[camera]] == TIMES_MS
        assert all(f.path.parent.name == camera and f.video_index is None for f in session.frames[camera])


def test_load_gray_is_the_jpeg_as_decoded_by_opencv(session):
    for camera in session.cameras:
        frame = session.frames[camera][0]
        gray = load_gray(frame)
        assert gray.dtype == np.uint8 and gray.shape == (480, 640)
        np.testing.assert_array_equal(gray, cv2.imread(str(frame.path), cv2.IMREAD_GRAYSCALE))


def test_sets_pair_the_same_capture_and_every_view_is_seen(observations):
    assert observations.corners.shape == (2, 13, 54, 2)
    np.testing.assert_array_equal(observations.set_times_ms, TIMES_MS)
    assert observations.seen.all()
    assert observations.image_sizes == ((640, 480), (640, 480))


def test_session_calibrates_to_opencvs_baseline(session, observations):
    run = calibrate_rig(observations, session.board, method="ba", reference=session.reference)
    left, right = run.calibration.cameras
    assert run.calibration.reference == "left"
    assert abs(np.linalg.norm(right.t) / 3.345 - 1) < 0.01  # squares; OpenCV's stereoCalibrate: 3.345
    assert right.t[0] < 0  # the right camera sits at +x of the left one: x_right = R x_left + t
    assert left.rms_px <= 0.408 * 1.02 and right.rms_px <= 0.458 * 1.02
