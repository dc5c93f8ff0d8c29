"""Pose and view selection: the seed's tables reproduced, and the latencies.

    python benchmarks/pose.py [--seed 0] [--trees 100] [--videos DIR] [--skip-louo]

1. View selection on the synthetic people cell (13 users, 4 zones, 1300 frames): leave-one-user-out and
   80/20 tables of precision / recall / accuracy / nDCG (seed Table 5.3: 0.923 / 1.000 / 0.950 / 0.864).
2. Operator selection with a far bystander: the seed's lowest-neck rule against the largest skeleton.
3. MoveNet vs BlazePose on the Pose2Sim frames: PCKh@0.2 against the OpenPose (BODY_25B) detections that
   ship with them (the seed's OpenPose-vs-MediaPipe comparison), and per-image latency.
4. Per synchronised frame: pose for six 1280x720 views + features + forest (budget 150 ms on 2 cores),
   and the forest alone (budget 2 ms) against scikit-learn's own predict_proba measured in the same run.
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from cellkit.core.people.estimators import BlazePose, MoveNet
from cellkit.core.people.keypoints import COCO17, to_coco17, to_openpose18
from cellkit.core.people.operator import select_operator
from cellkit.core.people.pck import head_length, pckh
from cellkit.core.synth.people import synthesize_people
from cellkit.core.people.view_selection import confidence_scores, evaluate_views, train_view_selector, view_features
from cellkit.io.people.keypoints import read_openpose_json

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"
MODELS = SAMPLE / "models"


def table(ev, title: str) -> None:
    print(f"\n{title}")
    print(f"{'fold':<10}{'precision':>10}{'recall':>8}{'accuracy':>10}{'nDCG':>8}")
    for r in ev.rows:
        print(f"{r['fold']:<10}{r['precision']:>10.3f}{r['recall']:>8.3f}{r['accuracy']:>10.3f}{r['ndcg']:>8.3f}")
    m = ev.mean
    print(f"{'mean':<10}{m['precision']:>10.3f}{m['recall']:>8.3f}{m['accuracy']:>10.3f}{m['ndcg']:>8.3f}"
          "   (seed: 0.923 1.000 0.950 0.864)")
    print("importance by kind: " + ", ".join(f"{k} {v:.3f}" for k, v in ev.importance_by_kind().items()))


def view_selection(seed: int, trees: int, skip_louo: bool) -> None:
    data = synthesize_people(seed=seed)
    X, Y = view_features(data.keypoints), data.labels()
    if not skip_louo:
        t = time.perf_counter()
        ev = evaluate_views(X, Y, data.users, data.names, "users", n_estimators=trees, seed=seed)
        table(ev, f"leave-one-user-out, {len(X)} frames, {trees} trees per camera ({time.perf_counter() - t:.0f} s)")
        top3 = evaluate_views(X, Y, data.users, data.names, "users", n_estimators=trees, seed=seed, top_k=3)
        m = top3.mean
        print(f"with top-3: precision {m['precision']:.3f} recall {m['recall']:.3f} accuracy {m['accuracy']:.3f}")
    table(evaluate_views(X, Y, data.users, data.names, "split", n_estimators=trees, seed=seed), "80/20 split")


def operator_rules(seed: int) -> None:
    data = synthesize_people(seed=seed, bystander=True)
    n = lowest = largest = 0
    for c in range(len(data.cameras)):
        for f in range(len(data.frames)):
            op, by = data.keypoints[c, f], data.bystander[c, f]
            if (op[:, 2] > 0).any() and (by[:, 2] > 0).any():
                n += 1
                lowest += select_operator(np.stack([op, by]), "lowest_neck") == 1
                largest += select_operator(np.stack([by, op]), "largest") == 1
    print(f"\noperator with a far bystander ({n} views show both): lowest-neck rule picks the bystander in "
          f"{lowest / n:.1%}; largest skeleton picks the operator in {largest / n:.1%}")


def pose2sim_frames(videos: Path | None, n_frames: int) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for cam in ("cam01", "cam02", "cam03", "cam04"):
        path = (videos or SAMPLE / "pose2sim_trial" / "videos") / f"{cam}.mp4"
        cap = cv2.VideoCapture(str(path))
        for f in range(n_frames):
            ok, bgr = cap.read()
            if not ok:
                break
            ref = read_openpose_json(SAMPLE / "pose2sim_trial" / "pose-associated" / f"{cam}_json" / f"{cam}.{f:04d}.json")
            if len(ref):
                out.append((cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), ref[0], cam, f))
    return out


def estimators(frames, movenet, blazepose) -> None:
    print(f"\nestimators on {len(frames)} Pose2Sim frames (1080 x 1920), against OpenPose BODY_25B (the shipped JSON)")
    refs = np.stack([to_coco17(r, "body25b") for _, r, _, _ in frames])
    heads = head_length(np.stack([r for _, r, _, _ in frames]), "body25b")
    for name, est in (("MoveNet MultiPose", movenet), ("BlazePose full", blazepose)):
        preds, times = [], []
        for rgb, _, _, _ in frames:
            t = time.perf_counter()
            det = est(rgb)
            times.append(time.perf_counter() - t)
            preds.append(to_coco17(det.keypoints[0], det.schema) if len(det.keypoints) else np.full((17, 3), np.nan))
        preds = np.stack(preds)
        err = np.linalg.norm(preds[..., :2] - refs[..., :2], axis=-1)
        print(f"  {name:<18} PCKh@0.2 {pckh(preds, refs, heads, 0.2):.3f}  PCKh@0.5 {pckh(preds, refs, heads, 0.5):.3f}  "
              f"median error {np.nanmedian(err):.1f} px  latency {1e3 * np.median(times):.0f} ms/image (median, 1 thread)")
        if est is movenet:
            ranking(frames, preds, refs)
    print("  (seed, against manual labels: OpenPose 83.2 % / 0.08 s, MediaPipe 85.4 % / 0.19 s, GPU)")


def ranking(frames, preds, refs) -> None:
    """Rank Pose2Sim's four cameras per frame from MoveNet's and from OpenPose's keypoints (no training)."""
    cams = sorted({c for _, _, c, _ in frames})
    nums = sorted({f for _, _, _, f in frames})
    grid = {name: np.zeros((len(cams), len(nums), 17, 3)) for name in ("movenet", "openpose")}
    for (_, _, c, f), p, r in zip(frames, preds, refs):
        grid["movenet"][cams.index(c), nums.index(f)] = p
        grid["openpose"][cams.index(c), nums.index(f)] = r
    a, b = confidence_scores(grid["movenet"]), confidence_scores(grid["openpose"])
    same_top = (np.argmax(a, 1) == np.argmax(b, 1)).mean()
    order = np.argsort(-a, 1)
    print(f"  Pose2Sim cameras ranked per frame by confidence x visible share: MoveNet's first choice "
          f"{', '.join(cams[i] for i in np.bincount(order[:, 0], minlength=len(cams)).argsort()[::-1][:2])} most often; "
          f"same top camera as from OpenPose's keypoints in {same_top:.0%} of {len(nums)} frames")


