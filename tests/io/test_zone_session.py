"""A people session opened for zone annotation, its zone files, and the labels export."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from people_sessions import people_session

from cellkit.core.errors import InputError
from cellkit.core.people.labeling.zones import PLAN, Zone
from cellkit.io.people.keypoints import read_labels, read_zone_map
from cellkit.io.people.zone_labels import export_rows, labels_csv, write_labels_csv
from cellkit.io.people.zone_session import ZoneSession
from cellkit.io.people.zones_file import POLYGONS, read_zones, write_zones


@pytest.fixture
def cell(tmp_path):
    return people_session(tmp_path / "cell")


def test_a_synthetic_people_session_opens_with_cameras_frames_calibration_and_users(cell):
    s = ZoneSession.open(cell)
    assert s.cameras == tuple(f"cam{i}" for i in range(1, 7))
    assert s.frames == tuple(range(24))
    assert s.schema.name == "openpose18" and s.calibration is not None
    assert s.calibration_cameras["cam4"] == "cam4" and s.image_size("cam4") == (1280, 720)
    assert s.user(0) == "user1" and s.user(999) == "unknown"
    assert s.people("cam1", 0).shape == (1, 18, 3)
    assert s.image("cam1", 0) is None and not s.has_images("cam1")
    assert s.problems == []


def test_images_are_found_and_links_out_of_the_session_are_refused(cell, tmp_path):
    (cell / "images" / "cam2").mkdir(parents=True)
    cv2.imwrite(str(cell / "images" / "cam2" / "000003.jpg"), np.full((72, 128, 3), 200, np.uint8))
    outside = tmp_path / "secret.json"
    outside.write_text('{"people": []}')
    (cell / "KP" / "cam1" / "000099.json").symlink_to(outside)
    s = ZoneSession.open(cell)
    assert s.image("cam2", 3).shape == (72, 128, 3) and s.has_images("cam2")
    assert 99 not in s.frames
    assert any("outside the session folder" in p for p in s.problems)


def test_the_zone_annotator_and_the_views_read_a_session_alike(cell):
    from cellkit.io.people.people_session import read_people_session

    (cell / "cam3").mkdir()
    picture = np.zeros((36, 64, 3), np.uint8)
    picture[:, :, 2] = 255  # red in RGB
    cv2.imwrite(str(cell / "cam3" / "frame_000002.png"), picture)
    zones, views = ZoneSession.open(cell), read_people_session(cell)
    assert zones.cameras == views.cameras and zones.frames == views.frames
    assert zones.has_images("cam3") and not zones.has_images("cam1") and set(views.media) == {"cam3"}
    np.testing.assert_array_equal(zones.image("cam3", 2), views.image("cam3", 2))
    assert zones.image("cam3", 2)[0, 0].tolist() == [255, 0, 0] and zones.image("cam3", 1) is None
    assert zones.calibration.names == views.calibration.names


def test_missing_or_empty_sessions_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        ZoneSession.open(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no keypoints"):
        ZoneSession.open(tmp_path / "empty")


def test_zone_files_round_trip_and_the_map_stays_readable_by_views(cell):
    zones, problems = read_zones(cell)
    assert problems == [] and [z.name for z in zones] == ["1", "2", "3", "4"] and zones[0].cameras == ("cam4", "cam6")
    edited = [zones[0].with_polygon(PLAN, [(0, 0), (900, 0), (900, 700)]).with_polygon("cam4", [(1, 2), (30, 2), (30, 40)]),
              *zones[1:], Zone("near door", ("cam1",))]
    write_zones(cell, edited, np.eye(3))
    assert read_zone_map(cell / "zones.json")["near door"] == ("cam1",)  # the reader `cellkit views` uses
    again, problems = read_zones(cell)
    assert problems == [] and again == edited
    assert json.loads((cell / POLYGONS).read_text())["format"] == "cellkit.zone_polygons/1"
    write_zones(cell, [])
    assert read_zones(cell) == ([], [])  # every zone deleted
    write_zones(cell, edited)
    (cell / POLYGONS).write_text("{broken")
    zones, problems = read_zones(cell)
    assert len(zones) == 5 and "not valid JSON" in problems[0]


def test_the_export_is_the_labels_csv_views_train_reads(tmp_path):
    labels = {(0, "alice"): "1", (0, "bob"): "1", (1, "alice"): "2", (1, "bob"): "3", (2, "bob"): "2",
              (3, "alice"): "gone"}
    users = {0: "u1", 1: "u1", 2: "u2"}.get
    rows, ties = export_rows(labels, ["1", "2", "3"], lambda f: users(f, "unknown"))
    assert rows == [(0, "u1", "1", "alice|bob"), (2, "u2", "2", "bob")] and ties == 1
    rows_a, _ = export_rows(labels, ["1", "2", "3"], lambda f: "u", annotator="alice")
    assert rows_a == [(0, "u", "1", "alice"), (1, "u", "2", "alice")]
    path = write_labels_csv(tmp_path / "zone_labels.csv", rows)
    assert read_labels(path) == {0: ("u1", "1"), 2: ("u2", "2")}
    assert labels_csv([]).splitlines() == ["frame,user,zone,annotator"]
