"""FrameCurator driven through its public params and methods (no browser)."""

from __future__ import annotations

import base64

import cv2
import numpy as np

from cellkit.widgets.calib.frame_curator import FrameCurator


def _decode(url: str) -> np.ndarray:
    data = base64.b64decode(url.split(",", 1)[1])
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)


def _tiles(curator):
    return curator.__panel__().objects[-1].tiles


def test_grid_shows_rows_of_sets_by_cameras_and_steps(rig, gray_images):
    cur = FrameCurator(observations=rig.observations, images=gray_images, rows=2, thumb_width=160)
    tiles = _tiles(cur)
    assert [t["key"] for t in tiles] == [[s, c] for s in (0, 1) for c in ("C1", "C2", "C3")]
    assert tiles[0]["selected"] and sum(t["selected"] for t in tiles) == 1
    img = _decode(tiles[3]["src"])
    assert img.shape[1] == 160
    # set 1 is brighter than set 0 (the loader encodes the set in the grey level); corners drawn in green
    assert np.median(img) > np.median(_decode(tiles[0]["src"]))
    assert tiles[5]["status"] == "none"  # C3 did not see set 1
    cur.step(1)
    cur.step(1)
    assert cur.set_index == 2
    assert [t["key"][0] for t in _tiles(cur)] == [2, 2, 2, 3, 3, 3]  # the selected set on top
    cur.step(99)
    assert cur.set_index == 4
    cur.step(-99)
    assert cur.set_index == 0


def test_reject_and_keep_replace_the_decisions_param(rig, gray_images):
    cur = FrameCurator(observations=rig.observations, images=gray_images)
    seen = []
    cur.param.watch(lambda e: seen.append(e.new), "decisions")
    cur.reason = "blurry"
    cur.reject_set()
    cur.camera = "C2"
    cur.set_index = 3
    cur.reject_view(reason="glare")
    cur.keep_view(camera="C1")
    assert len(seen) == 3
    d = cur.decisions
    assert d.rejected_sets == {0: "blurry"}
    assert d.rejected_views == {("C2", 3): "glare"}
    assert ("C1", 3) in d.kept_views
    statuses = {tuple(t["key"]): t["status"] for t in _tiles(cur)}
    assert statuses[(3, "C2")] == "rejected" and statuses[(3, "C1")] == "kept"


def test_keyboard_and_clicks_from_the_browser(rig, gray_images):
    cur = FrameCurator(observations=rig.observations, images=gray_images)
    cur._on_grid_event({"kind": "click", "key": [2, "C3"]})
    assert (cur.set_index, cur.camera) == (2, "C3")
    cur._on_grid_event({"kind": "key", "key": "ArrowDown", "shift": False})
    cur._on_grid_event({"kind": "key", "key": "ArrowRight", "shift": False})
    assert (cur.set_index, cur.camera) == (3, "C1")
    cur._on_grid_event({"kind": "key", "key": "r", "shift": False})
    cur._on_grid_event({"kind": "key", "key": "R", "shift": True})
    assert cur.decisions.view_rejected("C1", 3) and 3 in cur.decisions.rejected_sets


def test_filters_and_sorting_change_the_order(rig, gray_images):
    cur = FrameCurator(observations=rig.observations, images=gray_images, quality=rig.quality)
    assert cur.order == [0, 1, 2, 3, 4]
    cur.param.update(filter_camera="C3", show="not detected")
    assert cur.order == [1]
    cur.param.update(filter_camera="", show="all", sort_by="sharpness")
    assert cur.order == [4, 3, 2, 1, 0]  # sharpness grows with the set index in the fixture
    cur.reject_set(1, reason="x")
    cur.show = "rejected"
    assert cur.order == [1]
    cur.show = "undecided"
    assert 1 not in cur.order


def test_a_view_that_cannot_be_loaded_is_flagged_and_the_rest_still_shows(rig, gray_images):
    def loader(cam, s):
        if (cam, s) == ("C2", 0):
            raise OSError("C2/0.png: truncated PNG")
        return gray_images(cam, s)

    cur = FrameCurator(observations=rig.observations, images=loader)
    assert "truncated" in cur.flags[("C2", 0)]
    tiles = {tuple(t["key"]): t for t in _tiles(cur)}
    assert tiles[(0, "C2")]["status"] == "flagged"
    assert tiles[(0, "C1")]["status"] == ""
    cur.step(1)
    assert cur.set_index == 1


def test_views_calibration_leaves_out_say_why(rig):
    """Issue 12: the sets left out as moving or redundant read 'no board' like the ones never seen."""
    obs = rig.observations
    cur = FrameCurator(observations=obs, rows=2, thumb_width=96)
    labels = {tuple(t["key"]): t["label"] for t in _tiles(cur)}
    assert labels[(1, "C3")].endswith("no board")  # C3 did not see set 1
    cur.unused = {("C3", 1): "board moving"}
    tiles = {tuple(t["key"]): t for t in _tiles(cur)}
    assert tiles[(1, "C3")]["label"] == "C3 · set 1 · unused: board moving" and tiles[(1, "C3")]["status"] == "none"
    assert tiles[(0, "C3")]["label"] == labels[(0, "C3")]


def test_views_detection_missed_say_why(rig):
    """A capture without a found board says whether no board was found or a grid was refused, and why."""
    cur = FrameCurator(observations=rig.observations, rows=2, thumb_width=96)
    why = "a grid was found (small pass) but refused: the squares between the corners found do not alternate"
    cur.missed = {("C3", 1): why}
    tile = {tuple(t["key"]): t for t in _tiles(cur)}[(1, "C3")]
    assert tile["label"] == "C3 · set 1 · grid refused" and tile["title"] == why and tile["status"] == "none"


def test_a_missing_capture_says_missing_and_the_camera_filter_names_any_camera(rig):
    """Issue 19: a set without a capture of a camera read 'no board'; the 'of camera' filter showed a blank."""
    cur = FrameCurator(observations=rig.observations, rows=2, thumb_width=96,
                       missing={("C3", 1): "no C3 capture within 60 ms of set 1"})
    tile = {tuple(t["key"]): t for t in _tiles(cur)}[(1, "C3")]
    assert tile["label"] == "C3 · set 1 · missing" and tile["title"] == "no C3 capture within 60 ms of set 1"
    select = cur.__panel__().objects[1].objects[1]
    assert select.name == "of camera" and select.options == {"any camera": "", "C1": "C1", "C2": "C2", "C3": "C3"}
    assert select.value == ""
