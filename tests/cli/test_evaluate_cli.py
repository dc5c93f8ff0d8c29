"""`cellkit evaluate` on caliscope's real session cut to 16 synchronised sets (a timestamps.csv that lists
only those frames): cellkit's calibration from the training sets against caliscope's, on the held-out sets."""

import csv
import json
from pathlib import Path

import pytest

from cellkit.cli import main
from cellkit.io.calib.caliscope import CALISCOPE_CALIBRATION, import_caliscope

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "caliscope_4cam"


def test_evaluate_scores_both_calibrations_on_held_out_sets(tmp_path, capsys):
    session = tmp_path / "s"
    import_caliscope(SAMPLE, session)
    with (session / "timestamps.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    keep = [r for r in rows if int(r["frame"]) % 3 == 0]  # every third frame: 16 sets
    with (session / "timestamps.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, ["camera", "frame", "time_ms"])
        writer.writeheader()
        writer.writerows(keep)
    out = tmp_path / "train.json"
    assert main(["evaluate", str(session), str(session / CALISCOPE_CALIBRATION), "--seed", "2",
                 "--jobs", "1", "--out", str(out), "--json"]) == 0
    text = capsys.readouterr().out
    assert "held-out sets: 5 of 16 (seed 2)" in text and "board rigidity" in text  # 2 fps: every set kept
    scores = json.loads(text[text.index("{"):])
    mine, theirs = scores["cellkit (train sets)"], scores[str(session / CALISCOPE_CALIBRATION)]
    assert set(mine["per_camera_rms_px"]) == {"cam_0", "cam_1", "cam_2", "cam_3"}
    # on data neither saw... caliscope saw it: its calibration used all 48 sets; cellkit's 11 training sets still
    # triangulate the held-out boards to about a millimetre
    assert mine["rigidity"]["rmse_mm"] < 1.5 and theirs["rigidity"]["rmse_mm"] < 1.0
    held = json.loads(out.read_text())["metrics"]["held_out"]
    assert len(held["test_sets"]) == 5 and held["seed"] == 2

    # `calibrate --split` is the same split and fit, its held-out scores in the report and the file
    assert main(["calibrate", str(session), "--split", "0.3", "--seed", "2", "--jobs", "1",
                 "--out", str(tmp_path / "split.json")]) == 0
    report = capsys.readouterr().out
    split = json.loads((tmp_path / "split.json").read_text())["metrics"]
    assert split["held_out"]["test_sets"] == held["test_sets"] and split["held_out"]["test_fraction"] == 0.3
    assert split["held_out"]["rms_px"] == pytest.approx(held["rms_px"], rel=1e-6)
    assert split["held_out"]["rigidity"]["rmse_mm"] == pytest.approx(mine["rigidity"]["rmse_mm"], rel=1e-6)
    assert f"held-out sets (5, seed 2): reprojection RMS {held['rms_px']:.3f} px" in report
    assert main(["calibrate", str(session), "--split", "1.5"]) == 2
    assert "--split 1.5: the share of the sets to hold out must lie between 0 and 1" in capsys.readouterr().err
