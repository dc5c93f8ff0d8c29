"""The drift check on keypoints a real pose model could give: detection against false alarms (on demand).

    python benchmarks/drift_noisy.py [--unmoved 20] [--sessions 1] [--skip-synthetic] [--skip-real]
                                     [--noise 3] [--swap-share 0.1] [--window 30]

Keypoints (`cellkit.core.synth.detector_errors`): +``--noise`` px of Gaussian jitter per coordinate and
bursts of left/right swaps (5-15 frames, ``--swap-share`` of each camera's frames), seeded per run.

* Synthetic: the people cell as ``cellkit synth ppl6 --kind people --users 6 --frames-per-zone 25`` (600
  frames, six 1280 x 720 cameras), session seeds 1.. (``--sessions``). ``--unmoved`` runs with errors and no
  move; then each camera in turn moved by each of `MOVES`, with errors, two ways: during the clip (its
  detections as the moved camera sees the truth from frame 300 on) and since calibrating (the calibration
  the check is given holds the camera where it was; the detections are the moved camera's for the whole
  clip).
* Real: Pose2Sim's balancing trial (4 cameras, 1088 x 1920, OpenPose BODY_25B, 100 frames) with its
  Qualisys and its checkerboard calibration: unmoved as recorded, and ``--unmoved`` - 1 runs with the
  errors added; each camera in turn moved by each of `MOVES`, as recorded (no errors added), during the
  clip (detections moved from frame 50 as the moved camera would see the joints triangulated from every
  camera) and since calibrating (the calibration perturbed).

Per run the check is `detect_drift` as ``cellkit drift`` runs it (cleaned keypoints, both comparisons).
A detection: the moved camera is `moved`; a false alarm: any other camera `moved` (`suspect` is counted
apart: it names frames, it does not ask for a refinement). The swap repair is scored on the synthetic
runs (share of swapped pairs over 40 px apart restored; share of unswapped ones exchanged).
Moves are about a random axis: a 1 deg turn mostly about a camera's optical axis displaces the operator
by a few px only (Pose2Sim's int_cam03 1 deg / 20 mm during the clip: 3.3 px).

Measured (2 shared cores, 2026-12-26, python benchmarks/drift_noisy.py: 20 unmoved runs per configuration,
one synthetic session; detections / runs, each camera moved in turn):

                              synthetic, +3 px, swaps     Pose2Sim, checkerboard     Pose2Sim, Qualisys
    move                      during      since           during      since          during      since
    0.25 deg / 5 mm           0/6         0/6             0/4         0/4            0/4         0/4
    0.5 deg / 10 mm           4/6         5/6             1/4         0/4            2/4         0/4
    1 deg / 20 mm             5/6         5/6             4/4         0/4            2/4         0/4
    2 deg / 50 mm             6/6         6/6             4/4         2/4            4/4         1/4
    false MOVED, unmoved      0 of 120    (20 runs)       0 of 80     (20 runs)      0 of 80     (20 runs)
    false MOVED, moved runs   0 / 120     1 / 120         0 / 48      0 / 48         1 / 48      1 / 48
    suspect, unmoved          3 of 120                    0                          0
    smallest move in every run, no false alarm: synthetic 2 deg / 50 mm during the clip (0.5 deg / 10 mm in
    half); Pose2Sim checkerboard 1 deg / 20 mm during the clip; since calibrating none on Pose2Sim.

Swap repair (synthetic unmoved runs, pairs over 40 px apart): 81% of the swapped restored, 0.47% of the
unswapped exchanged. Misses: synthetic cam6 1 deg / 20 mm is `suspect` both ways (its windows count in
runs that do not hold up); against Pose2Sim's calibrations a camera moved since calibrating is hidden by
what the calibration and the detector disagree on anyway (5-34 px per camera; the threshold is three times
the other cameras' median of it), so only the within-clip check sees moves there. The false alarms of the
moved runs: a camera beside the moved one (a 4-camera rig, its move leaking into the neighbour's
triangulation, once against the Qualisys calibration), and within the clip beside a camera whose
calibration is 2 deg / 50 mm off (two of four cameras then have no usable frames).
Before this work (`detect_drift` without the cleaning, the verdict that must hold up or both comparisons)
the unmoved synthetic clips gave a false MOVED in 3 of 8 runs.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from cellkit.core.people.camera_pairing import pair_cameras
from cellkit.core.people.drift import MOVED, SUSPECT, detect_drift
from cellkit.core.people.keypoints import OPENPOSE18
from cellkit.core.people.lifting import triangulate_clip
from cellkit.core.people.operator import operator_keypoints
from cellkit.core.synth.detector_errors import detector_errors
from cellkit.core.synth.drift import bump_camera, bump_detections, bumped_camera
from cellkit.core.synth.people import synthesize_people
from cellkit.io.importers import read_pose2sim_toml
from cellkit.io.people.keypoints import read_keypoint_folder

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"
#: (rotation deg, translation mm) of the injected moves, random axis and direction per camera.
MOVES = ((0.25, 5.0), (0.5, 10.0), (1.0, 20.0), (2.0, 50.0))
KINDS = ("during the clip", "since calibrating")


class Score:
    """Runs of one configuration: per move size the detections, and every false alarm and suspect."""

    def __init__(self):
        self.detected, self.runs = {}, {}
        self.false, self.suspect, self.checked = 0, 0, 0
        self.notes = []

    def unmoved(self, label, report):
        flagged = [c.name for c in report.cameras if c.status == MOVED]
        suspects = [c.name for c in report.cameras if c.status == SUSPECT]
        self.false += len(flagged)
        self.suspect += len(suspects)
        self.checked += len(report.cameras)
        if flagged:
            self.notes.append(f"{label}: false MOVED {flagged}: " + "; ".join(
                f"{c.name} {c.rotation_deg:.2f} deg / {c.translation_mm:.1f} mm ({c.shift_px:.1f} px, found by "
                f"{'+'.join(c.found_by)})" for c in report.cameras if c.status == MOVED))

    def moved(self, label, report, c, size):
        cam = report.cameras[c]
        hit = cam.status == MOVED
        self.detected[size] = self.detected.get(size, 0) + hit
        self.runs[size] = self.runs.get(size, 0) + 1
        others = [o.name for i, o in enumerate(report.cameras) if i != c and o.status == MOVED]
        self.false += len(others)
        self.suspect += sum(o.status == SUSPECT for i, o in enumerate(report.cameras) if i != c)
        self.checked += len(report.cameras) - 1
        if others or (not hit and size >= (1.0, 20.0)):
            self.notes.append(f"{label}: {cam.name} {cam.status}" + (f", others MOVED {others}" if others else "")
                              + ("" if hit else f" ({_short(cam.reason)})"))

    def rate(self, size) -> str:
        return f"{self.detected.get(size, 0)}/{self.runs.get(size, 0)}" if size in self.runs else "-"

    def smallest(self) -> str:
        """The smallest move flagged in every run, and in half of them."""
        every = [s for s in MOVES if self.runs.get(s) and self.detected[s] == self.runs[s]]
        half = [s for s in MOVES if self.runs.get(s) and 2 * self.detected[s] >= self.runs[s]]
        say = lambda s: f"{s[0]:g} deg / {s[1]:g} mm" if s else "none"  # noqa: E731
        return f"all: {say(every[0] if every else None)}, half: {say(half[0] if half else None)}"


def _short(reason: str) -> str:
    """Each comparison's verdict and its first figures."""
    return " | ".join(part[:110] for part in reason.split(" | "))


