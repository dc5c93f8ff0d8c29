"""FrameLabeler without a browser: keys label, step, carry forward and undo; every label is in the store."""

from __future__ import annotations

import pytest
from people_sessions import people_session

from cellkit.core.people.labeling.zones import Zone
from cellkit.io.people.label_store import LabelStore, StoreError
from cellkit.io.people.zone_session import ZoneSession
from cellkit.io.people.zones_file import read_zones
from cellkit.widgets.people.zones.frame_labeler import FrameLabeler


@pytest.fixture
def parts(tmp_path):
    root = people_session(tmp_path / "cell")
    store = LabelStore.for_session(root, block=5)
    zones, _ = read_zones(root)
    yield ZoneSession.open(root), store, zones
    store.close()


def labeler(parts, name="alice", **options) -> FrameLabeler:
    session, store, zones = parts
    return FrameLabeler(session=session, store=store, annotator=name, zones=zones, frame=0, **options)


def test_keys_label_commit_and_move_on_to_the_next_frame_handed_out(parts):
    w = labeler(parts)
    store = parts[1]
    assert w.press("2") == "frame 0 → zone 2 ✓ saved"
    assert store.labels("alice") == {0: "2"} and w.labels == {0: "2"}
    assert w.frame == store.join("alice")  # the place a reload comes back to
    for key in "1134":
        w.press(key)
    assert store.labels("alice") == w.labels and len(w.labels) == 5
    assert w.frame == 5  # the block 0-4 is done: the next block starts at 5
    assert "recorded: user1" in w._status.object and "anyone" in w._status.object


def test_arrows_step_space_carries_forward_and_undo_goes_back(parts):
    w = labeler(parts)
    w.press("3")                         # frame 0 -> 3, on to frame 1
    w.press("ArrowLeft")
    assert w.frame == 0
    w.press("ArrowRight", ["shift"])
    assert w.frame == 10
    w.go(1)
    w.press(" ")                         # frame 1 gets frame 0's zone
    assert w.labels == {0: "3", 1: "3"}
    w.press("z")
    assert w.labels == {0: "3"} and w.frame == 1
    w.press("Backspace")
    assert w.labels == {} and w.frame == 0
    assert w.press("z") == "nothing to undo"
    assert "only 4 zones" in w.press("7")
    w.go(5)
    assert "no label of yours" in w.press(" ")


def test_a_failed_write_is_never_shown_as_saved(parts, monkeypatch):
    w = labeler(parts)

    def broken(*args, **kwargs):
        raise StoreError("sqlite:///x: the write did not happen (disk I/O error)")

    monkeypatch.setattr(parts[1], "record_label", broken)
    status = w.press("1")
    assert "NOT saved" in status and w.labels == {} and "✓ saved" not in w._status.object


def test_names_are_escaped_and_frames_held_by_others_are_said(parts):
    session, store, _ = parts
    zones = [Zone("<img src=x onerror=alert(1)>", ("cam1",)), Zone("2")]
    store.claim("<b>bob</b>", list(session.frames))  # bob holds frames 0-4
    w = FrameLabeler(session=session, store=store, annotator="alice", zones=zones, frame=0, advance=False)
    w.press("1")
    text = w._status.object + w._legend.object
    assert "<img" not in text and "&lt;img src=x" in text
    assert "<b>bob</b>" not in text and "&lt;b&gt;bob&lt;/b&gt; is also on this frame" in text


def test_tiles_show_every_camera_and_mark_the_labelled_zone_s_views(parts):
    w = labeler(parts, advance=False)
    w.press("1")  # zone 1 -> cam4, cam6
    tiles = w._grid.tiles
    assert [t["label"].split(" ")[0] for t in tiles] == list(parts[0].cameras)
    assert [t["status"] for t in tiles] == ["", "", "", "kept", "", "kept"]
    assert all(t["src"].startswith("data:image/jpeg;base64,") for t in tiles)


def test_a_camera_with_images_shows_its_picture_with_the_zones_outlined(parts, tmp_path):
    import base64

    import cv2
    import numpy as np

    session, store, zones = parts
    folder = session.root / "images" / "cam2"
    folder.mkdir(parents=True)
    cv2.imwrite(str(folder / "000000.jpg"), np.full((720, 1280, 3), 230, np.uint8))  # a bright picture
    from cellkit.io.people.zone_session import ZoneSession

    with_images = ZoneSession.open(session.root)
    zones = [zones[0].with_polygon("cam2", [(100, 100), (600, 100), (600, 500)]), *zones[1:]]
    w = FrameLabeler(session=with_images, store=store, annotator="alice", zones=zones, frame=0)

    def mean_level(tile: dict) -> float:
        data = np.frombuffer(base64.b64decode(tile["src"].split(",", 1)[1]), np.uint8)
        return float(cv2.imdecode(data, cv2.IMREAD_GRAYSCALE).mean())

    tiles = w._grid.tiles
    assert mean_level(tiles[1]) > 150 > mean_level(tiles[0])  # cam2's picture; cam1 an empty canvas
