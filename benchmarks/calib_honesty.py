"""Is the rig calibration's 1 sigma honest? A randomised sweep over synthetic rigs (issue 18, item G).

Each seed draws one scenario: a layout (``ring``: `cellkit.core.synth.cell.synthesize_cell`, cameras around a
table at two heights, a hand-carried board; ``arc``: `cellkit.core.synth.wide_angle.wide_angle_cell`, cameras on
an arc facing one volume), 2-6 cameras, a lens model (the synthetic rigs' lenses, cycling with the seed: radtan
~90 deg across (D455-like), rational ~125 deg and fisheye ~150 deg across the diagonal), a board (ring: 7 x 4,
8 x 6 (half-turn symmetric) or a small 4 x 3; arc: 7 x 4 of 60 mm or 35 mm squares), Gaussian corner noise
(0.1, 0.3 or 0.5 px), few or many synchronised sets and 0, 4 or 12 close-ups a camera. It is calibrated with
`calibrate_rig` and the rig's true lens model, and every estimated quantity that has a 1 sigma is compared with
the truth in the sigma's own gauge (`cellkit.core.calib.evaluation.honesty`): the world is the reference camera
(its pose is held, so the other cameras' pose sigma is relative to it) and the board's geometry is known (it
fixes the scale). The quantities:

* focal: fx, fy (px); principal point: cx, cy (px), of every camera;
* rotation: ``d = rotvec(R_est R_true^T)`` about the camera's own axes, per axis (deg), of every camera but
  the reference (`CameraStd.rotation_deg` is the 1 sigma of that left perturbation);
* position: the camera centre along the reference camera's axes, per axis (mm; `CameraStd.center_mm`).

Per row: the median and 95th percentile of the absolute errors of each group, and the honesty of each group,
RMS(error / sigma) (1 when the sigma is right; the target is 0.8-1.25), then what the calibration said of itself:
views rejected, cameras given a simpler model, lens warnings. A sigma that is NaN (held) or inf (not
determined) does not count. The summary pools the rows: all, per lens model, rational rows with
and without a ``lens_misfit`` warning (the true model misfitting its own corners: the estimate, not its sigma,
failed), rows where `cellkit.core.calib.rig.evidence` kept a simpler model, and the radtan and fisheye rows by
each factor. A row of C cameras gives 2C samples of each intrinsics group and 3(C - 1) of each pose group,
correlated within a rig (fx with fy, every camera with the reference camera's intrinsics): a row's honesty is a
rough figure, the pooled ones are the measurement. Rigs the calibration refuses (not converged, a pair graph
in pieces) are printed as such and left out.

    python benchmarks/calib_honesty.py [--seeds 18] [--first-seed 0] [--lens rational]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellkit.core.calib.board import Board  # noqa: E402
from cellkit.core.calib.evaluation.honesty import GROUPS as UNITS, compare_sigmas_to_truth, honesty  # noqa: E402
from cellkit.core.calib.observations import Observations  # noqa: E402
from cellkit.core.calib.pipeline import calibrate_rig  # noqa: E402
from cellkit.core.errors import CalibrationError  # noqa: E402
from cellkit.core.synth.cell import synthesize_cell, true_observations  # noqa: E402
from cellkit.core.synth.wide_angle import wide_angle_cell  # noqa: E402

LENSES = ("radtan", "rational", "fisheye")
GROUPS = tuple(UNITS)
NOISE_PX = (0.1, 0.3, 0.5)
CLOSEUPS = (0, 4, 12)
#: Synchronised sets, (few, many): the ring's cameras share few of them (each sees about a third), the arc's most.
SETS = {"ring": (60, 100), "arc": (6, 20)}
#: Ring boards: odd x even, even x even (looks the same after a half turn), a small one; 25 mm squares.
RING_BOARDS = ((7, 4), (8, 6), (4, 3))
ARC_SQUARES_MM = (60.0, 35.0)
TARGET = (0.8, 1.25)
#: Warnings that say the lens model does not describe the lens where it matters (`cellkit.core.calib.lens_fit`).
LENS_WARNINGS = ("lens_misfit", "lens_fold")


@dataclass(frozen=True)
class Scenario:
    """One randomised rig: how it is laid out, seen and calibrated."""

    seed: int
    layout: str
    lens: str
    n_cameras: int
    board: Board
    noise_px: float
    n_sets: int
    many_sets: bool
    n_closeups: int

    @property
    def label(self) -> str:
        board = f"{self.board.cols}x{self.board.rows}/{self.board.square_mm:g}"
        return (f"{self.seed:4d} {self.layout:4s} {self.lens:8s} {self.n_cameras:2d} {board:8s} {self.noise_px:4.1f} "
                f"{self.n_sets:4d} {self.n_closeups:3d}")


def draw_scenario(seed: int) -> Scenario:
    """The scenario of ``seed``: the lens cycles with the seed, the rest is drawn."""
    rng = np.random.default_rng([seed, 18])
    lens = LENSES[seed % len(LENSES)]
    layout = ("ring", "arc")[int(rng.integers(2))]
    # fewer cameras around the table rarely share a board; more than 4 on the arc (35 deg apart) leave its
    # ends with a few boards or none
    if layout == "ring":
        n_cameras = int(rng.integers(4, 7))
        board = Board(*RING_BOARDS[int(rng.integers(len(RING_BOARDS)))], 25.0)
    else:
        n_cameras = int(rng.integers(2, 5))
        board = Board(7, 4, ARC_SQUARES_MM[int(rng.integers(len(ARC_SQUARES_MM)))])
    many = bool(rng.integers(2))
    return Scenario(seed, layout, lens, n_cameras, board, float(rng.choice(NOISE_PX)), SETS[layout][many], many,
                    int(rng.choice(CLOSEUPS)))


def observe(scn: Scenario):
    """(true cell, its corners with the scenario's Gaussian noise)."""
    if scn.layout == "ring":
        cell = synthesize_cell(scn.seed, n_sets=scn.n_sets, n_closeups=scn.n_closeups,
                               n_cameras=scn.n_cameras, lens=scn.lens, board=scn.board)
    else:
        cell = wide_angle_cell(scn.lens, scn.seed, scn.n_sets, scn.n_closeups, scn.n_cameras,
                               square_mm=scn.board.square_mm)
    obs = true_observations(cell)
    rng = np.random.default_rng([scn.seed, 7])
    closeups = {k: v + rng.normal(0.0, scn.noise_px, v.shape) for k, v in obs.closeups.items() if len(v)}
    corners = obs.corners + rng.normal(0.0, scn.noise_px, obs.corners.shape)
    return cell, Observations(obs.cameras, obs.image_sizes, corners, obs.set_times_ms, closeups)


def row_line(scn: Scenario, found: dict, seconds: float, notes: str) -> str:
    cells = []
    for g in GROUPS:
        e = np.abs(found[g][0])
        cells.append(f"{np.median(e):7.3f} {np.percentile(e, 95):7.3f}" if e.size else f"{'-':>7s} {'-':>7s}")
    h = " ".join(f"{honesty(*found[g])[0]:5.2f}" for g in GROUPS)
    return f"{scn.label} | {' | '.join(cells)} | {h} | {seconds:4.0f} {notes}"


def header() -> str:
    groups = " | ".join(f"{g[:9] + ' ' + UNITS[g]:>15s}" for g in GROUPS)
    return (f"{'seed':>4s} {'rig':4s} {'lens':8s} {'C':>2s} {'board':8s} {'px':>4s} {'sets':>4s} {'cl':>3s} | "
            f"{groups} | {'honesty (RMS error/sigma)':>23s} | {'s':>4s}\n"
            f"{'':44s} | " + " | ".join(f"{'median':>7s} {'p95':>7s}" for _ in GROUPS)
            + f" | {'foc':>5s} {'pp':>5s} {'rot':>5s} {'pos':>5s} |")


def summary_line(label: str, rows: list) -> str:
    if not rows:
        return f"  {label:24s}   0 rows"
    parts = []
    for g in GROUPS:
        err = np.concatenate([r[g][0] for r in rows])
        sigma = np.concatenate([r[g][1] for r in rows])
        h, n = honesty(err, sigma)
        flag = "" if TARGET[0] <= h <= TARGET[1] else " !"
        median = np.median(np.abs(err)) if err.size else np.nan
        parts.append(f"{g} {h:4.2f} (n {n}, median {median:.3g} {UNITS[g]}){flag}")
    return f"  {label:24s} {len(rows):3d} rows: " + "; ".join(parts)


def flags_of(cal) -> dict:
    """What a row's calibration says of itself: views rejected, cameras given a simpler model, lens warnings."""
    warnings = cal.metrics["warnings"]
    simpler = [w["camera"] for w in warnings if w["kind"] == "simpler_intrinsics" and "were tried" not in w["message"]]
    lens = sorted({w["kind"] for w in warnings if w["kind"] in LENS_WARNINGS})
    return {"rejected": len(cal.metrics["rejected_views"]), "simpler": simpler, "lens": lens}


def notes_of(flags: dict) -> str:
    return " ".join([f"rejected {flags['rejected']}"] * bool(flags["rejected"])
                    + [f"simpler: {','.join(flags['simpler'])}"] * bool(flags["simpler"]) + flags["lens"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=18, help="scenarios (one per seed)")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--lens", choices=LENSES, help="only the seeds of this lens model (it cycles with the seed)")
    args = parser.parse_args()
    print(header())
    done = []  # (scenario, errors and sigmas, flags)
    skipped = 0
    started = time.perf_counter()
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        scn = draw_scenario(seed)
        if args.lens and scn.lens != args.lens:
            continue
        start = time.perf_counter()
        cell, obs = observe(scn)
        try:
            cal = calibrate_rig(obs, cell.board, lens=scn.lens).calibration
        except CalibrationError as exc:  # refused (not converged, a disconnected pair graph): no sigma to judge
            print(f"{scn.label} | refused: {str(exc)[:110]}", flush=True)
            skipped += 1
            continue
        found, flags = compare_sigmas_to_truth(cal, cell.cameras), flags_of(cal)
        print(row_line(scn, found, time.perf_counter() - start, notes_of(flags)), flush=True)
        done.append((scn, found, flags))
    if not done:
        return
    print(f"\nhonesty = RMS(error / 1 sigma) pooled over rows, target {TARGET[0]}-{TARGET[1]} ('!' off target); "
          f"{len(done)} rows, {skipped} refused; {time.perf_counter() - started:.0f} s")
    rows = lambda keep: [found for s, found, f in done if keep(s, f)]  # noqa: E731
    print(summary_line("all", rows(lambda s, f: True)))
    for lens in LENSES:
        print(summary_line(f"lens {lens}", rows(lambda s, f: s.lens == lens)))
    for misfit in (True, False):
        print(summary_line(f"rational, {'' if misfit else 'no '}lens_misfit",
                           rows(lambda s, f: s.lens == "rational" and ("lens_misfit" in f["lens"]) == misfit)))
    print(summary_line("simpler model kept", rows(lambda s, f: bool(f["simpler"]))))
    print(summary_line("no simpler model", rows(lambda s, f: not f["simpler"])))
    print(summary_line("no simpler, no lens warn", rows(lambda s, f: not f["simpler"] and not f["lens"])))
    print("radtan and fisheye rows (a rational row's failed estimate would outweigh the rest):")
    factors = {"layout": lambda s: s.layout, "cameras": lambda s: s.n_cameras,
               "board": lambda s: f"{s.board.cols}x{s.board.rows}/{s.board.square_mm:g}",
               "noise px": lambda s: s.noise_px, "sets": lambda s: "many" if s.many_sets else "few",
               "close-ups": lambda s: s.n_closeups}
    for name, key in factors.items():
        for value in sorted({key(s) for s, _, _ in done if s.lens != "rational"}):
            print(summary_line(f"{name} {value}", rows(lambda s, f: s.lens != "rational" and key(s) == value)))

if __name__ == "__main__":
    main()
