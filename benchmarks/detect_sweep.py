"""Detection over real photographs: random boards rendered into frames of a real lab, cellkit against plain OpenCV.

Each view puts one checkerboard into a frame of Pose2Sim's real trial videos (`sample_data/pose2sim_trial`:
a lab with a person, furniture and cables; a random 1280 x 720 crop of the frame scaled to 1280 px wide).
Drawn at random per view (seeded): the lens (`cellkit.core.synth.rig.default_rig`: radtan ~90 deg,
rational ~125 deg, fisheye ~150 deg across the diagonal), the board (9 x 6, 7 x 4, odd x odd 7 x 5, even x
even 8 x 6, a small 5 x 4, a fine 11 x 8), its corner spacing at the centre (4-40 px, log-uniform), tilt
(0-60 deg), roll, position (some boards cut by the image edge), optical blur (0.5-1.5 px) and noise (1-4
grey levels). The truth is each corner's projection through the same lens.

Both detectors see the same images, one after another, one core:

* cellkit: ``detect_corners(gray, board, thorough=True)``, as a one-camera session runs it;
* plain OpenCV: ``cv2.findChessboardCorners`` (ADAPTIVE_THRESH | NORMALIZE_IMAGE) and ``cv2.cornerSubPix``
  with a 5 x 5 half-window.

A board counts as visible when every corner lies a spacing inside the image and corners are >= 3 px
apart. Printed per board, lens and spacing: recall on visible boards, boards found where none is visible
(not scored), the median and 95th percentile of each view's mean corner error and the 95th percentile of
its worst corner (px, against the truth, in either order of a half-turn board), and the time ratio.

    python benchmarks/detect_sweep.py [--views 240] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellkit.core.calib.board import Board  # noqa: E402
from cellkit.core.calib.detection.detect import detect_corners  # noqa: E402
from cellkit.core.synth.render import render_view  # noqa: E402
from cellkit.core.synth.rig import default_rig  # noqa: E402

VIDEOS = Path(__file__).resolve().parents[1] / "sample_data" / "pose2sim_trial" / "videos"
SIZE = (1280, 720)
BOARDS = {"9x6": (9, 6), "7x4": (7, 4), "7x5 odd": (7, 5), "8x6 even": (8, 6), "5x4 small": (5, 4), "11x8": (11, 8)}
LENSES = ("radtan", "rational", "fisheye")
PLAIN_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)


@dataclass
class View:
    board: str
    lens: str
    spacing: float
    visible: bool
    image: np.ndarray
    truth: np.ndarray  # (n, 2) px


def backgrounds(n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """``n`` grey 1280 x 720 crops of real frames spread over the four trial videos."""
    out = []
    for k in range(n):
        cap = cv2.VideoCapture(str(sorted(VIDEOS.glob("*.mp4"))[k % 4]))
        frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        cap.set(cv2.CAP_PROP_POS_FRAMES, int(rng.integers(0, max(frames, 1))))
        ok, frame = cap.read()
        cap.release()
        if not ok:
            raise RuntimeError(f"{VIDEOS}: could not read a frame")
        gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        gray = cv2.resize(gray, (SIZE[0], int(round(gray.shape[0] * SIZE[0] / gray.shape[1]))), interpolation=cv2.INTER_AREA)
        y0 = int(rng.integers(0, gray.shape[0] - SIZE[1] + 1))
        out.append(np.ascontiguousarray(gray[y0:y0 + SIZE[1]]))
    return out


def _rotation(rng: np.random.Generator, tilt_deg: float) -> np.ndarray:
    """Board-to-camera rotation: facing the camera, tilted by ``tilt_deg`` about a random in-plane axis, rolled."""
    roll, axis_angle = rng.uniform(0, 2 * np.pi, 2)
    axis = np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0]) * np.radians(tilt_deg)
    R_tilt, _ = cv2.Rodrigues(axis)
    R_roll, _ = cv2.Rodrigues(np.array([0.0, 0.0, roll]))
    return R_tilt @ R_roll


def make_view(rng: np.random.Generator, background: np.ndarray, cameras: dict) -> View:
    name = list(BOARDS)[int(rng.integers(len(BOARDS)))]
    lens = LENSES[int(rng.integers(len(LENSES)))]
    cols, rows = BOARDS[name]
    board = Board(cols, rows, 30.0)
    camera = cameras[lens]
    spacing = float(np.exp(rng.uniform(np.log(4.0), np.log(40.0))))
    R = _rotation(rng, rng.uniform(0, 60))
    depth = camera.K[0, 0] * board.square_mm / spacing
    mid = np.array([(cols - 1) / 2, (rows - 1) / 2, 0.0]) * board.square_mm
    # the board's centre anywhere within 0.8 of the image: some boards are cut by its edge
    px = np.array([rng.uniform(0.1, 0.9) * SIZE[0], rng.uniform(0.1, 0.9) * SIZE[1]])
    ray = np.linalg.solve(camera.K, [px[0], px[1], 1.0])
    t = ray / ray[2] * depth - R @ mid
    cam = replace(camera, R=np.eye(3), t=np.zeros(3))
    truth = cam.project((R @ board.object_points().T).T + t)
    image = render_view(camera, board, R, t, rng=rng, blur_sigma_px=rng.uniform(0.5, 1.5),
                        noise_sigma=rng.uniform(1.0, 4.0), background=background)
    grid = truth.reshape(rows, cols, 2)
    gaps = np.concatenate([np.linalg.norm(np.diff(grid, axis=0), axis=-1).ravel(),
                           np.linalg.norm(np.diff(grid, axis=1), axis=-1).ravel()])
    margin = float(np.median(gaps))
    inside = ((truth >= margin) & (truth <= np.array(SIZE) - 1 - margin)).all()
    visible = bool(np.isfinite(truth).all() and inside and gaps.min() >= 3.0)
    return View(name, lens, spacing, visible, image, truth)


def plain_opencv(gray: np.ndarray, board: Board) -> np.ndarray | None:
    ok, corners = cv2.findChessboardCorners(gray, board.pattern_size, flags=PLAIN_FLAGS)
    if not ok:
        return None
    return cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), SUBPIX).reshape(-1, 2).astype(np.float64)


def corner_errors(found: np.ndarray, truth: np.ndarray, board: Board) -> np.ndarray:
    """Per-corner error (n,) px in the better of the truth's order and its half turn (either detector's
    order of a symmetric board is a convention, settled later by geometry)."""
    turned = truth.reshape(board.rows, board.cols, 2)[::-1, ::-1].reshape(-1, 2)
    errors = [np.linalg.norm(found - t, axis=1) for t in (truth, turned)]
    return min(errors, key=lambda e: float(np.mean(e)))


def _row(label: str, rows: list[dict]) -> str:
    vis = [r for r in rows if r["visible"]]
    line = f"{label:14s} {len(vis):5d}"
    for who in ("ck", "cv"):
        found = [r for r in vis if r[who] is not None]
        recall = 100.0 * len(found) / max(len(vis), 1)
        extra = sum(r[who] is not None for r in rows if not r["visible"])
        means = np.array([r[who].mean() for r in found]) if found else np.array([np.nan])
        worst = np.array([r[who].max() for r in found]) if found else np.array([np.nan])
        line += (f" | {recall:5.1f}% {extra:3d} {np.median(means):5.3f} {np.percentile(means, 95):6.3f}"
                 f" {np.percentile(worst, 95):6.2f}")
    return line


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--views", type=int, default=240)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    rng = np.random.default_rng(args.seed)
    cameras = {lens: default_rig(2, seed=args.seed, lens=lens)[0] for lens in LENSES}
    scenes = backgrounds(24, rng)
    rows, t_ck, t_cv = [], 0.0, 0.0
    for k in range(args.views):
        view = make_view(rng, scenes[k % len(scenes)], cameras)
        board = Board(*BOARDS[view.board], 30.0)
        t0 = time.perf_counter()
        det = detect_corners(view.image, board, thorough=True)
        t_ck += time.perf_counter() - t0
        t0 = time.perf_counter()
        plain = plain_opencv(view.image, board)
        t_cv += time.perf_counter() - t0
        rows.append({"board": view.board, "lens": view.lens, "spacing": view.spacing, "visible": view.visible,
                     "ck": corner_errors(det.corners, view.truth, board) if det.found else None,
                     "cv": corner_errors(plain, view.truth, board) if plain is not None else None})
    head = "recall extra median p95 mean p95 worst"
    print(f"{args.views} views over real lab frames, seed {args.seed}; per detector: {head} (px)")
    print(f"{'':14s} {'seen':>5s} | {'cellkit':^37s} | {'plain OpenCV':^37s}")
    for name in BOARDS:
        print(_row(name, [r for r in rows if r["board"] == name]))
    for lens in LENSES:
        print(_row(lens, [r for r in rows if r["lens"] == lens]))
    for lo, hi in ((4, 6), (6, 12), (12, 41)):
        print(_row(f"{lo}-{hi} px", [r for r in rows if lo <= r["spacing"] < hi]))
    print(_row("all", rows))
    lost = [r for r in rows if r["visible"] and r["cv"] is not None and r["ck"] is None]
    both = [r for r in rows if r["visible"] and r["cv"] is not None and r["ck"] is not None]
    print(f"visible boards plain OpenCV found and cellkit missed: {len(lost)}"
          + "".join(f"\n    {r['board']} {r['lens']} {r['spacing']:.1f} px (plain's mean corner error "
                    f"{r['cv'].mean():.2f} px)" for r in lost))
    for who, label in (("ck", "cellkit"), ("cv", "plain OpenCV")):
        means = np.array([r[who].mean() for r in both])
        print(f"on the {len(both)} boards both found, {label}: median {np.median(means):.3f}, "
              f"95th percentile {np.percentile(means, 95):.3f} px mean corner error")
    print(f"time: cellkit {1e3 * t_ck / args.views:.1f} ms/view, plain {1e3 * t_cv / args.views:.1f} ms/view "
          f"({t_cv / t_ck:.2f}x)")


if __name__ == "__main__":
    main()
