"""caliscope sessions on real data (sample_data/caliscope_4cam): import, per-frame video times, ChArUco
detection on every camera (cam_1 sees only the board's back), caliscope's own rigidity figure, the
camera_array.toml round trip, and the errors for missing files and wrong board specs."""

import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from cellkit.core.calib.board import Board
from cellkit.core.calib.detection.charuco import detect_charuco
from cellkit.core.calib.evaluation.rigidity import board_rigidity
from cellkit.core.errors import BoardError, CalibrationError, InputError
from cellkit.io.calib.caliscope import (CALISCOPE_CALIBRATION, import_caliscope, read_caliscope_board,
                                        read_camera_array)
from cellkit.io.calib.detection import detect_session, require_board_seen
from cellkit.io.calib.session import read_session
from cellkit.io.calibration_file import read_calibration
from cellkit.io.exporters import export_calibration
from cellkit.io.images import load_gray

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "caliscope_4cam"
SETS = range(2, 48, 9)  # 6 of the 48 synchronised sets keep the test short


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    out = tmp_path_factory.mktemp("caliscope") / "session"
    info = import_caliscope(SAMPLE, out)
    return out, info


@pytest.fixture(scope="module")
def session(imported):
    return read_session(imported[0])


def test_board_maps_caliscope_fields():
    board = read_caliscope_board(SAMPLE / "charuco.toml")
    assert board == Board.charuco(4, 5, 54.0, marker_mm=40.5, dictionary="DICT_4X4_1000", inverted=True)


def test_import_writes_a_session_with_per_frame_times(imported, session):
    out, info = imported
    assert info["cameras"] == ["cam_0", "cam_1", "cam_2", "cam_3"] and info["frames"]["cam_2"] == 48
    assert session.cameras == ("cam_0", "cam_1", "cam_2", "cam_3")
    assert session.board.is_charuco and session.board.inverted
    # frame k of each video carries the k-th sorted frame_time of caliscope's CSV, in ms
    rows = np.genfromtxt(SAMPLE / "timestamps.csv", delimiter=",", names=True)
    cam1 = np.sort(rows["frame_time"][rows["cam_id"] == 1]) * 1000.0
    frames = session.frames["cam_1"]
    assert [f.video_index for f in frames] == list(range(48))
    assert np.allclose([f.time_ms for f in frames], cam1, atol=1e-6)
    assert set(session.factory) == set(session.cameras)
    reference = read_calibration(out / CALISCOPE_CALIBRATION)
    assert reference.camera("cam_0").t == pytest.approx([-642.5176710599999, 262.8680995431283, 1451.5383168392715])


@pytest.fixture(scope="module")
def corners(session):
    """ChArUco corners (4, len(SETS), 12, 2) of a few synchronised sets, and the pass that found each view."""
    from cellkit.core.calib.sync import synchronise

    times = [np.array([f.time_ms for f in session.frames[c]]) for c in session.cameras]
    sets = synchronise(times, session.sync_tolerance_ms)[list(SETS)]
    out = np.full((4, len(sets), session.board.n_corners, 2), np.nan)
    passes = {}
    for c, cam in enumerate(session.cameras):
        for k, i in enumerate(sets[:, c]):
            det = detect_charuco(load_gray(session.frames[cam][i]), session.board)
            passes.setdefault(cam, []).append(det.pass_name)
            if det.found:
                out[c, k] = det.corners
    return out, passes


def test_every_camera_sees_the_board_cam_1_from_behind(corners):
    pts, passes = corners
    found = np.isfinite(pts).all(axis=-1).sum(axis=-1) >= 4
    assert found[0].sum() >= 5 and found[1].sum() >= 5 and found[2].sum() >= 5 and found[3].sum() >= 2
    assert set(passes["cam_1"]) <= {"charuco_back", ""}  # cam_1 faces the printed back of the board


def test_detection_remembers_each_cameras_pass(session, monkeypatch):
    """cam_1 sees only the back: after its first frame, one look a frame instead of three."""
    from cellkit.core.calib.detection import charuco
    from cellkit.io.calib.detection import _detect_batch

    looks = []
    look = charuco._corners
    monkeypatch.setattr(charuco, "_corners", lambda *a: looks.append(1) or look(*a))
    frames = [session.frames["cam_1"][i] for i in (10, 11, 12)] + [session.frames["cam_0"][10]]
    results = _detect_batch([(f, None, None) for f in frames], session.board)
    assert [r[0].pass_name for r in results] == ["charuco_back"] * 3 + ["charuco"]
    assert len(looks) == 3 + 1 + 1 + 1  # cam_0 keeps its own memory: none yet, its first pass finds it
    assert all(np.array_equal(r[0].corners, detect_charuco(load_gray(f), session.board).corners, equal_nan=True)
               for r, f in zip(results, frames))


def test_caliscope_calibration_rigidity_on_its_own_data(session, corners):
    """caliscope's calibration triangulates the board to well under a millimetre (0.62 mm RMSE over all 47
    sets without cam_1, benchmarks/caliscope.py), and cam_1's back-side corners agree with it."""
    calibration = read_camera_array(SAMPLE / "camera_array.toml")
    pts = corners[0]
    r = board_rigidity(pts, session.board, calibration.cameras)
    assert r.n_sets == len(SETS) and 0.2 < r.rmse_mm < 1.0 and abs(r.bias_mm) < 0.6
    # cam_1's corners join the others' without making the board less rigid: mirrored back or misnumbered
    # corners would be centimetres off
    without = board_rigidity(np.where(np.arange(4)[:, None, None, None] == 1, np.nan, pts), session.board,
                             calibration.cameras)
    assert r.errors_mm.size > without.errors_mm.size and r.rmse_mm < without.rmse_mm + 0.1


