"""Detection over a session on disk: truth, flagged corrupt images, the cross-camera cascade, executors, cache."""

import json
import multiprocessing
import os
import shutil
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pytest

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.errors import BoardError, InputError
from cellkit.core.geometry import project_points, rotvec_to_matrix
from cellkit.core.synth.render import render_view
from cellkit.io.calib.detection import (build_observations, detect_session, require_board_seen, summarize_detections,
                                  write_detections)
from cellkit.io.calib.session import read_session

BOARD = Board(7, 4, 30.0)
SIZE = (640, 480)
CAMERA = CameraModel("cam", SIZE, np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]]), np.zeros(5))
# which camera sees the board in which set: set 2 of camA is corrupted on disk, set 3 only camA sees,
# set 4 nobody sees
SEES = {"camA": [True, True, True, True, False], "camB": [True, True, True, False, False]}


def _pose(rng, distance=700.0):
    R = rotvec_to_matrix(rng.normal(0, 0.3, 3))  # the printed side faces the camera
    middle = BOARD.object_points().mean(axis=0)
    return R, np.array([rng.normal(0, 40), rng.normal(0, 30), distance]) - R @ middle


def _write(path: Path, R, t, rng, size=SIZE):
    camera = CameraModel("cam", size, CAMERA.K, CAMERA.dist)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), render_view(camera, BOARD, R, t, rng=rng, noise_sigma=2.0))


def write_session(root: Path, seed=0) -> tuple[Path, dict]:
    """Two cameras x five sets plus two close-ups each; returns the root and the true corners per file."""
    rng = np.random.default_rng(seed)
    truth = {}
    for s in range(5):
        for cam, sees in SEES.items():
            R, t = _pose(rng) if sees[s] else (np.eye(3), np.array([0.0, 0.0, -500.0]))  # behind the camera
            path = root / cam / f"{1000 * (s + 1) + int(rng.integers(0, 15))}.png"
            _write(path, R, t, rng)
            truth[path.name, cam] = project_points(BOARD.object_points(), CAMERA.K, CAMERA.dist, R, t) if sees[s] else None
    for cam in SEES:
        for i in range(2):
            R, t = _pose(rng, distance=450.0)
            _write(root / "intrinsics" / cam / f"{i}.png", R, t, rng)
    corrupt = sorted((root / "camA").glob("*.png"), key=lambda p: int(p.stem))[2]
    corrupt.write_bytes(corrupt.read_bytes()[:500])  # truncated PNG
    truth[corrupt.name, "camA"] = "corrupt"
    return root, truth


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    return write_session(tmp_path_factory.mktemp("det") / "cell")


@pytest.fixture
def fresh(session_dir, tmp_path):
    """A private copy without a cache."""
    root, truth = session_dir
    copy = tmp_path / "cell"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns(".cellkit"))
    return copy, truth


def _corners(det):
    return {(cam, i): (d.corners if d is not None and d.found else None)
            for cam, dets in det.detections.items() for i, d in enumerate(dets)}


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert (a[k] is None) == (b[k] is None), k
        if a[k] is not None:
            np.testing.assert_allclose(a[k], b[k], atol=1e-9)


def test_boards_found_at_their_true_corners_and_the_corrupt_image_flagged(fresh):
    root, truth = fresh
    session = read_session(root)
    det = detect_session(session, BOARD)  # 14 images: the default process pool
    for cam in session.cameras:
        for i, frame in enumerate(session.frames[cam]):
            expected, got = truth[frame.path.name, cam], det.detections[cam][i]
            if isinstance(expected, str):
                assert got is None and frame.path.name in det.errors[(cam, i)]
            elif expected is None:
                assert not got.found
            else:
                assert got.found, frame.path
                err = np.linalg.norm(got.corners - expected, axis=1)
                assert err.mean() < 0.1 and err.max() < 0.4, (frame.path, err.mean(), err.max())
    assert all(d.found for dets in det.closeups.values() for d in dets)
    assert det.image_sizes == {"camA": SIZE, "camB": SIZE}
    assert "unreadable" in summarize_detections(det) and "camA" in summarize_detections(det)


def test_thorough_pass_runs_only_where_another_camera_saw_the_board(fresh):
    root, _ = fresh
    det = detect_session(read_session(root), BOARD, cache=False)
    a, b = det.cameras.index("camA"), det.cameras.index("camB")
    only_a = int(np.flatnonzero([SEES["camA"][s] and not SEES["camB"][s] for s in range(5)])[0])
    nobody = int(np.flatnonzero([not (SEES["camA"][s] or SEES["camB"][s]) for s in range(5)])[0])
    assert det.detections["camB"][det.sets[only_a, b]].thorough
    assert not det.detections["camB"][det.sets[nobody, b]].thorough
    assert not det.detections["camA"][det.sets[nobody, a]].thorough


