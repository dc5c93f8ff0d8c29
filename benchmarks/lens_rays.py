"""Ray of every pixel of a wide-angle camera: cellkit's checked inverse against OpenCV, per lens model.

    python benchmarks/lens_rays.py [--width 1280] [--height 720] [--repeat 3]

For the synthetic wide-angle cameras of `cellkit synth --lens fisheye|rational` (`default_rig`), times
`cellkit.core.triangulate.undistort_pixels` on every pixel centre (fisheye: the one-dimensional radial
inverse; rational: the 2 x 2 Newton iteration), and OpenCV's unchecked fixed-point inverse
(`cv2.fisheye.undistortPoints` / `cv2.undistortPoints`) as the peer; prints seconds, the ratio to
OpenCV, and the largest disagreement with OpenCV (px) where both answer.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from cellkit.core.synth.rig import default_rig
from cellkit.core.triangulate import undistort_pixels


def _best_of(repeat: int, work):
    best, out = np.inf, None
    for _ in range(repeat):
        start = time.perf_counter()
        out = work()
        best = min(best, time.perf_counter() - start)
    return best, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    ys, xs = np.mgrid[0:args.height, 0:args.width].astype(np.float64)
    pixels = np.stack([xs.ravel(), ys.ravel()], axis=1)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-14)
    print(f"{len(pixels)} pixels ({args.width} x {args.height}), best of {args.repeat}")
    for model in ("fisheye", "rational"):
        camera = default_rig(2, 0, model)[0]
        K, dist = camera.K, camera.dist
        ours, ideal = _best_of(args.repeat, lambda: undistort_pixels(pixels, K, dist, model))
        if model == "fisheye":
            peer = lambda: cv2.fisheye.undistortPoints(pixels.reshape(-1, 1, 2), K, dist, P=K, criteria=criteria)
        else:
            peer = lambda: cv2.undistortPoints(pixels.reshape(-1, 1, 2), K, dist, P=K, criteria=criteria)
        theirs, ref = _best_of(args.repeat, peer)
        both = np.isfinite(ideal).all(axis=1)
        gap = np.abs(ideal[both] - ref.reshape(-1, 2)[both]).max()
        print(f"{model:9s} cellkit {ours:6.3f} s  OpenCV {theirs:6.3f} s  ratio {ours / theirs:5.1f}  "
              f"NaN {np.count_nonzero(~both)}  max |cellkit - OpenCV| {gap:.1e} px")


if __name__ == "__main__":
    main()