def test_camera_array_round_trip(tmp_path):
    calibration = read_camera_array(SAMPLE / "camera_array.toml")
    [path] = export_calibration(calibration, "caliscope", tmp_path)
    assert path.name == "camera_array.toml"
    back = read_camera_array(path)
    for a, b in zip(calibration.cameras, back.cameras):
        assert a.name == b.name and a.image_size == b.image_size
        for x, y in ((a.K, b.K), (a.dist, b.dist), (a.R, b.R), (a.t, b.t)):
            assert np.allclose(x, y, rtol=0, atol=1e-9)


def test_a_lens_caliscope_cannot_hold_is_refused_not_truncated(tmp_path):
    calibration = read_camera_array(SAMPLE / "camera_array.toml")
    cam = calibration.cameras[1]
    fisheye = replace(cam, model="fisheye", dist=np.array([0.02, -0.01, 0.003, -0.001]))
    calibration = replace(calibration, cameras=(calibration.cameras[0], fisheye, *calibration.cameras[2:]))
    with pytest.raises(CalibrationError, match=rf"camera '{cam.name}' to caliscope: its lens model is 'fisheye'"):
        export_calibration(calibration, "caliscope", tmp_path)
    assert not (tmp_path / "camera_array.toml").exists()


@pytest.mark.parametrize("missing", ["charuco.toml", "timestamps.csv"])
def test_missing_file_is_named(tmp_path, missing):
    src = tmp_path / "src"
    shutil.copytree(SAMPLE, src)
    (src / missing).unlink()
    with pytest.raises(InputError, match=missing):
        import_caliscope(src, tmp_path / "out")


def test_video_times_csv_errors_name_the_file(imported, tmp_path):
    root = tmp_path / "s"
    root.mkdir()
    shutil.copyfile(imported[0] / "cam_0.mp4", root / "cam_0.mp4")
    (root / "timestamps.csv").write_text("camera,frame,time_ms\ncam_0,0,10.0\ncam_0,x,20\n")
    with pytest.raises(InputError, match=r"timestamps.csv: line 3"):
        read_session(root)
    (root / "timestamps.csv").write_text("camera,frame,time_ms\ncam_0,0,10.0\ncam_0,99,20\n")
    with pytest.raises(InputError, match=r"lists frames \[99\] but its video cam_0.mp4 has 48 frames"):
        read_session(root)


def test_wrong_board_spec_names_the_camera_and_what_it_found(tmp_path):
    """A session whose [board] has rows and columns swapped: markers, no corners, and the fix."""
    root = tmp_path / "s"
    root.mkdir()
    capture = cv2.VideoCapture(str(SAMPLE / "cam_2.mp4"))
    images = []
    for _ in range(2):
        ok, frame = capture.read()
        images.append(frame)
    capture.release()
    (root / "cam_2").mkdir()
    for k, image in enumerate(images):
        cv2.imwrite(str(root / "cam_2" / f"{1000 + 166 * k}.png"), image)
    (root / "cellkit.toml").write_text('[board]\ntype = "charuco"\ncolumns = 5\nrows = 4\nsquare_mm = 54\n'
                                       'marker_ratio = 0.75\ndictionary = "DICT_4X4_1000"\ninverted = true\n')
    session = read_session(root)
    detections = detect_session(session, session.board, cache=False)
    with pytest.raises(BoardError, match=r"camera cam_2: the ChArUco 5 x 4 squares.*markers of the board.*"
                                         r"4 x 5 squares \(rows and columns swapped\)"):
        require_board_seen(detections)


def test_calibration_file_keeps_a_charuco_board(tmp_path):
    from cellkit.io.calibration_file import write_calibration

    board = read_caliscope_board(SAMPLE / "charuco.toml")
    calibration = read_camera_array(SAMPLE / "camera_array.toml", board)
    back = read_calibration(write_calibration(calibration, tmp_path / "c.json"))
    assert back.board == board and back.reference == "cam_1"


def test_partial_detections_survive_the_cache(tmp_path):
    from cellkit.core.calib.detection.detect import Detection
    from cellkit.core.calib.detection.quality import ViewQuality
    from cellkit.io.calib.detection_cache import DetectionCache, frame_key
    from cellkit.io.calib.session import Frame

    board = read_caliscope_board(SAMPLE / "charuco.toml")
    frame = Frame("cam_0", 0.0, SAMPLE / "cam_0.mp4", 3)
    corners = np.arange(24, dtype=float).reshape(12, 2)
    corners[5:] = np.nan
    det = Detection(corners, ViewQuality(1.0, 0.1, 10.0, (1, 1), 20.0), "charuco", True)
    cache = DetectionCache.open(tmp_path)
    key = frame_key(frame, board)
    assert key != frame_key(frame, Board(3, 4, 54.0))  # a checkerboard of the same size is another entry
    cache.put(key, det, (1280, 720), None)
    cache.save()
    back, size, error = DetectionCache.open(tmp_path).get(key)
    np.testing.assert_array_equal(back.corners, corners)
    assert size == (1280, 720) and back.pass_name == "charuco"
