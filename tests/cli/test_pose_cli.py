import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cellkit.cli import main

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data"


@pytest.fixture(scope="module")
def people(tmp_path_factory):
    root = tmp_path_factory.mktemp("people")
    assert main(["synth", str(root), "--kind", "people", "--users", "3", "--frames-per-zone", "8", "--quiet"]) == 0
    return root


def contract(root):
    return ["--keypoints", str(root / "KP"), "--labels", str(root / "labels.csv"), "--zone-map", str(root / "zones.json")]


def test_views_evaluate_prints_and_writes_the_table(people, tmp_path, capsys):
    out = tmp_path / "table.json"
    assert main(["views", "evaluate", *contract(people), "--trees", "10", "--jobs", "1", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "user1" in text and "user3" in text and "mean" in text and "nDCG" in text
    doc = json.loads(out.read_text())
    assert [r["fold"] for r in doc["rows"]] == ["user1", "user2", "user3"]
    assert doc["mean"]["accuracy"] > 0.7 and set(doc["importance_by_kind"]) >= {"x", "y", "conf", "n_visible"}


def test_train_predict_lift(people, tmp_path, capsys):
    model = tmp_path / "views.skops"
    assert main(["views", "train", *contract(people), "--trees", "10", "--model-out", str(model)]) == 0
    sel = tmp_path / "sel.json"
    assert main(["views", "predict", "--keypoints", str(people / "KP"), "--model", str(model), "--out", str(sel)]) == 0
    doc = json.loads(sel.read_text())
    assert len(doc["frames"]) == 96 and set(doc["frames"][0]["proba"]) == {f"cam{i}" for i in range(1, 7)}
    out = tmp_path / "joints.json"
    assert main(["lift", "--keypoints", str(people / "KP"), "--calibration", str(people / "calibration.json"),
                 "--selection", str(sel), "--out", str(out)]) == 0
    from cellkit.io.synth_people import read_people_truth

    _, truth = read_people_truth(people / "truth_people.json")
    joints = np.array([[j if j is not None else [np.nan] * 3 for j in f["joints"]] for f in json.loads(out.read_text())["frames"]])
    err = np.linalg.norm(joints - truth, axis=-1)
    assert np.nanmean(err) < 60.0 and np.isfinite(err).mean() > 0.95
    trc = tmp_path / "joints.trc"
    assert main(["lift", "--keypoints", str(people / "KP"), "--calibration", str(people / "calibration.json"),
                 "--out", str(trc), "--no-optimise"]) == 0
    assert trc.read_text().startswith("PathFileType")


def test_predict_with_fewer_cameras_than_trained(people, tmp_path, capsys):
    model = tmp_path / "views.joblib"
    assert main(["views", "train", *contract(people), "--trees", "5", "--model-out", str(model)]) == 0
    kp = tmp_path / "KP"
    shutil.copytree(people / "KP", kp)
    shutil.rmtree(kp / "cam6")
    assert main(["views", "predict", "--keypoints", str(kp), "--model", str(model)]) == 2
    assert "trained on 6 cameras" in capsys.readouterr().err
    (tmp_path / "junk.skops").write_text("junk")
    assert main(["views", "predict", "--keypoints", str(people / "KP"), "--model", str(tmp_path / "junk.skops")]) == 2
    assert "not a readable view model" in capsys.readouterr().err


def test_lift_pose2sim_with_qualisys_calibration(tmp_path, capsys):
    out = tmp_path / "p2s.trc"
    assert main(["lift", "--keypoints", str(SAMPLE / "pose2sim_trial" / "pose-associated"), "--calibration",
                 str(SAMPLE / "pose2sim_calibration" / "Calib_qualisys.toml"), "--no-optimise", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "reprojection 13.6" in text and "12.3" in text and "body25b" in text


def test_pose_on_video_and_bad_inputs(tmp_path, capsys):
    clip = tmp_path / "in"
    clip.mkdir()
    shutil.copy(SAMPLE / "pose2sim_trial" / "videos" / "cam02.mp4", clip / "cam02.mp4")
    (clip / "broken.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42 not really a video")
    out = tmp_path / "KP"
    assert main(["pose", str(clip), "--out", str(out), "--jobs", "1"]) == 2
    err = capsys.readouterr().err
    assert "broken.mp4" in err and "cannot be opened or decoded" in err
    files = sorted((out / "cam02").glob("*.json"))
    assert len(files) == 10          # the good camera's frames were all written despite the bad one
    from cellkit.io.keypoints import read_openpose_json

    person = read_openpose_json(files[0])
    assert person.shape[1:] == (17, 3)
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "movenet_multipose_lightning_fp16.onnx").write_text("not onnx")
    assert main(["pose", str(clip / "cam02.mp4"), "--out", str(out), "--model-dir", str(tmp_path / "m")]) == 2
    assert "not an ONNX model" in capsys.readouterr().err


def test_evaluate_with_an_empty_keypoint_file(people, tmp_path, capsys):
    kp = tmp_path / "KP"
    shutil.copytree(people / "KP", kp)
    (kp / "cam2" / "000005.json").write_text("")
    args = ["views", "evaluate", "--keypoints", str(kp), "--labels", str(people / "labels.csv"),
            "--zone-map", str(people / "zones.json"), "--trees", "5", "--jobs", "1"]
    assert main(args) == 2
    assert "000005.json: keypoint file is empty" in capsys.readouterr().err
    assert main(args + ["--lenient"]) == 0
    assert "warning" in capsys.readouterr().err
