"""The label store on SQLite and on a real PostgreSQL server: zones, labels, undo, places, leases, concurrency."""

from __future__ import annotations

import multiprocessing as mp
import sqlite3
import threading
import time

import pytest

from cellkit.core.errors import InputError
from cellkit.core.people.labeling.zones import Zone
from cellkit.io.people._label_schema import database_url
from cellkit.io.people.label_store import LabelStore
from label_workers import labeller

FRAMES = list(range(0, 60))


def open_store(database, **options) -> LabelStore:
    url, session = database
    return LabelStore(url, session, **options)


def test_default_store_is_sqlite_in_wal_mode_in_the_session_folder(tmp_path):
    store = LabelStore.for_session(tmp_path)
    store.record_label("ann", 3, "1")
    path = tmp_path / ".cellkit" / "labels.db"
    assert path.exists() and store.session == tmp_path.name and store.dialect == "sqlite"
    with sqlite3.connect(path) as con:
        assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    store.close()


def test_postgres_urls_use_psycopg():
    assert database_url("postgresql://u@h:5/db") == "postgresql+psycopg://u@h:5/db"
    assert database_url("postgres://u@h/db") == "postgresql+psycopg://u@h/db"
    assert database_url("sqlite:///x.db") == "sqlite:///x.db"


def test_bad_urls_and_unreachable_servers_are_input_errors(tmp_path, free_tcp_port):
    with pytest.raises(InputError, match="not a usable database URL"):
        LabelStore("nonsense", "s")
    with pytest.raises(InputError, match="SQLite or PostgreSQL"):
        LabelStore("mysql://u@h/db", "s")
    with pytest.raises(InputError, match="cannot open the label store"):
        LabelStore(f"postgresql://nobody:secret@127.0.0.1:{free_tcp_port}/x", "s")
    try:
        LabelStore(f"postgresql://nobody:secret@127.0.0.1:{free_tcp_port}/x", "s")
    except InputError as exc:
        assert "secret" not in str(exc)  # passwords never reach a message


@pytest.fixture
def free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_zones_round_trip_rename_carries_labels_and_delete_refuses_used_zones(database):
    store = open_store(database)
    assert store.zones() == [] and not store.zones_initialised()
    a = Zone("1", ("cam4", "cam6"), ((0.0, 0.0), (100.0, 0.0), (100.0, 50.0)), {"cam4": ((1.0, 2.0), (3.0, 4.0), (5.0, 1.0))})
    assert store.import_zones([a, Zone("2", ("cam1",))])
    assert not store.import_zones([Zone("9")])  # only once: a later empty list is on purpose
    again = open_store(database)
    assert again.zones() == [a, Zone("2", ("cam1",))] and again.zones_initialised()
    store.record_label("ann", 5, "1")
    store.save_zone(a.with_cameras(["cam4"]).__class__("near table", ("cam4",), a.plan, a.images), old_name="1")
    assert [z.name for z in again.zones()] == ["near table", "2"]
    assert again.labels("ann") == {5: "near table"}
    with pytest.raises(InputError, match="exists already"):
        store.save_zone(Zone("2"), old_name="near table")
    with pytest.raises(InputError, match="label of 1 frame"):
        store.delete_zone("near table")
    store.delete_zone("2")
    assert [z.name for z in again.zones()] == ["near table"]


def test_labels_undo_and_places_survive_a_new_store(database):
    store = open_store(database)
    assert store.join("alice") is None
    r0 = store.revision
    ack = store.record_label("alice", 4, "2")
    assert (ack.frame, ack.zone, ack.previous, ack.revision) == (4, "2", None, r0 + 1)
    ack = store.record_label("alice", 4, "3")
    assert ack.previous == "2"
    store.record_label("alice", 5, "1")
    store.record_label("bob", 4, "3")
    store.move("alice", 7)
    again = open_store(database)
    assert again.labels("alice") == {4: "3", 5: "1"}
    assert again.labels() == {(4, "alice"): "3", (5, "alice"): "1", (4, "bob"): "3"}
    assert again.join("alice") == 7  # a reload comes back here
    assert again.annotators() == ["alice", "bob"]
    undone = again.undo("alice")
    assert (undone.frame, undone.zone, undone.previous) == (5, None, "1")
    assert again.undo("alice").zone == "2"  # the second undo restores frame 4's first label
    assert store.labels("alice") == {4: "2"} and store.join("alice") == 4
    assert again.undo("alice").zone is None and again.undo("alice") is None
    assert store.labels("bob") == {4: "3"}  # undo is per annotator


