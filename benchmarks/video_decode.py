"""Video frames for detection: one seek per frame (the old `read_video_frame` path) against decoding in
order (`read_video_frames`, what detection uses now), in this one process on the same frames.

By default on the sample videos of ``sample_data/pose2sim_trial/videos``; ``--synthetic`` writes a
1280 x 720 mp4 of a moving rendered board with ``cv2.VideoWriter`` in a temporary folder first.
Both paths must give identical pixels; prints ms per frame and the ratio.

    python benchmarks/video_decode.py [--frames 120] [--synthetic]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cellkit.io.images import read_video_frame, read_video_frames  # noqa: E402


def synthetic_video(folder: Path, n_frames: int) -> Path:
    from cellkit.core.calib.board import Board
    from cellkit.core.calib.calibration import CameraModel
    from cellkit.core.geometry import rotvec_to_matrix
    from cellkit.core.synth.render import render_view

    board = Board(7, 4, 25.0)
    camera = CameraModel("cam", (1280, 720), np.array([[900.0, 0, 639.5], [0, 900.0, 359.5], [0, 0, 1]]), np.zeros(5))
    path = folder / "board.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, camera.image_size)
    rng = np.random.default_rng(0)
    for k in range(n_frames):
        R = rotvec_to_matrix(np.array([0.3 * np.sin(k / 20), 0.2 * np.cos(k / 25), 0.0]))
        t = np.array([40 * np.sin(k / 15), 0.0, 700.0]) - R @ board.object_points().mean(axis=0)
        writer.write(cv2.cvtColor(render_view(camera, board, R, t, rng=rng), cv2.COLOR_GRAY2BGR))
    writer.release()
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120, help="frames per video (default 120)")
    parser.add_argument("--synthetic", action="store_true", help="a rendered 1280 x 720 mp4 instead of the samples")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        videos = ([synthetic_video(Path(tmp), args.frames)] if args.synthetic
                  else sorted((ROOT / "sample_data" / "pose2sim_trial" / "videos").glob("*.mp4")))
        print(f"{'video':<12} {'size':>10} {'frames':>6} {'seek ms/frame':>14} {'in order ms/frame':>18} {'ratio':>6}")
        total_seek = total_seq = n_total = 0.0
        for path in videos:
            capture = cv2.VideoCapture(str(path))
            count = min(int(capture.get(cv2.CAP_PROP_FRAME_COUNT)), args.frames)
            size = f"{int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))}x{int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))}"
            capture.release()
            start = time.perf_counter()
            seek = [read_video_frame(path, i, color=False) for i in range(count)]
            t_seek = time.perf_counter() - start
            start = time.perf_counter()
            seq = dict(read_video_frames(path, range(count), color=False))
            t_seq = time.perf_counter() - start
            same = all(np.array_equal(seek[i], seq[i]) for i in range(count))
            print(f"{path.name:<12} {size:>10} {count:>6} {1000 * t_seek / count:>14.1f} {1000 * t_seq / count:>18.2f} "
                  f"{t_seek / t_seq:>5.1f}x" + ("" if same else "  PIXELS DIFFER"))
            total_seek, total_seq, n_total = total_seek + t_seek, total_seq + t_seq, n_total + count
        print(f"{'all':<12} {'':>10} {int(n_total):>6} {1000 * total_seek / n_total:>14.1f} "
              f"{1000 * total_seq / n_total:>18.2f} {total_seek / total_seq:>5.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