def latency(frames, seed: int, trees: int) -> None:
    rgb = frames[0][0]
    canvas = np.zeros((720, 1280, 3), np.uint8)            # a 1280 x 720 view with the person in it
    h = 720
    w = round(rgb.shape[1] * h / rgb.shape[0])
    canvas[:, 400:400 + w] = cv2.resize(rgb, (w, h))
    views = [canvas.copy() for _ in range(6)]
    data = synthesize_people(seed=seed, n_users=4)
    model = train_view_selector(view_features(data.keypoints), data.labels(), data.names, n_estimators=trees)
    def operator18(det):
        person = det.keypoints[select_operator(det.keypoints, "largest")] if len(det.keypoints) else np.zeros((17, 3))
        return to_openpose18(person, COCO17)

    print(f"\nsix 1280x720 views per synchronised frame (load average now {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores; budget 150 ms on 2 cores):")
    for threads, parallel in ((1, 1), (2, 1), (1, 2)):
        mn = MoveNet((MODELS / "movenet_multipose_lightning_fp16.onnx").read_bytes(), threads=threads)
        mn(views[0])
        with ThreadPoolExecutor(parallel) as pool:   # onnxruntime releases the GIL: views run side by side
            t = time.perf_counter()
            reps = 5
            for _ in range(reps):
                kp = list(pool.map(lambda v: operator18(mn(v)), views))
                model.predict_proba(view_features(np.stack(kp)[:, None]))
            per = (time.perf_counter() - t) / reps
        print(f"  MoveNet + operator + features + forest: {1e3 * per:.0f} ms "
              f"({threads} intra-op thread(s), {parallel} view(s) at a time)")
    X = view_features(data.keypoints)
    t = time.perf_counter()
    for i in range(500):
        model.predict_proba(X[i % len(X)])
    packed = (time.perf_counter() - t) / 500
    t = time.perf_counter()
    for i in range(20):
        [f.predict_proba(X[i:i + 1]) for f in model.forests]
    sk = (time.perf_counter() - t) / 20
    print(f"forest alone ({trees} trees x 6 cameras): {1e3 * packed:.3f} ms per frame packed, "
          f"{1e3 * sk:.1f} ms with scikit-learn's predict_proba (x{sk / packed:.0f}); budget 2 ms, seed < 10 ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--trees", type=int, default=100)
    parser.add_argument("--videos", type=Path, default=None, help="Pose2Sim videos folder (default: the 10-frame clips)")
    parser.add_argument("--frames", type=int, default=10, help="frames per camera for the estimator comparison")
    parser.add_argument("--skip-louo", action="store_true")
    args = parser.parse_args()
    view_selection(args.seed, args.trees, args.skip_louo)
    operator_rules(args.seed)
    movenet = MoveNet((MODELS / "movenet_multipose_lightning_fp16.onnx").read_bytes())
    blazepose = BlazePose((MODELS / "pose_detection_fp16.onnx").read_bytes(), (MODELS / "pose_landmark_full_fp16.onnx").read_bytes())
    frames = pose2sim_frames(args.videos, args.frames)
    estimators(frames, movenet, blazepose)
    latency(frames, args.seed, args.trees)


if __name__ == "__main__":
    main()
