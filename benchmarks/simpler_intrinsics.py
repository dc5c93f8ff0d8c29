"""Model complexity by evidence on a real session: caliscope's four webcams with one camera starved of views.

Imports sample_data/caliscope_4cam, detects the ChArUco board once, then per camera in turn keeps only
``--keep`` of its views (random, per ``--seed``; the other cameras keep all) and calibrates twice: with the
free intrinsics only (the simpler-model step switched off) and as `calibrate_rig` does by default (a
camera whose focal 1 sigma is over 1 % refitted with fx = fy and a centred principal point, kept by the
information criterion, `cellkit.core.calib.rig.evidence`). Prints the starved camera's fx / fy / principal
point in both, against the full-data calibration, and board rigidity (RMSE mm, every set, every camera's
corners: the starved camera's left-out views are held out for it).

    python benchmarks/simpler_intrinsics.py [--keep 12] [--seeds 2]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from unittest import mock

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cellkit.core.calib import pipeline  # noqa: E402
from cellkit.core.calib.evaluation.rigidity import board_rigidity  # noqa: E402
from cellkit.core.calib.observations import Observations  # noqa: E402
from cellkit.core.calib.rig import stages  # noqa: E402
from cellkit.core.calib.rig.evidence import SimplerModels, weakly_determined  # noqa: E402
from cellkit.io.calib.caliscope import import_caliscope  # noqa: E402
from cellkit.io.calib.detection import build_observations, detect_session  # noqa: E402
from cellkit.io.calib.session import read_session  # noqa: E402

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data" / "caliscope_4cam"


def free_only(full, held, image_sizes, refit):
    weak, rel = weakly_determined(full, held)
    return full, SimplerModels(weak & False, None, {}, float("nan"), rel)


def starve(obs: Observations, camera: int, keep: int, rng) -> Observations:
    corners = obs.corners.copy()
    views = np.flatnonzero(obs.seen[camera])
    drop = rng.permutation(views)[keep:]
    corners[camera, drop] = np.nan
    return Observations(obs.cameras, obs.image_sizes, corners, obs.set_times_ms, obs.closeups)


def describe(cam) -> str:
    return (f"fx {cam.K[0, 0]:7.1f} fy {cam.K[1, 1]:7.1f} (fy/fx {cam.K[1, 1] / cam.K[0, 0]:.3f}) "
            f"cx {cam.K[0, 2]:6.1f} cy {cam.K[1, 2]:6.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", type=int, default=12, help="views the starved camera keeps")
    parser.add_argument("--seeds", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        import_caliscope(SAMPLE, Path(tmp) / "s")
        session = read_session(Path(tmp) / "s")
        detections = detect_session(session, session.board, cache=False)
    obs = build_observations(detections)
    every = build_observations(detections, keep_all=True)
    full = pipeline.calibrate_rig(obs, session.board, factory=session.factory).calibration
    print(f"full data: views per camera {', '.join(str(int(n)) for n in obs.seen.sum(axis=1))}; rigidity "
          f"{board_rigidity(every.corners, session.board, full.cameras).summary()['rmse_mm']:.3f} mm")
    rows = []
    for c, name in enumerate(obs.cameras):
        print(f"\n{name} full: {describe(full.cameras[c])}")
        for seed in range(args.seeds):
            starved = starve(obs, c, args.keep, np.random.default_rng([seed, c]))
            out = {}
            for label in ("free only", "by evidence"):
                if label == "free only":
                    with mock.patch.object(stages, "simpler_where_weak", free_only):
                        cal = pipeline.calibrate_rig(starved, session.board, factory=session.factory).calibration
                else:
                    cal = pipeline.calibrate_rig(starved, session.board, factory=session.factory).calibration
                rmse = board_rigidity(every.corners, session.board, cal.cameras).summary()["rmse_mm"]
                notes = [w["message"] for w in cal.metrics["warnings"] if w["kind"] == "simpler_intrinsics"]
                out[label] = rmse
                print(f"  seed {seed} {label:<11} {describe(cal.cameras[c])} rigidity {rmse:.3f} mm"
                      + (f"\n      {notes[0]}" if notes and label == "by evidence" else ""))
            rows.append((out["free only"], out["by evidence"]))
    r = np.array(rows)
    print(f"\nrigidity RMSE over {len(r)} starved runs ({args.keep} views): free only median {np.median(r[:, 0]):.3f} "
          f"mm (max {r[:, 0].max():.3f}), by evidence median {np.median(r[:, 1]):.3f} mm (max {r[:, 1].max():.3f}); "
          f"by evidence no worse in {np.mean(r[:, 1] <= r[:, 0] + 1e-9):.2f} of runs")


if __name__ == "__main__":
    main()
