"""Pose and view selection: the seed's tables reproduced, and the latencies.

    python benchmarks/pose.py [--seed 0] [--trees 100] [--videos DIR] [--skip-louo]

1. View selection on the synthetic people cell (13 users, 4 zones, 1300 frames): leave-one-user-out and
   80/20 tables of precision / recall / accuracy / nDCG (seed Table 5.3: 0.923 / 1.000 / 0.950 / 0.864).
2. Operator selection with a far bystander: the seed's lowest-neck rule against the largest skeleton.
3. MoveNet vs BlazePose on the Pose2Sim frames: PCKh@0.2 against the OpenPose (BODY_25B) detections that
   ship with them (the seed's OpenPose-vs-MediaPipe comparison), and per-image latency.
4. Per synchronised frame: pose for six 1280x720 views + operator + features + forest (budget 33 ms, 30 fps,
   on 2 cores), the paths interleaved in one run, several rounds, medians, wall and CPU time, the ratio to the
   per-view loop: today's paths (fp16 MoveNet on the whole view, one view at a time / two side by side)
   against the int8 backbone, the tracking crop (the previous frame's operator, 192 px) and both; then from
   six mp4 files with decoding inline or in a background thread. Section 3b scores each path's operator
   against OpenPose (PCKh) on the same frames, native and as 1280x720 views. Then the forest alone (budget
   2 ms) against scikit-learn's own predict_proba.

    python benchmarks/pose.py --only-latency [--rounds 7] [--videos DIR --frames 30]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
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
from cellkit.io.people.view_stream import ViewPoses, read_views

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"
MODELS = SAMPLE / "models"
TRACK = 192              # px, longer side of the tracking crop fed to MoveNet on the fast path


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


def canvas(rgb: np.ndarray) -> np.ndarray:
    """A 1280 x 720 view with the (portrait) Pose2Sim frame scaled to 720 px tall, 400 px from the left."""
    out = np.zeros((720, 1280, 3), np.uint8)
    w = round(rgb.shape[1] * 720 / rgb.shape[0])
    out[:, 400:400 + w] = cv2.resize(rgb, (w, 720), interpolation=cv2.INTER_AREA)
    return out


def paths(models) -> dict:
    """The pose paths compared in sections 3b and 4: (estimator, views at a time, tracking crop px or None)."""
    fp16, int8, fp16_2 = models
    return {"per-view loop (fp16, whole view, 1 at a time)": (fp16, 1, None),
            "fp16, whole view, 2 intra-op threads, 1 at a time": (fp16_2, 1, None),
            "batched today (fp16, whole view, 2 at a time)": (fp16, 2, None),
            "int8, whole view, 2 at a time": (int8, 2, None),
            f"fp16, tracking crop {TRACK}, 2 at a time": (fp16, 2, TRACK),
            f"fast: int8, tracking crop {TRACK}, 2 at a time": (int8, 2, TRACK)}


def path_accuracy(frames, models) -> None:
    """PCKh of each section-4 path's operator against OpenPose, per camera in frame order (tracking carries over)."""
    refs = np.stack([to_coco17(r, "body25b") for _, r, _, _ in frames])
    heads = head_length(np.stack([r for _, r, _, _ in frames]), "body25b")
    print(f"\nthe paths of section 4 on the same {len(frames)} frames, operator against OpenPose BODY_25B "
          "(native 1080 x 1920 frames | as 1280 x 720 views)")
    for name, (est, _, track) in paths(models).items():
        if "per-view" in name or "intra-op" in name:      # the same keypoints as the batched path
            continue
        cells = []
        for make_view, k, off in ((lambda x: x, 1.0, 0), (canvas, 720 / frames[0][0].shape[0], 400)):
            preds = []
            with ViewPoses(est, 1, workers=1, track=track) as poses:
                for i, (rgb, _, cam, _) in enumerate(frames):
                    if i == 0 or frames[i - 1][2] != cam:
                        poses.reset()
                    kp = poses([make_view(rgb)])[0].copy()
                    kp[kp[:, 2] <= 0, :2] = np.nan
                    preds.append((kp - [off, 0, 0]) / [k, k, 1])
            preds = np.stack(preds)
            err = np.nanmedian(np.linalg.norm(preds[..., :2] - refs[..., :2], axis=-1))
            cells.append(f"PCKh@0.2 {pckh(preds, refs, heads, 0.2):.3f} @0.5 {pckh(preds, refs, heads, 0.5):.3f} "
                         f"median {err:.1f} px")
        print(f"  {name.replace(', 2 at a time', ''):<34} {cells[0]}  |  {cells[1]}")


def clip_views(frames) -> list[list[np.ndarray]]:
    """Six 1280 x 720 views per synchronised frame: the four Pose2Sim cameras, then cam01 and cam02 mirrored."""
    by_cam: dict = {}
    for rgb, _, cam, f in frames:
        by_cam.setdefault(cam, {})[f] = canvas(rgb)
    cams = sorted(by_cam)
    nums = sorted(set.intersection(*(set(v) for v in by_cam.values())))
    return [[by_cam[c][f] for c in cams] + [by_cam[c][f][:, ::-1].copy() for c in cams[:2]] for f in nums]


def per_frame_ms(poses, clip, model) -> tuple[float, float]:
    """(wall ms, CPU ms of all threads) per synchronised frame: pose in every view, operator, features, forest."""
    poses.reset()
    t, cpu = time.perf_counter(), time.process_time()
    for views in clip:
        kp = to_openpose18(poses(views), COCO17)
        model.predict_proba(view_features(kp[:, None]))
    return 1e3 * (time.perf_counter() - t) / len(clip), 1e3 * (time.process_time() - cpu) / len(clip)


