"""Corner detection on real photographs nobody here took: cellkit against plain OpenCV, image by image.

For every real checkerboard set in ``sample_data`` (OpenCV's stereo pairs, Pose2Sim's intrinsics photos,
the ROS fisheye camera with its half-turn-symmetric 6 x 8 board), in this one process and one core:

* cellkit: ``detect_corners(gray, board, thorough=True)`` (its own grid detector on two pyramid levels,
  OpenCV's on one, plain and thresholded, then the ROI passes), as a one-camera session runs it;
* plain OpenCV: ``cv2.findChessboardCorners`` (ADAPTIVE_THRESH | NORMALIZE_IMAGE) then ``cv2.cornerSubPix``
  with a 5 x 5 half-window.

Prints boards found by each, the time ratio, and the corner quality as each view's reprojection RMS under
its own plain PnP pose with the set's intrinsics fitted by plain OpenCV on each corner set (lower is
better: the corners agree better with one rigid board). Targets (issue 18): found >= plain; speed >= 5x.

With ``--floor`` it also times, per set, only the OpenCV calls cellkit's grid pass cannot do without (the pyramid
down to its level, the saddle filter and peak mask there, one ``cv2.cornerSubPix`` per level from there up on
each found board's corners), and prints the speed that would leave if every other step cost nothing: where it
is under 5x, the 5x target needs another design, not faster Python (OpenCV's 640 x 480 stereo images).

With ``--session`` it also times what ``cellkit detect`` does: each set copied into a one-camera session and
detected by ``detect_session`` (images read in the workers, all cores, no cache) on a process pool started
once before timing (its start is printed apart), against the plain loop reading the same files.

    python benchmarks/detect_real.py [--repeat 1] [--floor] [--session] [--jobs N]
"""

from __future__ import annotations

import argparse
import importlib
import os
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellkit.core.calib.board import Board  # noqa: E402
from cellkit.core.calib.detection.board_search import saddle_peak_mask, saddle_response  # noqa: E402
from cellkit.core.calib.detection.detect import GRID_LEVELS_PX, _pyramid, detect_corners  # noqa: E402

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"
PLAIN_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)


def real_sets() -> list[tuple[str, Board, list[Path], bool]]:
    """(name, board, images, fisheye) of each real checkerboard set shipped in sample_data."""
    stem = lambda p: int(p.stem)  # noqa: E731
    sets = [(f"opencv_stereo/{side}", Board(9, 6, 1.0), sorted((SAMPLE / "opencv_stereo" / side).glob("*.jpg"), key=stem),
             False) for side in ("left", "right")]
    for cam in sorted((SAMPLE / "pose2sim_calibration" / "intrinsics").glob("int_cam*_img")):
        sets.append((f"pose2sim/{cam.name}", Board(4, 7, 60.0), sorted(cam.glob("*.jpg")), False))
    sets.append(("ros_fisheye_mono", Board(6, 8, 1.0), sorted((SAMPLE / "ros_fisheye_mono" / "cam").glob("*.png"), key=stem),
                 True))
    return sets


def plain_opencv(gray: np.ndarray, board: Board) -> np.ndarray | None:
    ok, corners = cv2.findChessboardCorners(gray, board.pattern_size, flags=PLAIN_FLAGS)
    if not ok:
        return None
    return cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), SUBPIX).reshape(-1, 2).astype(np.float64)


def view_rms(views: list[np.ndarray], board: Board, size: tuple[int, int], fisheye: bool) -> float:
    """Pooled reprojection RMS of plain OpenCV's calibration on these corners (each view's pose free)."""
    obj = board.object_points()
    if len(views) < 3:
        return float("nan")
    if fisheye:
        objs = [obj.reshape(-1, 1, 3)] * len(views)
        pts = [np.ascontiguousarray(v.reshape(-1, 1, 2)) for v in views]
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        rms, *_ = cv2.fisheye.calibrate(objs, pts, size, np.zeros((3, 3)), np.zeros((4, 1)), flags=flags)
    else:
        rms, *_ = cv2.calibrateCamera([obj.astype(np.float32)] * len(views), [v.astype(np.float32) for v in views],
                                      size, None, None)
    return float(rms)


def primitives_floor(images: list[np.ndarray], found: list[np.ndarray | None]) -> float:
    """Seconds the OpenCV calls of the grid pass alone take on ``images``: the pyramid to the level <= 600 px,
    the saddle filter and its peak mask there, and for each found board (n, 2) one 5 x 5 ``cornerSubPix`` per
    level from there up to the image."""
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.01)
    t0 = time.perf_counter()
    for gray, corners in zip(images, found):
        levels = [level for level, _ in _pyramid(gray, GRID_LEVELS_PX[0])]  # the grid pass's own pyramid
        saddle_peak_mask(saddle_response(levels[-1]), np.ones((3, 3), np.uint8), 0.05)
        if corners is not None:
            pts = (corners / 2 ** (len(levels) - 1)).reshape(-1, 1, 2).astype(np.float32)
            for k, level in enumerate(reversed(levels)):
                pts = cv2.cornerSubPix(level, pts * (2 if k else 1), (5, 5), (-1, -1), criteria)
    return time.perf_counter() - t0


