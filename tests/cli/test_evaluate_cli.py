"""`cellkit evaluate` on caliscope's real session cut to 16 synchronised sets (a timestamps.csv that lists
only those frames): cellkit's calibration from the training sets against caliscope's, on the held-out sets."""

import csv
import json
from pathlib import Path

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
    assert "held-out sets: 4 of 13 (seed 2)" in text  # 3 of the 16 sets show no board pose that is new and "board rigidity" in text
    scores = json.loads(text[text.index("{"):])
    mine, theirs = scores["cellkit (train sets)"], scores[str(session / CALISCOPE_CALIBRATION)]
    assert set(mine["per_camera_rms_px"]) == {"cam_0", "cam_1", "cam_2", "cam_3"}
    # on data neither saw... caliscope saw it: its calibration used all 48 sets; cellkit's 9 training sets still
    # triangulate the held-out boards to about a millimetre
    assert mine["rigidity"]["rmse_mm"] < 1.5 and theirs["rigidity"]["rmse_mm"] < 1.0
    held = json.loads(out.read_text())["metrics"]["held_out"]
    assert len(held["test_sets"]) == 4 and held["seed"] == 2