def swap_score(truth_swapped, cleaning, keypoints, cameras, joints, pairs):
    """(restored, swapped, exchanged, unswapped) over pairs whose true projections lie over 40 px apart."""
    a, b = np.asarray(pairs).T
    proj = np.stack([cam.project(joints.reshape(-1, 3)).reshape(joints.shape[:2] + (2,)) for cam in cameras])
    apart = np.linalg.norm(proj[:, :, a] - proj[:, :, b], axis=-1) > 40
    seen = (keypoints[..., a, 2] > 0) | (keypoints[..., b, 2] > 0)
    truth = truth_swapped[..., None] & seen & apart
    other = ~truth_swapped[..., None] & seen & apart
    sw = cleaning.swapped
    return np.array([(sw & truth).sum(), truth.sum(), (sw & other).sum(), other.sum()])


def synthetic(args):
    scores = {kind: Score() for kind in ("unmoved",) + KINDS}
    swaps = np.zeros(4, int)
    t0 = time.perf_counter()
    sessions = [synthesize_people(seed=s, n_users=6, frames_per_zone=25) for s in range(1, 1 + args.sessions)]
    for r in range(args.unmoved):
        ds = sessions[r % len(sessions)]
        err = detector_errors(ds.keypoints, OPENPOSE18, seed=1000 + r, noise_px=args.noise, swap_share=args.swap_share)
        report = detect_drift(ds.cameras, err.keypoints, window=args.window, schema=OPENPOSE18)
        scores["unmoved"].unmoved(f"synthetic unmoved run {r}", report)
        swaps += swap_score(err.swapped, report.cleaning, err.keypoints, ds.cameras, ds.joints, report.cleaning.pairs)
    print(f"synthetic unmoved: {args.unmoved} runs ({time.perf_counter() - t0:.0f} s)", flush=True)
    for s, ds in enumerate(sessions):
        F = len(ds.frames)
        for k, size in enumerate(MOVES):
            for c, name in enumerate(ds.names):
                seed = 100 * s + 10 * k + c
                moved, _ = bump_camera(ds, name, *size, from_frame=F // 2, seed=seed)
                err = detector_errors(moved.keypoints, OPENPOSE18, seed=seed, noise_px=args.noise,
                                      swap_share=args.swap_share)
                report = detect_drift(ds.cameras, err.keypoints, window=args.window, schema=OPENPOSE18)
                scores[KINDS[0]].moved(f"synthetic session {s + 1}, {name} {size} during", report, c, size)
                # since calibrating: the detections are the moved camera's all along, the calibration the old one
                whole, bumped = bump_camera(ds, name, *size, from_frame=0, seed=seed)
                err = detector_errors(whole.keypoints, OPENPOSE18, seed=seed, noise_px=args.noise,
                                      swap_share=args.swap_share)
                report = detect_drift(ds.cameras, err.keypoints, window=args.window, schema=OPENPOSE18)
                scores[KINDS[1]].moved(f"synthetic session {s + 1}, {name} {size} since", report, c, size)
            print(f"synthetic session {s + 1}, {size[0]:g} deg / {size[1]:g} mm done "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    return scores, swaps


def pose2sim(calibration: str):
    """Pose2Sim's trial: cameras of ``calibration``, operator keypoints (C, F, J, 3), schema."""
    folder = read_keypoint_folder(SAMPLE / "pose2sim_trial" / "pose-associated")
    kp = operator_keypoints(folder.people, list(folder.cameras), list(folder.frames), folder.schema, openpose18=False)
    calib = read_pose2sim_toml(SAMPLE / "pose2sim_calibration" / calibration)
    cams = [calib.camera(n) for n in pair_cameras(list(folder.cameras), calib.names).calibration_names]
    return cams, kp, folder.schema


def real(args, calibration):
    cams, kp, schema = pose2sim(calibration)
    scores = {kind: Score() for kind in ("unmoved",) + KINDS}
    t0 = time.perf_counter()
    for r in range(args.unmoved):
        noisy = kp if r == 0 else detector_errors(kp, schema, seed=2000 + r, noise_px=args.noise,
                                                  swap_share=args.swap_share).keypoints
        report = detect_drift(cams, noisy, window=args.window, schema=schema)
        scores["unmoved"].unmoved(f"{calibration} unmoved {'as recorded' if r == 0 else f'run {r}'}", report)
    joints = triangulate_clip(cams, kp).joints
    F = kp.shape[1]
    for k, size in enumerate(MOVES):
        for c in range(len(cams)):
            bumped = bumped_camera(cams[c], *size, seed=10 * k + c)
            during = kp.copy()
            during[c, F // 2:] = bump_detections(cams[c], bumped, kp[c, F // 2:], joints[F // 2:])
            report = detect_drift(cams, during, window=args.window, schema=schema)
            scores[KINDS[0]].moved(f"{calibration} {cams[c].name} {size} during", report, c, size)
            # since calibrating: the calibration says the camera is where the move took it from
            given = list(cams)
            given[c] = replace(bumped, name=cams[c].name)
            report = detect_drift(given, kp, window=args.window, schema=schema)
            scores[KINDS[1]].moved(f"{calibration} {cams[c].name} {size} since", report, c, size)
    print(f"Pose2Sim with {calibration}: {args.unmoved} unmoved runs, {len(MOVES) * len(cams) * 2} moved "
          f"({time.perf_counter() - t0:.0f} s)", flush=True)
    return scores


def table(title, scores):
    print(f"\n{title}")
    print(f"  {'move':<18}" + "".join(f"{kind:>20}" for kind in KINDS))
    for size in MOVES:
        rates = "".join(f"{scores[kind].rate(size):>20}" for kind in KINDS)
        print(f"  {size[0]:g} deg / {size[1]:g} mm".ljust(20) + rates)
    u = scores["unmoved"]
    print(f"  unmoved runs: false MOVED {u.false} of {u.checked} camera verdicts, suspect {u.suspect}")
    for kind in KINDS:
        s = scores[kind]
        print(f"  moved {kind}: false MOVED (another camera) {s.false} of {s.checked}, suspect {s.suspect}; "
              f"smallest move flagged in {s.smallest()}")
    for kind in ("unmoved",) + KINDS:
        for note in scores[kind].notes:
            print(f"    {note}")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--unmoved", type=int, default=20, help="noisy unmoved runs per configuration (default 20)")
    p.add_argument("--sessions", type=int, default=1, help="synthetic sessions (seeds 1..) for the moved runs")
    p.add_argument("--noise", type=float, default=3.0, help="extra keypoint jitter, px (default 3)")
    p.add_argument("--swap-share", type=float, default=0.1, help="share of frames in swap bursts (default 0.1)")
    p.add_argument("--window", type=int, default=30)
    p.add_argument("--skip-synthetic", action="store_true")
    p.add_argument("--skip-real", action="store_true")
    args = p.parse_args()
    results = []
    if not args.skip_real:
        for calibration in ("Calib_scene.toml", "Calib_qualisys.toml"):
            results.append((f"Pose2Sim balancing trial, {calibration}, window {args.window}", real(args, calibration)))
    if not args.skip_synthetic:
        scores, swaps = synthetic(args)
        results.append((f"synthetic people cell (600 frames), +{args.noise:g} px and swap bursts, window {args.window}",
                        scores))
        print(f"\nswap repair over the synthetic unmoved runs (pairs over 40 px apart): {swaps[0]} of {swaps[1]} "
              f"swapped restored ({100 * swaps[0] / max(swaps[1], 1):.1f}%), {swaps[2]} of {swaps[3]} unswapped "
              f"exchanged ({100 * swaps[2] / max(swaps[3], 1):.2f}%)")
    for title, scores in results:
        table(title, scores)


if __name__ == "__main__":
    main()
