"""The people session reader: the synthetic cell, Pose2Sim's trial, pictures, and errors naming the file."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from cellkit.core.errors import InputError
from cellkit.core.synth.people import synthesize_people
from cellkit.io.people.people_session import read_people_session
from cellkit.io.synth.people import write_people_dataset

SAMPLE = Path(__file__).parents[2] / "sample_data"
TRIAL, CALIBRATIONS = SAMPLE / "pose2sim_trial", SAMPLE / "pose2sim_calibration"


@pytest.fixture(scope="module")
def people():
    return synthesize_people(seed=4, n_users=2, frames_per_zone=3)


@pytest.fixture
def cell(tmp_path, people) -> Path:
    return write_people_dataset(tmp_path / "cell", people)


def test_the_synthetic_people_cell_is_a_complete_session(cell, people):
    s = read_people_session(cell)
    assert s.cameras == tuple(people.names) and s.frames == tuple(people.frames.tolist())
    assert s.pairing.method == "name" and [c.name for c in s.camera_models] == people.names
    assert s.image_sizes["cam1"] == (1280, 720) and s.media == {} and s.warnings == ()
    labelled, has, users = s.labelled()
    np.testing.assert_array_equal(labelled, people.labels())
    assert has.all() and users == people.users.tolist()
    assert s.image("cam1", 0) is None  # no pictures: the inspector draws on an empty canvas


def test_pose2sim_trial_with_its_videos_and_a_calibration_beside_it():
    s = read_people_session(TRIAL, calibration=CALIBRATIONS / "Calib_qualisys.toml")
    assert s.cameras == ("cam01", "cam02", "cam03", "cam04") and len(s.frames) == 100
    assert s.keypoints.schema.name == "body25b" and s.labels is None and s.zone_map is None
    assert s.pairing.calibration_names == ["cam_01", "cam_02", "cam_03", "cam_04"]   # by name, loosely
    assert {c: m.video_frames for c, m in s.media.items()} == {f"cam0{i}": 10 for i in range(1, 5)}
    first = s.image("cam02", 0)
    assert first.ndim == 3 and first.shape[0] == 1920
    assert s.image("cam02", 9).shape == first.shape and s.image("cam02", 10) is None  # the clip has 10 frames
    scene = read_people_session(TRIAL, calibration=CALIBRATIONS / "Calib_scene.toml")
    assert scene.pairing.method == "sorted order"
    assert any("paired by sorted order: cam01 -> int_cam01_img" in w for w in scene.warnings)


def test_images_are_found_by_the_frame_number_in_their_name(cell):
    (cell / "cam2").mkdir()
    for frame, level in ((0, 40), (5, 200)):
        cv2.imwrite(str(cell / "cam2" / f"img_{frame:04d}.png"), np.full((720, 1280, 3), level, np.uint8))
    s = read_people_session(cell)
    assert set(s.media) == {"cam2"} and sorted(s.media["cam2"].images) == [0, 5]
    assert s.image("cam2", 5)[0, 0].tolist() == [200, 200, 200] and s.image("cam2", 1) is None
    full, scale = s.picture("cam2", 0, 290)  # the first learns the camera's width; later ones decode reduced
    assert full.shape == (720, 1280, 3) and scale == 1.0
    small, scale = s.picture("cam2", 5, 290)
    assert small.shape == (180, 320, 3) and scale == 0.25 and small[0, 0].tolist() == [200, 200, 200]
    assert s.picture("cam2", 1, 290) == (None, 1.0)


def test_a_folder_linked_from_outside_is_skipped_with_a_warning(cell, tmp_path):
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    cv2.imwrite(str(outside / "000000.png"), np.zeros((720, 1280, 3), np.uint8))
    os.symlink(outside, cell / "cam3")
    s = read_people_session(cell)
    assert "cam3" not in s.media
    assert any(str(cell / "cam3") in w and "outside the session" in w for w in s.warnings)


def _break(cell: Path, name: str, text: str) -> Path:
    (cell / name).write_text(text)
    return cell / name


@pytest.mark.parametrize("name, text, message", [
    ("zones.json", json.dumps({"1": ["cam4", "cam9"]}), "names camera(s) cam9 that have no keypoints"),
    ("zones.json", "{oops", "not valid JSON"),
    ("labels.csv", "frame,user,zone\n0,u1,7\n", "zone(s) 7 are not in zones.json"),
    ("labels.csv", "frame,who\n0,u1\n", "lacks column(s) user, zone"),
    ("calibration.json", "{}", "calibration"),
])
def test_bad_files_are_errors_naming_the_file(cell, name, text, message):
    path = _break(cell, name, text)
    with pytest.raises(InputError) as info:
        read_people_session(cell)
    assert str(path) in str(info.value) and message in str(info.value)


def test_missing_keypoints_and_labels_without_zones(cell, tmp_path):
    with pytest.raises(InputError, match="no keypoint folder"):
        read_people_session(tmp_path)
    (cell / "zones.json").unlink()
    s = read_people_session(cell)
    assert s.labels is not None and not s.labelled()[1].any()
    assert any("labels.csv: no zones.json beside it" in w for w in s.warnings)
    broken = next((cell / "KP" / "cam1").glob("*.json"))
    broken.write_text("{")
    with pytest.raises(InputError, match=broken.name):
        read_people_session(cell)
    shutil.rmtree(cell / "KP")
    with pytest.raises(InputError, match=str(cell)):
        read_people_session(cell)