def test_observations_have_nan_for_unseen_and_unreadable_views(fresh):
    root, _ = fresh
    obs = build_observations(detect_session(read_session(root), BOARD))
    assert obs.corners.shape == (2, 5, 28, 2)
    expected = np.array([SEES[c] for c in obs.cameras])
    expected[obs.index("camA"), 2] = False  # the corrupt image
    assert np.array_equal(obs.seen, expected)
    assert obs.image_sizes == (SIZE, SIZE)
    assert np.all(np.diff(obs.set_times_ms) > 500)
    assert {c: v.shape for c, v in obs.closeups.items()} == {"camA": (2, 28, 2), "camB": (2, 28, 2)}


def test_second_call_is_served_from_the_cache(fresh):
    root, _ = fresh
    session = read_session(root)
    first = detect_session(session, BOARD)
    assert (root / ".cellkit" / "detections.json").exists()
    calls = []
    second = detect_session(session, BOARD, progress=lambda done, total: calls.append((done, total)))
    assert calls[0] == (0, 0)  # nothing left to detect
    _same(_corners(first), _corners(second))
    assert second.errors == first.errors


def test_a_moved_session_is_served_from_its_cache(fresh, tmp_path):
    root, _ = fresh
    first = detect_session(read_session(root), BOARD)
    (tmp_path / "elsewhere").mkdir()
    moved = shutil.move(root, tmp_path / "elsewhere" / "cell")  # a rename: the files keep their times
    calls = []
    again = detect_session(read_session(moved), BOARD, progress=lambda done, total: calls.append((done, total)))
    assert calls[0] == (0, 0)
    _same(_corners(first), _corners(again))


def test_changed_file_is_detected_again_and_corrupt_cache_rebuilt(fresh):
    root, _ = fresh
    session = read_session(root)
    detect_session(session, BOARD)
    victim = session.frames["camB"][0].path
    _write(victim, *_pose(np.random.default_rng(9)), np.random.default_rng(9))
    os.utime(victim, ns=(1, 1))
    calls = []
    detect_session(session, BOARD, progress=lambda done, total: calls.append((done, total)))
    assert calls[0] == (0, 1)
    (root / ".cellkit" / "detections.json").write_text('{"format": "cellkit.detection_cache/2", "entr')
    calls.clear()
    again = detect_session(session, BOARD, progress=lambda done, total: calls.append((done, total)))
    assert calls[0] == (0, 14) and again.detections["camB"][0].found
    assert json.loads((root / ".cellkit" / "detections.json").read_text())["entries"]


def test_local_dask_cluster_and_a_process_pool_give_the_same_result(fresh):
    from dask.distributed import Client, LocalCluster

    root, _ = fresh
    session = read_session(root)
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        local = detect_session(session, BOARD, executor=pool, cache=False)
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        remote = detect_session(session, BOARD, executor=client.get_executor(), cache=False)
    _same(_corners(local), _corners(remote))
    assert remote.errors == local.errors and np.array_equal(remote.sets, local.sets)


def test_mixed_image_sizes_name_the_camera_and_files_and_keep_the_cache(fresh):
    root, _ = fresh
    odd = root / "camB" / "5990.png"
    _write(odd, *_pose(np.random.default_rng(1)), np.random.default_rng(1), size=(320, 240))
    with pytest.raises(InputError, match=r"camera camB.*320 x 240: 5990.png"):
        detect_session(read_session(root), BOARD)
    assert (root / ".cellkit" / "detections.json").exists()


def test_wrong_board_never_found_gets_a_hint_naming_the_real_size(fresh):
    root, _ = fresh
    wrong = Board(9, 6, 30.0)
    det = detect_session(read_session(root), wrong)
    assert not any(d is not None and d.found for dets in det.detections.values() for d in dets)
    with pytest.raises(BoardError, match=r"camera camA: the 9 x 6 board was never found.*found a 7 x 4 board"):
        require_board_seen(det)


def test_square_board_is_refused_before_any_work(fresh):
    root, _ = fresh
    with pytest.raises(BoardError, match="quarter turn"):
        detect_session(read_session(root), Board(6, 6, 30.0))
    assert not (root / ".cellkit").exists()


def test_written_detections_hold_every_view(fresh, tmp_path):
    root, _ = fresh
    det = detect_session(read_session(root), BOARD)
    doc = json.loads(write_detections(det, tmp_path / "out" / "det.json").read_text())
    assert doc["format"] == "cellkit.detections/1" and doc["cameras"] == ["camA", "camB"]
    view = doc["views"]["camB"][0]
    assert view["found"] and np.allclose(view["corners"], det.detections["camB"][0].corners)
    assert view["reason"] is None
    missed = [v for cam in doc["views"].values() for v in cam if not v["found"] and not v["error"]]
    assert all(v["reason"] for v in missed)  # every view not found says why
    assert doc["views"]["camA"][2]["error"] and len(doc["closeups"]["camA"]) == 2
