"""`cellkit drift` and `cellkit refine` end to end on a written synthetic people session with a bumped camera."""

import json
import re
from dataclasses import replace

import numpy as np
import pytest

from cellkit.cli import main
from cellkit.core.calib.calibration import Calibration
from cellkit.core.geometry import rotation_angle_deg
from cellkit.core.synth.drift import bump_camera
from cellkit.core.synth.people import synthesize_people
from cellkit.io.calibration_file import read_calibration, write_calibration
from cellkit.io.synth.people import write_people_dataset


@pytest.fixture(scope="module")
def cell():
    return synthesize_people(seed=3, n_users=1, frames_per_zone=25)


@pytest.fixture(scope="module")
def session(cell, tmp_path_factory):
    """100 frames; cam4 turned by 2 deg at frame 50. calibration.json: the poses before."""
    data, truth = bump_camera(cell, "cam4", 2.0, 0.0, from_frame=50, seed=1)
    return write_people_dataset(tmp_path_factory.mktemp("drift"), data), truth


@pytest.fixture(scope="module")
def short(cell, tmp_path_factory):
    """The first 10 frames only."""
    from dataclasses import replace as copy

    few = copy(cell, frames=cell.frames[:10], users=cell.users[:10], zones=cell.zones[:10], joints=cell.joints[:10],
               keypoints=cell.keypoints[:, :10], occluded=cell.occluded[:, :10])
    return write_people_dataset(tmp_path_factory.mktemp("short"), few)


def args(root, *more):
    return ["--keypoints", str(root / "KP"), "--calibration", str(root / "calibration.json"), *more]


