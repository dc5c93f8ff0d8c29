"""Does geometry settle a half-turn-symmetric board on any rig? A randomised sweep.

For each seed, a synthetic six-camera cell (`cellkit.core.synth.cell.synthesize_cell`: random camera layout
and board trajectory) with an 8 x 6 board (it looks the same after a half turn) is observed with Gaussian
corner noise; every view is then turned at random (what the per-image order gives cameras that see the
board from different sides). The rig calibrated from the turned views is compared with the one from the
true order: the largest camera rotation (deg) and position (mm) difference, the views left out, and the
sets settled in one order. Real data: tests/core/calib/test_real_data.py does the same on OpenCV's stereo pairs.

    python benchmarks/half_turn_sweep.py [--seeds 6] [--cameras 6] [--sets 60] [--noise 0.3]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellkit.core.calib.board import Board  # noqa: E402
from cellkit.core.calib.observations import Observations  # noqa: E402
from cellkit.core.calib.pipeline import calibrate_rig  # noqa: E402
from cellkit.core.errors import DisconnectedGraphError  # noqa: E402
from cellkit.core.geometry import rotation_angle_deg  # noqa: E402
from cellkit.core.synth.cell import synthesize_cell, true_observations  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--cameras", type=int, default=6)
    parser.add_argument("--sets", type=int, default=60)
    parser.add_argument("--noise", type=float, default=0.3)
    args = parser.parse_args()
    board = Board(8, 6, 25.0)
    print(f"{'seed':>4s} {'views':>5s} {'turned':>6s} {'left out':>8s} {'max deg':>8s} {'max mm':>8s}")
    worst = []
    for seed in range(args.seeds):
        cell = synthesize_cell(seed, n_sets=args.sets, n_closeups=6, n_cameras=args.cameras, board=board)
        obs = true_observations(cell)
        rng = np.random.default_rng(seed)
        corners = obs.corners + rng.normal(0, args.noise, obs.corners.shape)
        closeups = {k: v + rng.normal(0, args.noise, v.shape) for k, v in obs.closeups.items()}
        turn = rng.random(corners.shape[:2]) < 0.5
        mixed = corners.copy()
        mixed[turn] = mixed[turn][:, ::-1]
        try:
            runs = [calibrate_rig(Observations(obs.cameras, obs.image_sizes, c, obs.set_times_ms, closeups), board).calibration
                    for c in (corners, mixed)]
        except DisconnectedGraphError as exc:  # the true order too: this rig's sets do not join its cameras
            print(f"{seed:4d} skipped: {str(exc)[:90]}")
            continue
        deg = max(rotation_angle_deg(a.R, b.R) for a, b in zip(*(r.cameras for r in runs)))
        mm = max(float(np.linalg.norm(a.t - b.t)) for a, b in zip(*(r.cameras for r in runs)))
        seen = np.isfinite(corners).all(axis=(-1, -2))
        left = len(runs[1].metrics["half_turns"]["left_out"])
        worst.append((deg, mm, left))
        print(f"{seed:4d} {int(seen.sum()):5d} {int((turn & seen).sum()):6d} {left:8d} {deg:8.4f} {mm:8.3f}")
    deg, mm, left = np.array(worst).T
    print(f"worst over {args.seeds} rigs: {deg.max():.4f} deg, {mm.max():.3f} mm; views left out: {int(left.sum())}")


if __name__ == "__main__":
    main()
