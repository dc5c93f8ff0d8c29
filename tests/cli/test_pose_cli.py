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
    captured = capsys.readouterr()
    text = captured.out
    assert "user1" in text and "user3" in text and "mean" in text and "nDCG" in text
    assert "leave-one-user-out folds: 3 / 3 fold" in captured.err  # progress, as plain lines on a pipe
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
    from cellkit.io.synth.people import read_people_truth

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
    args = ["lift", "--keypoints", str(SAMPLE / "pose2sim_trial" / "pose-associated"), "--calibration",
            str(SAMPLE / "pose2sim_calibration" / "Calib_qualisys.toml"), "--no-optimise", "--out", str(out)]
    assert main(args + ["--reproj-threshold", "0"]) == 0                  # every confident view: the reference
    text = capsys.readouterr().out
    assert "reprojection 13.6" in text and "12.3" in text and "body25b" in text and "view rejection off" in text
    assert "cameras paired" not in text                                    # cam01 ~ cam_01: by name, nothing to say
    assert main(args) == 0                                                 # default: views over 15 px left out
    text = capsys.readouterr().out
    assert "reprojection 9.8" in text and "9.2" in text and "views rejected (joint's mean reprojection over 15 px)" in text
    assert "22 joints not lifted" in text                                  # 4 unseen + 18 whose last two views disagree


def _first_frames(tmp_path, n=10, cameras=("cam01", "cam02", "cam03", "cam04")):
    """A copy of the first ``n`` frames of Pose2Sim's keypoints (camNN_json/camNN.NNNN.json)."""
    kp = tmp_path / "KP"
    for cam in cameras:
        (kp / f"{cam}_json").mkdir(parents=True)
        for f in range(n):
            name = f"{cam}_json/{cam}.{f:04d}.json"
            shutil.copy(SAMPLE / "pose2sim_trial" / "pose-associated" / name, kp / name)
    return kp


def test_lift_pose2sim_keypoints_with_pose2sim_calibration_pairs_by_sorted_order(tmp_path, cli):
    """Pose2Sim's demo: keypoints of cam01..cam04, its calibration names int_cam01_img..int_cam04_img."""
    kp = _first_frames(tmp_path)
    calib = SAMPLE / "pose2sim_calibration" / "Calib_scene.toml"
    rc, out, err = cli("lift", "--keypoints", kp, "--calibration", calib, "--out", tmp_path / "scene.json")
    assert rc == 0, err
    assert ("cameras paired by sorted order: cam01 -> int_cam01_img, cam02 -> int_cam02_img, "
            "cam03 -> int_cam03_img, cam04 -> int_cam04_img") in out
    assert "10 frames, 25 joints (body25b)" in out
    doc = json.loads((tmp_path / "scene.json").read_text())
    assert len(doc["frames"]) == 10 and doc["frames"][0]["joints"][0] is not None
    # an explicit map is used as given (and printed); a swapped pair makes the views disagree everywhere
    rc, out, err = cli("lift", "--keypoints", kp, "--calibration", calib, "--no-optimise", "--out", tmp_path / "s.trc",
                       "--cameras", "cam01=int_cam02_img,cam02=int_cam01_img,cam03=int_cam03_img,cam04=int_cam04_img")
    assert rc == 0, err
    assert "cameras paired by explicit map: cam01 -> int_cam02_img, cam02 -> int_cam01_img" in out
    assert "`lift --cameras` is now `--camera-map`" in err  # the old name still works, and says so


def test_lift_camera_pairing_errors(tmp_path, cli):
    kp = _first_frames(tmp_path, n=2)
    calib = SAMPLE / "pose2sim_calibration" / "Calib_scene.toml"
    base = ("lift", "--keypoints", kp, "--calibration", calib, "--no-optimise", "--out", tmp_path / "x.trc")
    rc, _, err = cli(*base, "--camera-map", "cam01=int_cam01_img,cam02")
    assert rc == 2 and "--camera-map: camera map entry 'cam02' is not KP_NAME=CALIB_NAME" in err
    rc, _, err = cli(*base, "--camera-map", "cam01=int_cam09_img")
    assert rc == 2 and "camera map entry cam01=int_cam09_img: 'int_cam09_img' is not a calibration camera" in err
    rc, _, err = cli(*base, "--camera-map", "cam07=int_cam01_img")
    assert rc == 2 and "'cam07' is not a keypoint camera (keypoint cameras: cam01, cam02, cam03, cam04)" in err
    rc, _, err = cli(*base, "--camera-map", "cam01=int_cam01_img")
    assert rc == 2 and "cam02, cam03, cam04 are not in the camera map" in err
    rc, _, err = cli(*base, "--reproj-threshold", "-1")
    assert rc == 2 and "--reproj-threshold must be >= 0 px" in err
    three = _first_frames(tmp_path / "three", n=2, cameras=("cam01", "cam02", "cam03"))
    rc, _, err = cli("lift", "--keypoints", three, "--calibration", calib, "--no-optimise", "--out", tmp_path / "y.trc")
    assert rc == 2 and "cam01, cam02, cam03 are not in the calibration and the counts differ" in err
    assert "4 calibration cameras: int_cam01_img" in err and "with --camera-map" in err
    assert not (tmp_path / "x.trc").exists() and not (tmp_path / "y.trc").exists()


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
    from cellkit.io.people.keypoints import read_openpose_json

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