def test_frames_are_handed_out_in_disjoint_blocks_unless_overlap_is_asked(database):
    store = open_store(database, block=10)
    a = store.claim("alice", FRAMES)
    b = store.claim("bob", FRAMES)
    assert (a, b) == (0, 10)
    assert store.holders()[3] == {"alice"} and store.holders()[12] == {"bob"}
    # labelling walks alice through her block, then on to the first free block
    nxt = None
    for f in range(10):
        nxt = store.record_label("alice", f, "1", frames=FRAMES).next_frame
    assert nxt == 20
    store.set_overlap(2)
    assert store.overlap == 2
    assert store.claim("carol", FRAMES) == 0  # frame 0 has one label: a second annotator may take it
    with pytest.raises(InputError):
        store.set_overlap(0)


def test_the_next_block_is_found_past_the_frames_just_ahead(database):
    # the hand-out reads 4 blocks' worth of frames ahead of the annotator's place first, then the session
    store = open_store(database, block=5)
    for f in range(18):
        store.record_label("other", f, "1")
    assert store.claim("me", FRAMES, after=0) == 18  # open run 18, 19 reaches the window's end: not cut short
    assert sorted(f for f, who in store.holders().items() if "me" in who) == [18, 19, 20, 21, 22]
    for f in range(23, 45):
        store.record_label("other", f, "2")
    nxt = [store.record_label("me", f, "3", frames=FRAMES).next_frame for f in range(18, 23)]
    assert nxt == [19, 20, 21, 22, 45] and store.join("me") == 45  # none open in 22-41: from the whole session
    # a label without a join first: the annotator's row is made on the way, at the block handed out
    assert store.record_label("newbie", 50, "3", frames=FRAMES).next_frame == 51
    assert store.join("newbie") == 51 and store.labels("newbie") == {50: "3"}
    assert store.record_label("me", 45, "4", frames=FRAMES).previous is None
    assert store.record_label("me", 45, "1", frames=FRAMES).previous == "4"
    assert store.undo("me").zone == "4"


def test_leaving_or_going_idle_gives_frames_back(database):
    store = open_store(database, block=5, lease_s=0.3)
    assert store.claim("alice", FRAMES) == 0
    assert store.claim("bob", FRAMES) == 5
    assert store.leave("bob") == 5
    assert store.claim("carol", FRAMES) == 5  # bob's block went back
    time.sleep(0.4)  # alice idle: her block expires
    assert 0 not in store.holders()
    assert store.claim("dave", FRAMES) == 0
    store.move("dave", 0)  # activity renews dave's lease


def test_everything_labelled_hands_out_nothing(database):
    store = open_store(database, block=3)
    frames = [10, 11, 12]
    assert store.claim("a", frames) == 10
    for f in frames:
        ack = store.record_label("a", f, "1", frames=frames)
    assert ack.next_frame is None
    assert store.claim("b", frames) is None


def test_threads_writing_at_once_lose_nothing(database):
    store = open_store(database)
    errors = []

    def work(name: str) -> None:
        try:
            for f in range(15):
                store.record_label(name, f, str(1 + f % 3))
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(f"t{i}",)) for i in range(4)]
    r0 = store.revision
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert len(store.labels()) == 60 and store.revision == r0 + 60


def test_two_processes_labelling_at_once_never_get_the_same_frame(request, tmp_path):
    # one pair of processes races on SQLite and then on PostgreSQL (starting processes is the slow part)
    databases = [(f"sqlite:///{tmp_path / 'labels.db'}", "cell")]
    try:
        databases.append((request.getfixturevalue("postgres_url"), "race"))
    except pytest.skip.Exception:
        pass
    for database in databases:
        open_store(database).close()  # tables exist before the race
    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=labeller, args=(databases, name, FRAMES, barrier, queue)) for name in ("p1", "p2")]
    for p in procs:
        p.start()
    results = [queue.get(timeout=120) for _ in range(2 * len(databases))]
    for p in procs:
        p.join(30)
        assert p.exitcode == 0
    for url, session in databases:
        got = {name: frames for u, name, frames in results if u == url}
        assert set(got["p1"]).isdisjoint(got["p2"]), url
        assert sorted(got["p1"] + got["p2"]) == FRAMES, url
        with open_store((url, session)) as store:
            assert sorted(f for f, _ in store.labels()) == FRAMES
