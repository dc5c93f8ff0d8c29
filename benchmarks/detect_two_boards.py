"""A board the image border cuts off beside a whole one: does the cut-off verdict hide the whole board?

Each rendered 640 x 480 scene holds a 7 x 4 board cut by the left border (squares of 30-45 px) and a whole,
small 7 x 4 board at the bottom right (squares of 6-12 px, or 5-10 px blurred more with ``--hard``). cellkit
(``detect_corners(..., thorough=True)``) and plain OpenCV (``findChessboardCorners``, ADAPTIVE_THRESH |
NORMALIZE_IMAGE) look for the whole one; a find counts when every corner is within 2 px of the truth. Prints
how many each found, how many plain OpenCV found and cellkit lost (the target: none), and how many scenes
cellkit named ``partial``.

    python benchmarks/detect_two_boards.py [--scenes 60] [--hard]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "core" / "calib"))

from cellkit.core.calib.detection.detect import detect_corners  # noqa: E402
from test_detect import BOARD, pose_homography, render  # noqa: E402  (the detector tests' renderer)
from test_saddle_grid import _paper  # noqa: E402

SIZE = (640, 480)
FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE


def worst_error(corners: np.ndarray, truth: np.ndarray) -> float:
    """Largest corner error (px) in the better of the detector's order and its reversal."""
    return min(float(np.linalg.norm(c - truth, axis=1).max()) for c in (corners, corners[::-1]))


def scene(rng: np.random.Generator, seed: int, hard: bool) -> tuple[np.ndarray, np.ndarray]:
    H_cut = pose_homography(SIZE, rng.uniform(30, 45), rng.uniform(0, 20), rng.uniform(-10, 10),
                            (rng.uniform(20, 70), rng.uniform(120, 200)))
    square = rng.uniform(5, 10) if hard else rng.uniform(6, 12)
    tilt, roll = (rng.uniform(0, 50), rng.uniform(-90, 90)) if hard else (rng.uniform(15, 45), rng.uniform(-60, 60))
    H_whole = pose_homography(SIZE, square, tilt, roll, (rng.uniform(380, 520), rng.uniform(330, 400)))
    cut, _ = render(H_cut, 7, 4, SIZE, noise=0)
    whole, truth = render(H_whole, 7, 4, SIZE, noise=0, blur=1.3 if hard else 0.8)
    img = np.where(_paper(H_whole, 7, 4, SIZE), whole, cut).astype(float)
    img += np.random.default_rng(seed).normal(0, 2.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8), truth


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenes", type=int, default=60)
    parser.add_argument("--hard", action="store_true", help="smaller, more blurred and more tilted whole boards")
    args = parser.parse_args()
    rng = np.random.default_rng(11 if args.hard else 5)
    n = found_ck = found_cv = lost = partial = 0
    for k in range(args.scenes):
        img, truth = scene(rng, k, args.hard)
        if not ((truth > 5).all() and (truth < np.array(SIZE) - 5).all()):
            continue
        n += 1
        det = detect_corners(img, BOARD, thorough=True)
        ok_cv, plain = cv2.findChessboardCorners(img, BOARD.pattern_size, flags=FLAGS)
        ck = det.found and worst_error(det.corners, truth) < 2
        cv = bool(ok_cv) and worst_error(plain.reshape(-1, 2), truth) < 2
        found_ck, found_cv, lost, partial = found_ck + ck, found_cv + cv, lost + (cv and not ck), partial + det.partial
    print(f"{n} scenes: the whole board found by cellkit {found_ck}, plain OpenCV {found_cv}; "
          f"plain OpenCV found and cellkit lost {lost}; cellkit named 'partial' {partial}")


if __name__ == "__main__":
    main()
