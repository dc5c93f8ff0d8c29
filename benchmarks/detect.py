"""Corner detection: cellkit's session detection vs a plain OpenCV loop on the same held-out images.

Renders a synthetic 1280 x 720 session (`cellkit.io.synth.session`, a seed the tests do not use: small,
distant, tilted, blurred boards; many views without the board), then in this one process times

* cellkit: ``detect_session`` (cheap passes on every image, thorough passes where another camera saw the
  board, all cores, no cache), and
* plain OpenCV: for every image ``cv2.findChessboardCorners`` (default flags) then ``cv2.cornerSubPix`` with
  the usual 11 x 11 window, one image after another,

and compares both against the true corners of ``truth.json``. Targets: >= 10x faster, >= 95 % of truly
visible boards found, mean corner error <= 0.1 px.

    python benchmarks/detect.py [--sets 60] [--cameras 6] [--seed 101] [--jobs N]
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellkit.io.calib.detection import detect_session  # noqa: E402
from cellkit.io.calib.session import read_session  # noqa: E402
from cellkit.io.synth.session import read_synth_truth, write_synth_session  # noqa: E402

SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)


def _cpu_seconds() -> float:
    """CPU time of this process and of its finished children (the pool's workers), seconds."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def plain_opencv(paths: list[Path], pattern: tuple[int, int]) -> tuple[list, float]:
    """The loop people write: findChessboardCorners + cornerSubPix (11 x 11) per image."""
    out = []
    t0 = time.perf_counter()
    for path in paths:
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        ok, corners = cv2.findChessboardCorners(gray, pattern)
        if ok:
            corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), SUBPIX_CRITERIA).reshape(-1, 2)
        out.append(corners.astype(np.float64) if ok else None)
    return out, time.perf_counter() - t0


def _orderings(corners: np.ndarray, rows: int, cols: int) -> list[np.ndarray]:
    """The four orders a detector may report a rows x cols grid in (either end of either axis first)."""
    grid = corners.reshape(rows, cols, 2)
    return [g.reshape(-1, 2) for g in (grid, grid[::-1, ::-1], grid[:, ::-1], grid[::-1, :])]


def score(found: list, truth: list, visible: list, shape: tuple[int, int], *, order_free: bool) -> dict:
    """Recall on truly visible boards and corner errors (px) against the truth."""
    errors, hits, wrong_order, extra = [], 0, 0, 0
    for corners, true, vis in zip(found, truth, visible):
        if corners is None:
            continue
        if not vis or true is None:
            extra += 1
            continue
        exact = np.linalg.norm(corners - true, axis=1)
        best = min((np.linalg.norm(c - true, axis=1) for c in _orderings(corners, *shape)), key=np.mean)
        if order_free:  # plain OpenCV's order is not fixed: give it the best of the four
            err = best
        elif exact.mean() > 3.0 and best.mean() < 3.0:  # cellkit promises one order
            wrong_order += 1
            continue
        else:
            err = exact
        hits += 1
        errors.append(err)
    e = np.concatenate(errors) if errors else np.array([np.nan])
    return {"found": hits, "visible": int(sum(visible)), "wrong_order": wrong_order, "not_visible_found": extra,
            "mean": float(e.mean()), "rms": float(np.sqrt(np.mean(e ** 2))), "over_1px": float(np.mean(e > 1.0))}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sets", type=int, default=60)
    parser.add_argument("--cameras", type=int, default=6)
    parser.add_argument("--seed", type=int, default=101)
    parser.add_argument("--jobs", type=int, default=os.cpu_count())
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        root = write_synth_session(Path(tmp) / "cell", seed=args.seed, n_sets=args.sets, n_closeups=0,
                                   n_cameras=args.cameras)
        print(f"rendered {args.cameras} cameras x {args.sets} sets in {time.perf_counter() - t0:.1f} s")
        session = read_session(root)
        truth = read_synth_truth(root)
        board = truth.board
        views = {}
        for s in truth.data["sets"]:
            for cam, v in s["views"].items():
                if v.get("file"):
                    views[(root / v["file"]).resolve()] = v
        frames = [(cam, i, f) for cam in session.cameras for i, f in enumerate(session.frames[cam])]
        paths = [f.path for _, _, f in frames]
        true = [np.asarray(views[p.resolve()]["corners"]) if views[p.resolve()]["corners"] is not None else None
                for p in paths]
        visible = [bool(views[p.resolve()]["visible"]) for p in paths]
        spacing = [np.linalg.norm(np.diff(c.reshape(board.rows, board.cols, 2), axis=1), axis=-1).min()
                   for c, v in zip(true, visible) if v]
        print(f"{len(paths)} images, {sum(visible)} with the board truly visible "
              f"(corner spacing {np.min(spacing):.1f}..{np.max(spacing):.1f} px, median {np.median(spacing):.1f})")

        t0, c0 = time.perf_counter(), _cpu_seconds()
        with ProcessPoolExecutor(args.jobs, mp_context=get_context("spawn")) as pool:
            dets = detect_session(session, board, executor=pool, cache=False)
        t_cellkit, cpu_cellkit = time.perf_counter() - t0, _cpu_seconds() - c0  # pool start-up included
        ours = [dets.detections[cam][i] for cam, i, _ in frames]
        ours_corners = [d.corners if d is not None and d.found else None for d in ours]
        passes = Counter(d.pass_name for d in ours if d is not None and d.found)

        c0 = _cpu_seconds()
        plain, t_plain = plain_opencv(paths, board.pattern_size)
        cpu_plain = _cpu_seconds() - c0

    n = len(paths)
    shape = (board.rows, board.cols)
    a = score(ours_corners, true, visible, shape, order_free=False)
    b = score(plain, true, visible, shape, order_free=True)
    print(f"\n{'':24s}{'ms/image':>10s}{'found':>12s}{'recall':>8s}{'mean px':>9s}{'rms px':>8s}{'>1px':>7s}"
          f"{'wrong order':>12s}{'extra':>7s}")
    for name, t, r in ((f"cellkit ({args.jobs} procs)", t_cellkit, a), ("plain OpenCV (1 proc)", t_plain, b)):
        print(f"{name:24s}{1000 * t / n:10.1f}{r['found']:>7d}/{r['visible']:<4d}{r['found'] / r['visible']:8.1%}"
              f"{r['mean']:9.3f}{r['rms']:8.3f}{r['over_1px']:7.1%}{r['wrong_order']:12d}{r['not_visible_found']:7d}")
    print(f"\nspeed ratio (wall clock, {args.jobs} processes vs 1): {t_plain / t_cellkit:.1f}x (target >= 10x)")
    print(f"CPU time per image: cellkit {1000 * cpu_cellkit / n:.1f} ms, plain {1000 * cpu_plain / n:.1f} ms "
          f"({cpu_plain / cpu_cellkit:.1f}x less work; x {args.jobs} cores = {args.jobs * cpu_plain / cpu_cellkit:.1f}x "
          "on an idle machine)")
    print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; cellkit passes: {dict(passes)}")
    print("'extra': boards found in views the truth calls not visible (too small, cut by the image edge, "
          "or too oblique); they are not scored.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
