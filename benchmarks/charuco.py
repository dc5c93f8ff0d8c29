"""ChArUco detection on caliscope's real session: cellkit's cascade vs a plain OpenCV CharucoDetector loop.

For every frame of sample_data/caliscope_4cam (four 1280 x 720 webcams, 48 frames each, decoded once,
before timing), in this one process:

* plain OpenCV: ``cv2.aruco.CharucoDetector(board).detectBoard`` on the inverted frame (the board is
  printed white-on-black), default parameters, as caliscope's tracker does;
* cellkit: `cellkit.core.calib.charuco.detect_charuco` (polarity, back side, upscaled passes).

A board counts as found with >= 4 corners. Prints boards found per camera, mean corners per found board and
ms per frame for both, and which cellkit pass found each board.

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

from cellkit.core.calib.charuco import charuco_board, detect_charuco  # noqa: E402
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


def main() -> None:
    board = read_caliscope_board(SAMPLE / "charuco.toml")
    plain = cv2.aruco.CharucoDetector(charuco_board(board))
    print(f"{board.describe()}; OpenCV {cv2.__version__}, {cv2.getNumThreads()} threads")
    header = f"{'camera':>7}  {'frames':>6}  {'plain found':>11}  {'corners':>7}  {'ms/frame':>8}  " \
             f"{'cellkit found':>13}  {'corners':>7}  {'ms/frame':>8}  passes"
    print(header)
    totals = np.zeros(4)
    for video in sorted(SAMPLE.glob("cam_*.mp4")):
        frames = frames_of(video)
        t0 = time.perf_counter()
        counts_plain = []
        for gray in frames:
            _, ids, _, _ = plain.detectBoard(255 - gray if board.inverted else gray)
            counts_plain.append(0 if ids is None else len(ids))
        t1 = time.perf_counter()
        dets = [detect_charuco(gray, board) for gray in frames]
        t2 = time.perf_counter()
        counts = [int(np.isfinite(d.corners).all(axis=1).sum()) if d.found else 0 for d in dets]
        found_plain = [n for n in counts_plain if n >= 4]
        found = [n for n in counts if n >= 4]
        passes = Counter(d.pass_name for d in dets if d.found)
        ms_plain, ms = 1000 * (t1 - t0) / len(frames), 1000 * (t2 - t1) / len(frames)
        totals += [len(found_plain), len(found), t1 - t0, t2 - t1]
        print(f"{video.stem:>7}  {len(frames):>6}  {len(found_plain):>11}  {np.mean(found_plain or [0]):>7.1f}  "
              f"{ms_plain:>8.1f}  {len(found):>13}  {np.mean(found or [0]):>7.1f}  {ms:>8.1f}  {dict(passes)}")
    print(f"all: plain {int(totals[0])} boards, cellkit {int(totals[1])} boards; time cellkit / plain "
          f"{totals[3] / totals[2]:.2f}x")


if __name__ == "__main__":
    main()