def write_videos(clip, folder: Path) -> list[Path]:
    out = []
    for v in range(len(clip[0])):
        out.append(folder / f"view{v}.mp4")
        writer = cv2.VideoWriter(str(out[-1]), cv2.VideoWriter_fourcc(*"mp4v"), 30, (1280, 720))
        for views in clip:
            writer.write(cv2.cvtColor(views[v], cv2.COLOR_RGB2BGR))
        writer.release()
    return out


def inline_views(videos, n_frames: int):
    """The views' frames decoded in the loop itself, one video after the other."""
    caps = [cv2.VideoCapture(str(v)) for v in videos]
    for _ in range(n_frames):
        yield [cv2.cvtColor(c.read()[1], cv2.COLOR_BGR2RGB) for c in caps]
    for c in caps:
        c.release()


def streamed_ms(poses, videos, model, n_frames: int, overlap: bool) -> tuple[float, float]:
    """(wall ms, CPU ms) per frame from the videos: decoding included, in a background thread (overlap) or inline."""
    poses.reset()
    t, cpu, n = time.perf_counter(), time.process_time(), 0
    for views in (read_views(videos, ahead=2) if overlap else inline_views(videos, n_frames)):
        kp = to_openpose18(poses(views), COCO17)
        model.predict_proba(view_features(kp[:, None]))
        n += 1
    return 1e3 * (time.perf_counter() - t) / max(n, 1), 1e3 * (time.process_time() - cpu) / max(n, 1)


def latency(frames, models, seed: int, trees: int, rounds: int) -> None:
    clip = clip_views(frames)
    data = synthesize_people(seed=seed, n_users=4)
    model = train_view_selector(view_features(data.keypoints), data.labels(), data.names, n_estimators=trees)
    print(f"\nsix 1280x720 views per synchronised frame, {len(clip)} frames of the Pose2Sim clips, {rounds} rounds "
          f"interleaved (load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; budget 33 ms, 30 fps):")
    variants = {name: ViewPoses(est, 6, workers=w, track=tr) for name, (est, w, tr) in paths(models).items()}
    for poses in variants.values():
        per_frame_ms(poses, clip[:1], model)                          # warm up
    times = {name: [] for name in variants}
    for r in range(rounds):
        names = list(variants)
        for name in names[r % len(names):] + names[:r % len(names)]:   # rotate the order: no path always first
            times[name].append(per_frame_ms(variants[name], clip, model))
    walls = {name: [w for w, _ in ts] for name, ts in times.items()}
    base = np.median(walls[next(iter(walls))])
    base_cpu = np.median([c for _, c in times[next(iter(times))]])
    print("  CPU ms: all threads' CPU time, what the other processes on the machine do not inflate much; "
          "/ 2 = the wall time on 2 idle cores when the views keep both busy")
    print(f"  {'pose + operator + features + forest, decoded frames':<52}{'median ms':>10}{'min':>7}{'max':>7}{'x loop':>8}"
          f"{'CPU ms':>8}{'x loop':>8}")
    for name, ts in times.items():
        w, cpu = walls[name], np.median([c for _, c in ts])
        print(f"  {name:<52}{np.median(w):>10.1f}{min(w):>7.1f}{max(w):>7.1f}{base / np.median(w):>8.2f}"
              f"{cpu:>8.1f}{base_cpu / cpu:>8.2f}")
    loop, fast = variants[next(iter(variants))], variants[list(variants)[-1]]
    with tempfile.TemporaryDirectory() as tmp:
        videos = write_videos(clip, Path(tmp))
        streamed = {"per-view loop, decode inline": (loop, False), "fast path, decode inline": (fast, False),
                    "fast path, decode in a thread, 2 frames ahead": (fast, True)}
        got = {name: [] for name in streamed}
        for _ in range(rounds):
            for name, (poses, overlap) in streamed.items():
                got[name].append(streamed_ms(poses, videos, model, len(clip), overlap))
    base = np.median([w for w, _ in got["per-view loop, decode inline"]])
    base_cpu = np.median([c for _, c in got["per-view loop, decode inline"]])
    print(f"  {'the same from six 1280x720 mp4 files, decoding included':<52}")
    for name, ts in got.items():
        w, cpu = [x for x, _ in ts], np.median([c for _, c in ts])
        print(f"  {name:<52}{np.median(w):>10.1f}{min(w):>7.1f}{max(w):>7.1f}{base / np.median(w):>8.2f}"
              f"{cpu:>8.1f}{base_cpu / cpu:>8.2f}")
    for poses in variants.values():
        poses.close()
    forest_alone(model, data)


def forest_alone(model, data) -> None:
    X = view_features(data.keypoints)
    trees = len(model.forests[0].estimators_)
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
    parser.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds of section 4")
    parser.add_argument("--only-latency", action="store_true", help="sections 3b and 4 only")
    args = parser.parse_args()
    movenet = MoveNet((MODELS / "movenet_multipose_lightning_fp16.onnx").read_bytes())
    frames = pose2sim_frames(args.videos, args.frames)
    if not args.only_latency:
        view_selection(args.seed, args.trees, args.skip_louo)
        operator_rules(args.seed)
        blazepose = BlazePose((MODELS / "pose_detection_fp16.onnx").read_bytes(),
                              (MODELS / "pose_landmark_full_fp16.onnx").read_bytes())
        estimators(frames, movenet, blazepose)
    models = (movenet, MoveNet((MODELS / "movenet_multipose_lightning_int8.onnx").read_bytes()),
              MoveNet((MODELS / "movenet_multipose_lightning_fp16.onnx").read_bytes(), threads=2))
    path_accuracy(frames, models)
    latency(frames, models, args.seed, args.trees, args.rounds)


if __name__ == "__main__":
    main()
