"""The zones app's team features without a browser: Space after an auto-advance skip, presses sent again
after a lost connection done once, the coordinator's 'Labels per frame', the overview of who labelled what."""

from __future__ import annotations

import pytest
from people_sessions import people_session

from cellkit.io.people.label_store import LabelStore
from cellkit.io.people.zone_session import ZoneSession
from cellkit.io.people.zones_file import read_zones
from cellkit.widgets.people.zones.frame_labeler import FrameLabeler
from cellkit.widgets.people.zones.label_keys import LabelKeys
from cellkit.widgets.people.zones.label_overview import LabelOverview
from cellkit.widgets.people.zones.zone_annotator import ZoneAnnotator


@pytest.fixture
def parts(tmp_path):
    root = people_session(tmp_path / "cell")  # 24 frames
    store = LabelStore.for_session(root, block=5)
    zones, _ = read_zones(root)
    yield ZoneSession.open(root), store, zones
    store.close()


def labeler(parts, name="alice") -> FrameLabeler:
    session, store, zones = parts
    frame = store.claim(name, list(session.frames))
    return FrameLabeler(session=session, store=store, annotator=name, zones=zones, frame=frame)


def test_space_after_an_auto_advance_skip_carries_the_frame_labelled_last(parts):
    session, store, _ = parts
    w = labeler(parts)
    assert store.claim("bob", list(session.frames)) == 5  # bob holds 5-9
    for key in "12343":
        w.press(key)
    assert w.frame == 10  # skipped bob's frames
    assert w.press(" ") == "frame 10 → zone 3 ✓ saved (as frame 4)"
    assert store.labels("alice")[10] == "3" and w.frame == 11
    assert w.press(" ") == "frame 11 → zone 3 ✓ saved"  # the frame just before: no note


def test_a_press_sent_again_is_done_once(parts):
    session, store, _ = parts
    w = labeler(parts)
    assert w.press("2", press_id="pg-1") == "frame 0 → zone 2 ✓ saved"
    assert w.press("3", press_id="pg-2") == "frame 1 → zone 3 ✓ saved"
    # the page lost its connection before the acknowledgements came: a new page sends both again
    again = labeler(parts)
    assert again.frame == 2
    assert again.press("2", press_id="pg-1", replayed=True) == "frame 0 → zone 2 ✓ saved (before the connection was lost)"
    assert again.press("3", press_id="pg-2", replayed=True).startswith("frame 1 → zone 3 ✓ saved")
    assert again.frame == 2 and store.labels("alice") == {0: "2", 1: "3"}
    # a press that never got to be committed is done when it comes again
    assert again.press("4", press_id="pg-3", replayed=True) == "frame 2 → zone 4 ✓ saved"
    assert again.press("z", press_id="pg-4", replayed=True).startswith("undone: frame 2")
    assert again.press("z", press_id="pg-4", replayed=True).endswith("(before the connection was lost)")
    assert store.labels("alice") == {0: "2", 1: "3"}  # undone once, not twice


def test_label_keys_take_the_press_id_and_keep_it_on_the_server():
    keys = LabelKeys(keys=["1"], owner="alice")
    keys._handle_msg({"key": "1", "seq": 3, "modifiers": [], "press": "abc-1", "replay": True})
    assert (keys.press, keys.replayed, keys.seq, keys.presses) == ("abc-1", True, 3, 1)
    keys._handle_msg({"key": "1", "seq": 4, "modifiers": [], "replay": True})  # no id: nothing to look up
    assert (keys.press, keys.replayed) == ("", False)
    synced = set(keys.get_root().data.properties())
    assert {"acked", "status", "owner", "frame"} <= synced and not synced & {"press", "replayed", "key", "seq"}


def test_only_a_coordinator_changes_the_labels_per_frame(parts):
    session, store, _ = parts
    dan = ZoneAnnotator(session=session, store=store, annotator="dan", poll_ms=0, coordinators=["cat"])
    cat = ZoneAnnotator(session=session, store=store, annotator="cat", poll_ms=0, coordinators=["cat"],
                        signed_in=True)
    assert dan._overlap.disabled and not cat._overlap.disabled
    assert "set by the coordinator (cat)" in dan._overlap_note.object and "(signed in)" in cat._layout[0][0].object
    dan._overlap.value = 3  # what a crafted message could do to a disabled widget
    assert store.overlap == 1 and dan._overlap.value == 1
    cat._overlap.value = 2
    assert store.overlap == 2
    assert dan.poll() and dan._overlap.value == 2
    nobody = ZoneAnnotator(session=session, store=store, annotator="eve", poll_ms=0)
    assert nobody._overlap.disabled and "--coordinator" in nobody._overlap_note.object


def test_the_overview_says_who_labelled_which_frames(parts):
    session, store, _ = parts
    for f in (0, 1, 2, 7):
        store.record_label("alice", f, "1")
    for f in (1, 2):
        store.record_label("<b>bob</b>", f, "2")
    view = LabelOverview(store=store, frames=list(session.frames), annotator="alice", overlap=2)
    view.refresh()
    text = view._table.object
    assert "<b>2</b> of 24 frames have 2 labels" in text and "<b>2</b> have fewer" in text and "<b>20</b> have none" in text
    assert "data-annotator='alice'" in text and "0–2, 7" in text and "(you)" in text
    assert "&lt;b&gt;bob&lt;/b&gt;" in text and "<b>bob</b>" not in text and "1–2" in text
