"""Is a wrong lens model ever a silent misfit? A randomised sweep over wide-angle rigs.

For each seed, a wide-angle rig (`cellkit.core.synth.wide_angle.wide_angle_cell`: an arc of cameras, ~90 deg
rational or ~150 deg fisheye lenses, random board poses) is observed with Gaussian corner noise, with or
without close-ups (without them no corner reaches the image edges: the case the edge-residual rule
missed). Each rig is calibrated with the default radtan model and with its true model. Counted per camera:

* wrong: radtan cameras whose pose is off the truth by more than 0.2 deg or 5 mm beyond what the true model
  reaches on the same corners (the issue 18 target; what both miss is the data's, and their 1 sigma says so);
* caught: those of them with a ``lens_misfit`` or ``sanity`` warning;
* false alarms: cameras with the true model that got one of those warnings anyway.

Prints one line per rig and the totals; the target is every wrong camera caught.

    python benchmarks/misfit_sweep.py [--seeds 6] [--cameras 3] [--sets 16] [--noise 0.3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellkit.core.calib.evaluation.accuracy import compare_to_truth  # noqa: E402
from cellkit.core.calib.observations import Observations  # noqa: E402
from cellkit.core.calib.pipeline import calibrate_rig  # noqa: E402
from cellkit.core.errors import CalibrationError  # noqa: E402
from cellkit.core.synth.cell import true_observations  # noqa: E402
from cellkit.core.synth.wide_angle import wide_angle_cell  # noqa: E402

FLAGS = ("lens_misfit", "sanity")


def noisy(obs: Observations, sigma: float, rng, closeups: bool) -> Observations:
    extra = {k: v + rng.normal(0, sigma, v.shape) for k, v in obs.closeups.items()} if closeups else {}
    return Observations(obs.cameras, obs.image_sizes, obs.corners + rng.normal(0, sigma, obs.corners.shape),
                        obs.set_times_ms, extra)


def flagged(cal) -> set:
    named = {w["camera"] for w in cal.metrics["warnings"] if w["kind"] in FLAGS}
    return set(cal.names) if None in named else named


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--cameras", type=int, default=3)
    parser.add_argument("--sets", type=int, default=16)
    parser.add_argument("--noise", type=float, default=0.3)
    args = parser.parse_args()
    wrong = caught = alarms = checked = rigs_wrong = rigs_warned = 0
    print(f"{'lens':8s} {'seed':>4s} {'close-ups':>9s} {'radtan deg / mm':>16s} {'true model':>16s} {'wrong':>5s} {'caught':>6s} "
          f"{'true-model alarms':>17s} {'s':>5s}")
    for lens in ("fisheye", "rational"):
        for seed in range(args.seeds):
            closeups = seed % 2 == 0
            t0 = time.perf_counter()
            cell = wide_angle_cell(lens, seed=100 + seed, n_sets=args.sets, n_cameras=args.cameras)
            obs = noisy(true_observations(cell), args.noise, np.random.default_rng(seed), closeups)
            try:
                radtan = calibrate_rig(obs, cell.board).calibration
            except CalibrationError as exc:  # refused outright: as loud as a warning
                print(f"{lens:8s} {seed:4d} {closeups!s:>9s} refused: {str(exc)[:80]}")
                wrong, caught, rigs_wrong, rigs_warned = wrong + args.cameras, caught + args.cameras, rigs_wrong + 1, rigs_warned + 1
                continue
            right = calibrate_rig(obs, cell.board, lens=lens).calibration
            errors = compare_to_truth(radtan, list(cell.cameras))
            base = {e.name: e for e in compare_to_truth(right, list(cell.cameras))}
            bad = {e.name for e in errors if e.name != radtan.reference
                   and (e.rotation_deg - base[e.name].rotation_deg > 0.2 or e.translation_mm - base[e.name].translation_mm > 5.0)}
            hit = bad & flagged(radtan)
            rigs_wrong, rigs_warned = rigs_wrong + bool(bad), rigs_warned + bool(bad and flagged(radtan))
            false = flagged(right)
            wrong, caught, alarms, checked = wrong + len(bad), caught + len(hit), alarms + len(false), checked + len(right.names)
            worst = (max(e.rotation_deg for e in errors), max(e.translation_mm for e in errors))
            true_worst = (max(e.rotation_deg for e in base.values()), max(e.translation_mm for e in base.values()))
            print(f"{lens:8s} {seed:4d} {closeups!s:>9s} {worst[0]:7.3f} / {worst[1]:6.2f} {true_worst[0]:7.3f} / "
                  f"{true_worst[1]:6.2f} {len(bad):5d} {len(hit):6d} {len(false):17d} {time.perf_counter() - t0:5.0f}")
    print(f"wrong cameras caught: {caught} / {wrong} (rigs with a wrong camera and a warning: {rigs_warned} / "
          f"{rigs_wrong}); false alarms with the true model: {alarms} / {checked} cameras")


if __name__ == "__main__":
    main()
