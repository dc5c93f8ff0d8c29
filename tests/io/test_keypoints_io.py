import json

import numpy as np
import pytest

from cellkit.core.errors import InputError
from cellkit.io.people.keypoints import (frame_number, read_keypoint_folder, read_labels, read_openpose_json, read_trc,
                                  read_zone_map, write_keypoint_folder, write_labels, write_openpose_json,
                                  write_trc, write_zone_map)


def skeleton(n=18, shift=0.0):
    kp = np.column_stack([np.arange(n) * 10.0 + shift, np.arange(n) * 5.0 + 100, np.full(n, 0.8)])
    kp[3] = (np.nan, np.nan, 0.0)
    return kp


def test_openpose_json_round_trip(tmp_path):
    people = np.stack([skeleton(), skeleton(shift=300)])
    write_openpose_json(tmp_path / "a.json", people)
    doc = json.loads((tmp_path / "a.json").read_text())
    assert doc["people"][0]["pose_keypoints_2d"][9:12] == [0.0, 0.0, 0.0]  # missing = (0, 0, 0) on disk
    back = read_openpose_json(tmp_path / "a.json")
    np.testing.assert_allclose(back, people, equal_nan=True)


def test_empty_people_and_all_zero_person_are_dropped(tmp_path):
    (tmp_path / "p.json").write_text('{"version": 1.3, "people": [{}]}')  # as in Pose2Sim's cam03.0052
    assert read_openpose_json(tmp_path / "p.json").shape[0] == 0
    doc = {"people": [{"pose_keypoints_2d": [0.0] * 54}, {"pose_keypoints_2d": skeleton().ravel().tolist()}]}
    (tmp_path / "z.json").write_text(json.dumps(doc).replace("NaN", "0"))
    assert read_openpose_json(tmp_path / "z.json").shape == (1, 18, 3)


@pytest.mark.parametrize("text, message", [("", "empty"), ("{not json", "not valid JSON"),
                                           ('{"persons": []}', "no 'people'"),
                                           ('{"people": [{"pose_keypoints_2d": [1, 2]}]}', "multiple of 3")])
def test_bad_files_name_the_file(tmp_path, text, message):
    path = tmp_path / "000001.json"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as info:
        read_openpose_json(path)
    assert "000001.json" in str(info.value)


def test_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        read_openpose_json(tmp_path / "nope.json")


def test_folder_layout_round_trip_and_problems(tmp_path):
    kp = np.stack([np.stack([skeleton(shift=f + c) for f in range(4)]) for c in range(2)])  # (C, F, J, 3)
    write_keypoint_folder(tmp_path / "KP", ["camA", "camB"], [0, 1, 2, 3], kp)
    folder = read_keypoint_folder(tmp_path / "KP")
    assert folder.cameras == ("camA", "camB") and folder.frames == (0, 1, 2, 3)
    assert folder.schema.name == "openpose18" and folder.problems == ()
    np.testing.assert_allclose(folder.people[("camB", 2)][0], kp[1, 2], equal_nan=True)
    (tmp_path / "KP" / "camB" / "000002.json").write_text("")
    (tmp_path / "KP" / "camA" / "000001.json").unlink()
    with pytest.raises(InputError, match="000002.json: keypoint file is empty"):
        read_keypoint_folder(tmp_path / "KP")
    lenient = read_keypoint_folder(tmp_path / "KP", strict=False)
    assert ("camB", 2) not in lenient.people and ("camB", 3) in lenient.people  # the other files kept
    assert any("empty" in p for p in lenient.problems) and any("camA: no file for 1" in p for p in lenient.problems)
    with pytest.raises(InputError, match="no keypoint folder for camera"):
        read_keypoint_folder(tmp_path / "KP", cameras=["camA", "camC"])
    with pytest.raises(InputError, match="--schema coco17 has 17"):
        read_keypoint_folder(tmp_path / "KP", schema="coco17", strict=False)


def test_frame_numbers_from_names():
    assert frame_number("cam01.0042.json") == 42 and frame_number("000007.json") == 7
    with pytest.raises(InputError, match="frame number"):
        frame_number("cam01.json.bak.json")


def test_labels_and_zone_map(tmp_path):
    write_labels(tmp_path / "l.csv", [0, 1], ["u1", "u2"], ["1", "3"])
    assert read_labels(tmp_path / "l.csv") == {0: ("u1", "1"), 1: ("u2", "3")}
    (tmp_path / "x.csv").write_text("frame,note,user,zone\n5,hi,ann,2\n")
    assert read_labels(tmp_path / "x.csv") == {5: ("ann", "2")}
    (tmp_path / "bad.csv").write_text("frame,zone\n1,2\n")
    with pytest.raises(InputError, match="lacks column\\(s\\) user"):
        read_labels(tmp_path / "bad.csv")
    write_zone_map(tmp_path / "z.json", {1: ["cam4", "cam6"]})
    assert read_zone_map(tmp_path / "z.json") == {"1": ("cam4", "cam6")}
    (tmp_path / "zb.json").write_text('{"1": "cam4"}')
    with pytest.raises(InputError, match="zone map must be"):
        read_zone_map(tmp_path / "zb.json")


def test_trc_round_trip(tmp_path):
    joints = np.arange(2 * 3 * 3, dtype=float).reshape(2, 3, 3) * 10.5
    joints[1, 2] = np.nan
    write_trc(tmp_path / "p.trc", joints, ["a", "b", "c"], frames=[10, 11], rate_hz=60)
    names, back = read_trc(tmp_path / "p.trc")
    assert names == ["a", "b", "c"]
    np.testing.assert_allclose(back, joints, equal_nan=True)
    assert (tmp_path / "p.trc").read_text().splitlines()[2].split("\t")[:5] == ["60", "60", "2", "3", "mm"]


def test_synthetic_people_dataset_in_the_data_contract(tmp_path):
    from cellkit.core.people.operator import operator_keypoints
    from cellkit.core.synth.people import synthesize_people
    from cellkit.io.calibration_file import read_calibration
    from cellkit.io.synth.people import read_people_truth, write_people_dataset

    data = synthesize_people(seed=5, n_users=2, frames_per_zone=3, bystander=True)
    write_people_dataset(tmp_path, data)
    folder = read_keypoint_folder(tmp_path / "KP")
    assert folder.cameras == tuple(data.names) and folder.frames == tuple(range(24))
    assert folder.schema.name == "openpose18"
    kp = operator_keypoints(folder.people, list(folder.cameras), list(folder.frames), folder.schema)
    np.testing.assert_allclose(kp, data.keypoints, atol=1e-3, equal_nan=True)   # 3 decimals in the files
    labels = read_labels(tmp_path / "labels.csv")
    assert labels[0] == ("user1", "1") and labels[23] == ("user2", "4")
    assert read_zone_map(tmp_path / "zones.json")["3"] == ("cam2", "cam3", "cam5")
    calib = read_calibration(tmp_path / "calibration.json")
    np.testing.assert_allclose(calib.camera("cam4").R, data.cameras[3].R, atol=1e-12)
    frames, joints = read_people_truth(tmp_path / "truth_people.json")
    np.testing.assert_allclose(joints, data.joints, atol=0.01)