def test_drift_reports_the_bumped_camera(session, tmp_path, capsys):
    root, _ = session
    out = tmp_path / "report.json"
    assert main(["drift", *args(root), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "compared with the calibration and within the clip (its start)" in text
    assert re.search(r"cam4         MOVED from frame \d+ \(within the clip and against the calibration\)\n"
                     r"      within the clip: moved: change [\d.]+ deg .* blocks after agree.*\n"
                     r"      against the calibration: moved: ", text), text
    assert "cam1         STEADY\n      within the clip: steady: " in text
    assert re.search(r"cam2 +left/right swaps repaired in \d+ frames \(\d+ pairs\); joints left out: \d+ of low "
                     r"confidence, \d+ jumps, \d+ off the others' triangulation", text), text
    doc = json.loads(out.read_text())
    cam4 = doc["cameras"]["cam4"]
    assert doc["reference"] == "both" and doc["keypoints_cleaned"] is True
    assert cam4["found_by"] == ["clip", "calibration"] and cam4["suspect_frames"] == []
    assert cam4["comparisons"]["clip"]["status"] == cam4["comparisons"]["calibration"]["status"] == "moved"
    assert set(cam4["cleaning"]) >= {"swapped_frames", "jumps", "off_reprojection"}
    assert cam4["moved"] is True and 50 <= cam4["first_flagged_frame"] <= 80
    assert cam4["rotation_deg"] == pytest.approx(2.0, abs=0.5) and cam4["evidence"]["shift_px"] > 10
    assert cam4["evidence"]["usable_frames"] > 60 and cam4["evidence"]["model"] in ("rotation only",
                                                                                    "rotation and translation")
    assert [n for n, c in doc["cameras"].items() if c["moved"]] == ["cam4"]
    assert len(cam4["per_frame"]["residual_px"]) == len(doc["frames"]) == 100


def test_drift_against_one_reference_and_raw(session, capsys):
    root, _ = session
    assert main(["drift", *args(root), "--reference", "start", "--raw"]) == 0
    text = capsys.readouterr().out
    assert "compared with the clip start" in text and "keypoints used as given (--raw)" in text
    assert re.search(r"cam4         MOVED from frame \d+ \(within the clip\): moved: change", text), text


def test_refine_restores_the_flagged_camera(session, tmp_path, capsys):
    root, truth = session
    out = tmp_path / "refined.json"
    assert main(["refine", *args(root), "--cameras", "cam4", "--from-frame", "50", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "  cam4: moved " in captured.out
    # the cost it minimised and the error a user compares, both before -> after (measured: cost 20923 -> 9268,
    # RMS over 3026 of 3026 detections, all cameras 7.29 -> 4.38 px, cam4 13.46 -> 4.82 px)
    cost = re.search(r"minimised cost (\d+) -> (\d+): lower \(robust reprojection \d+ -> \d+, bone lengths "
                     r"[\d.]+ -> [\d.]+, prior 0 -> 0; before: the joints fitted to the given poses\)", captured.out)
    rms = re.search(r"reprojection RMS over the same (\d+) of (\d+) detections \(inliers under 24 px before or "
                    r"after\): all cameras ([\d.]+) -> ([\d.]+) px; refined cameras \(cam4\) ([\d.]+) -> ([\d.]+) px: "
                    r"improved\n", captured.out)
    assert cost and rms, captured.out
    assert int(cost[2]) < 0.7 * int(cost[1])
    n_compared, n_detections, all0, all1, cam0, cam1 = (float(v) for v in rms.groups())
    assert 0.95 * n_detections <= n_compared <= n_detections
    assert cam1 < 0.5 * cam0 and cam1 < 6.0 and all1 < all0
    assert "rose" not in captured.out
    # progress on a pipe: a plain line at the start and at the end of the iterations
    assert "refining cam4: 0 / 200 iterations" in captured.err and "refining cam4: 200 / 200 iterations" in captured.err
    refined, given = read_calibration(out), read_calibration(root / "calibration.json")
    cam4 = refined.camera("cam4")
    assert rotation_angle_deg(cam4.R, truth.R) < 0.3 and np.linalg.norm(cam4.center - truth.center) < 15.0
    assert rotation_angle_deg(given.camera("cam4").R, truth.R) > 1.9
    np.testing.assert_allclose(refined.camera("cam1").t, given.camera("cam1").t)
    assert refined.metrics["refined_from_people"] == ["cam4"]


def test_refine_says_when_nothing_improved(session, tmp_path, capsys):
    """cam2 did not move: its figures stay (measured: cam2 5.13 -> 5.10 px, cost 20923 -> 20851)."""
    root, _ = session
    assert main(["refine", *args(root), "--cameras", "cam2", "--from-frame", "50", "--out", str(tmp_path / "r.json")]) == 0
    text = capsys.readouterr().out
    assert ": unchanged (within 1%) (robust reprojection" in text
    assert re.search(r"refined cameras \(cam2\) [\d.]+ -> [\d.]+ px: unchanged \(within 1%\)\n", text), text


def test_refine_takes_who_the_operator_is_per_frame(session, tmp_path, capsys):
    root, truth = session
    ops = tmp_path / "operators.csv"  # two ids (one length per bone each); frames 88-99 named by nobody
    ops.write_text("frame,operator\n" + "".join(f"{f},{'a' if f < 75 else 'b'}\n" for f in range(50, 88))
                   + "88,\n89, \n")  # empty: nobody
    out = tmp_path / "refined.json"
    assert main(["refine", *args(root), "--cameras", "cam4", "--from-frame", "50", "--operators", str(ops),
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "2 operator(s) in 38 frames, one length per bone each; 12 frames without an operator left out" in text
    cam4 = read_calibration(out).camera("cam4")
    assert rotation_angle_deg(cam4.R, truth.R) < 0.3 and np.linalg.norm(cam4.center - truth.center) < 15.0
    ops.write_text("frame,user,zone\n1,u1,z1\n2,u1,z1\n")  # a labels CSV: its user column; none of frames 50-99
    assert main(["refine", *args(root), "--cameras", "cam4", "--from-frame", "50", "--operators", str(ops),
                 "--out", str(out)]) == 2
    assert f"{ops}: names no operator for any of the 50 frames used (50-99)" in capsys.readouterr().err
    ops.write_text("frame,operator\n50,a\n51,b\n50,b\n")
    assert main(["refine", *args(root), "--cameras", "cam4", "--operators", str(ops), "--out", str(out)]) == 2
    assert f"{ops}:4: frame 50 is listed twice" in capsys.readouterr().err


def test_keypoints_of_another_rig_are_a_clear_error(short, tmp_path, capsys):
    root = short
    given = read_calibration(root / "calibration.json")
    small = tmp_path / "small.json"
    write_calibration(replace(given, cameras=tuple(replace(c, image_size=(640, 360)) for c in given.cameras)), small)
    assert main(["drift", "--keypoints", str(root / "KP"), "--calibration", str(small)]) == 2
    assert "outside its 640 x 360 image" in capsys.readouterr().err
    three = tmp_path / "three.json"
    write_calibration(Calibration(None, "a", tuple(replace(c, name=n) for c, n in zip(given.cameras[:3], "abc"))), three)
    assert main(["drift", "--keypoints", str(root / "KP"), "--calibration", str(three)]) == 2
    assert "error" in capsys.readouterr().err


def test_too_short_a_clip_is_a_clear_error(short, tmp_path, capsys):
    root = short
    assert main(["drift", *args(root)]) == 2
    assert "only 10 of 10 frames" in capsys.readouterr().err
    assert main(["refine", *args(root), "--cameras", "cam1,cam2,cam3,cam4,cam5", "--out", str(tmp_path / "x.json")]) == 2
    assert "fewer than two fixed" in capsys.readouterr().err