def _as_session(name: str, board: Board, files: list[Path], root: Path) -> Path:
    """A one-camera session of ``files`` (renamed to capture times 1000, 2000, ... ms) under ``root``."""
    folder = root / name.replace("/", "_")
    (folder / "cam").mkdir(parents=True)
    for k, f in enumerate(files, start=1):
        shutil.copyfile(f, folder / "cam" / f"{k * 1000}{f.suffix}")
    (folder / "cellkit.toml").write_text(f"[board]\ncols = {board.cols}\nrows = {board.rows}\nsquare_mm = 1.0\n"
                                         '[rig]\ncameras = ["cam"]\nreference = "cam"\n')
    return folder


def sessions(jobs: int) -> None:
    """Wall clock of detect_session on a warm pool against the plain loop reading the same files."""
    from cellkit.io.calib.detection import detect_session
    from cellkit.io.calib.session import read_session

    t0 = time.perf_counter()
    pool = ProcessPoolExecutor(jobs, mp_context=get_context("spawn"))
    list(pool.map(_warm, range(jobs)))
    print(f"\nas `cellkit detect` runs it: a pool of {jobs} processes (started in {time.perf_counter() - t0:.1f} s, "
          "not counted) against the plain loop, both reading the files")
    print(f"{'set':28s} {'cellkit':>7s} {'plain':>5s} {'ms/img ck':>9s} {'ms/img cv':>9s} {'speed':>6s}")
    totals = np.zeros(4)
    with tempfile.TemporaryDirectory() as tmp:
        for name, board, files, _ in real_sets():
            session = read_session(_as_session(name, board, files, Path(tmp)))
            t0 = time.perf_counter()
            found = detect_session(session, board, executor=pool, cache=False)
            t_ck = time.perf_counter() - t0
            t0 = time.perf_counter()
            plain = [plain_opencv(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), board) for f in files]
            t_cv = time.perf_counter() - t0
            n_ck = sum(d is not None and d.found for d in found.detections["cam"])
            n_cv = sum(c is not None for c in plain)
            totals += [n_ck, n_cv, t_ck, t_cv]
            print(f"{name:28s} {n_ck:7d} {n_cv:5d} {1e3 * t_ck / len(files):9.1f} {1e3 * t_cv / len(files):9.1f} "
                  f"{t_cv / t_ck:5.2f}x")
    pool.shutdown()
    print(f"{'all':28s} {int(totals[0]):7d} {int(totals[1]):5d} {'':9s} {'':9s} {totals[3] / totals[2]:5.2f}x")


def _warm(_: int) -> None:
    importlib.import_module("cellkit.io.calib.detection")  # the workers import what they will run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeat", type=int, default=1, help="time each loop this many times (best kept)")
    parser.add_argument("--floor", action="store_true", help="also time the grid pass's OpenCV calls alone")
    parser.add_argument("--session", action="store_true", help="also time detect_session on a process pool")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes for --session")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    print(f"{'set':28s} {'images':>6s} {'cellkit':>7s} {'plain':>5s} {'ms/img ck':>9s} {'ms/img cv':>9s} "
          f"{'speed':>6s} {'rms ck':>7s} {'rms cv':>7s}")
    totals = np.zeros(4)
    _, first_board, first_files, _ = real_sets()[0]
    warm = cv2.imread(str(first_files[0]), cv2.IMREAD_GRAYSCALE)
    detect_corners(warm, first_board, thorough=True)  # first calls (imports, OpenCV's buffers) not timed
    plain_opencv(warm, first_board)
    for name, board, files, fisheye in real_sets():
        images = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
        size = (images[0].shape[1], images[0].shape[0])
        t_ck = t_cv = np.inf
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            ours = [detect_corners(g, board, thorough=True) for g in images]
            t_ck = min(t_ck, time.perf_counter() - t0)
            t0 = time.perf_counter()
            theirs = [plain_opencv(g, board) for g in images]
            t_cv = min(t_cv, time.perf_counter() - t0)
        found_ck = [d.corners for d in ours if d.found]
        found_cv = [c for c in theirs if c is not None]
        misses = [f"{f.name}: {d.reason}" for f, d in zip(files, ours) if not d.found]
        totals += [len(found_ck), len(found_cv), t_ck, t_cv]
        print(f"{name:28s} {len(images):6d} {len(found_ck):7d} {len(found_cv):5d} {1e3 * t_ck / len(images):9.1f} "
              f"{1e3 * t_cv / len(images):9.1f} {t_cv / t_ck:5.2f}x {view_rms(found_ck, board, size, fisheye):7.3f} "
              f"{view_rms(found_cv, board, size, fisheye):7.3f}")
        for line in misses:
            print(f"    cellkit missed {line}")
        if args.floor:
            t_floor = min(primitives_floor(images, [d.corners for d in ours]) for _ in range(args.repeat))
            print(f"    floor: the grid pass's OpenCV calls alone {1e3 * t_floor / len(images):.2f} ms/img, "
                  f"so at most {t_cv / t_floor:.1f}x plain with every other step free")
    print(f"{'all':28s} {'':6s} {int(totals[0]):7d} {int(totals[1]):5d} {'':9s} {'':9s} {totals[3] / totals[2]:5.2f}x")
    if args.session:
        sessions(args.jobs)


if __name__ == "__main__":
    main()
