"""ChArUco detection on caliscope's real session: cellkit's cascade vs a plain OpenCV CharucoDetector loop.

For every frame of sample_data/caliscope_4cam (four 1280 x 720 webcams, 48 frames each, decoded once,
before timing), in this one process:

* plain OpenCV: ``cv2.aruco.CharucoDetector(board).detectBoard`` on the inverted frame (the board is
  printed white-on-black), default parameters, as caliscope's tracker does;
* cellkit: `cellkit.core.calib.detection.charuco.detect_charuco` (polarity, back side, upscaled passes), each frame
  on its own;
* cellkit remembering: the same cascade, each camera's frame trying first the pass that found the board in
  its previous frame (``first=``, `remembered_pass`), as the session's detection loop does.

A board counts as found with >= 4 corners. Prints boards found per camera, mean corners per found board and
ms per frame for all three (timed frame by frame in turn, so that a load change hits all three), which
cellkit pass found each board, and whether remembering changed any corner.

    python benchmarks/charuco.py
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellkit.core.calib.detection.charuco import charuco_board, detect_charuco, remembered_pass  # noqa: E402
from cellkit.io.calib.caliscope import read_caliscope_board  # noqa: E402

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data" / "caliscope_4cam"


def frames_of(video: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(video))
    out = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        out.append(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY))
    capture.release()
    return out


def found_counts(dets) -> list[int]:
    """Corners of every found board (>= 4), one entry per found board."""
    counts = [int(np.isfinite(d.corners).all(axis=1).sum()) if d.found else 0 for d in dets]
    return [n for n in counts if n >= 4]


def same_corners(a, b) -> bool:
    return a.found == b.found and (not a.found or np.array_equal(a.corners, b.corners, equal_nan=True))


def main() -> None:
    board = read_caliscope_board(SAMPLE / "charuco.toml")
    plain = cv2.aruco.CharucoDetector(charuco_board(board))
    print(f"{board.describe()}; OpenCV {cv2.__version__}, {cv2.getNumThreads()} threads")
    print(f"{'camera':>7}  {'frames':>6}  {'plain found':>11}  {'corners':>7}  {'ms/frame':>8}  "
          f"{'cellkit found':>13}  {'corners':>7}  {'ms/frame':>8}  {'remembering':>11}  {'ms/frame':>8}  passes")
    totals = np.zeros(6)
    changed = 0
    for video in sorted(SAMPLE.glob("cam_*.mp4")):
        frames = frames_of(video)
        counts_plain, dets, kept, first = [], [], [], None
        spent = np.zeros(3)  # s: plain, cellkit, remembering; interleaved frame by frame against load drift
        for gray in frames:
            t0 = time.perf_counter()
            _, ids, _, _ = plain.detectBoard(255 - gray if board.inverted else gray)
            t1 = time.perf_counter()
            dets.append(detect_charuco(gray, board))
            t2 = time.perf_counter()
            kept.append(detect_charuco(gray, board, first=first))
            t3 = time.perf_counter()
            first = remembered_pass(first, kept[-1])
            counts_plain.append(0 if ids is None else len(ids))
            spent += [t1 - t0, t2 - t1, t3 - t2]
        changed += sum(not same_corners(a, b) for a, b in zip(dets, kept))
        found_plain = [n for n in counts_plain if n >= 4]
        found, found_kept = found_counts(dets), found_counts(kept)
        passes = Counter(d.pass_name for d in dets if d.found)
        ms = 1000 * spent / len(frames)
        totals += [len(found_plain), len(found), len(found_kept), *spent]
        print(f"{video.stem:>7}  {len(frames):>6}  {len(found_plain):>11}  {np.mean(found_plain or [0]):>7.1f}  "
              f"{ms[0]:>8.1f}  {len(found):>13}  {np.mean(found or [0]):>7.1f}  {ms[1]:>8.1f}  "
              f"{len(found_kept):>11}  {ms[2]:>8.1f}  {dict(passes)}")
    print(f"all: plain {int(totals[0])} boards, cellkit {int(totals[1])}, remembering {int(totals[2])} "
          f"({changed} frames with other corners); time cellkit / plain {totals[4] / totals[3]:.2f}x, "
          f"remembering / plain {totals[5] / totals[3]:.2f}x")


if __name__ == "__main__":
    main()
