"""The label store for a team, on SQLite and on a real PostgreSQL server: key presses recorded with what they
committed (so a press sent again after a lost connection is not done twice), and raising the number of labels
per frame handing the frames labelled fewer times to the others."""

from __future__ import annotations

from cellkit.io.people.label_store import LabelStore, Press

FRAMES = list(range(0, 40))


def open_store(database, **options) -> LabelStore:
    url, session = database
    return LabelStore(url, session, **options)


def test_each_press_is_committed_with_its_outcome(database):
    store = open_store(database, block=3)
    assert store.committed("p-1") is None
    ack = store.record_label("alice", 0, "2", frames=FRAMES, press="p-1")  # a new block: its place set after
    assert store.committed("p-1") == Press("p-1", "alice", "label", 0, "2", None, ack.next_frame, ack.revision)
    store.record_label("alice", 1, "2", frames=FRAMES, press="p-2")
    last = store.record_label("alice", 2, "3", frames=FRAMES, press="p-3")
    assert last.next_frame == 3 and store.committed("p-3").place == 3 and store.join("alice") == 3
    store.record_label("alice", 2, "4", frames=FRAMES, press="p-4")
    assert store.committed("p-4").previous == "3"
    undone = store.undo("alice", press="p-5")
    assert store.committed("p-5") == Press("p-5", "alice", "undo", 2, "3", "4", 2, undone.revision)
    store.move("alice", 9, press="p-6")
    assert (store.committed("p-6").action, store.committed("p-6").place) == ("move", 9)
    assert store.claim("alice", FRAMES, after=9, press="p-7") == store.committed("p-7").place == 3
    for _ in range(4):
        store.undo("alice")
    assert store.undo("alice", press="p-8") is None
    assert (store.committed("p-8").action, store.committed("p-8").frame) == ("undo", None)
    store.record_label("alice", 20, "1")  # without a press id: nothing recorded
    assert store.committed("") is None
    assert open_store(database).committed("p-1").zone == "2"  # another connection (a restarted server) sees it


def test_a_press_id_is_kept_per_session(database):
    url, session = database
    one, two = LabelStore(url, session), LabelStore(url, session + "-b")
    one.record_label("alice", 0, "1", press="same")
    assert two.committed("same") is None
    two.record_label("alice", 5, "2", press="same")
    assert (one.committed("same").frame, two.committed("same").frame) == (0, 5)


def test_raising_the_labels_per_frame_hands_frames_labelled_once_to_the_others(database):
    store = open_store(database, block=5)
    assert store.claim("alice", FRAMES) == 0 and store.claim("bob", FRAMES) == 5
    for f in range(3):
        store.record_label("alice", f, "1", frames=FRAMES)
    store.record_label("bob", 5, "2", frames=FRAMES)
    assert store.set_overlap(2) == 2 + 4  # alice's 3, 4 and bob's 6-9 go back
    assert store.holders() == {}
    # bob labels the frame he is on; his next frames are the ones alice labelled, then the rest of her block
    nxt = [store.record_label("bob", f, "2", frames=FRAMES).next_frame for f in (6, 0, 1, 2)]
    assert nxt == [0, 1, 2, 3]
    # alice's next: the frames bob labelled that she has not (5 and 6), before any new frame
    assert store.record_label("alice", 3, "1", frames=FRAMES).next_frame == 5
    assert store.set_overlap(2) == 0 and store.set_overlap(1) == 0  # the same or lower: leases stay
    assert store.holders()


def test_a_frame_with_enough_labels_is_not_handed_out_again(database):
    store = open_store(database, block=4)
    for who in ("alice", "bob"):
        store.record_label(who, 0, "1")
    store.record_label("alice", 1, "1")
    store.set_overlap(2)
    assert store.claim("carol", FRAMES, after=10) == 1  # frame 1 is short of a label; frame 0 has two
    assert store.claim("dave", FRAMES, after=10) == 10  # frame 1 is held by carol: dave starts at his place
