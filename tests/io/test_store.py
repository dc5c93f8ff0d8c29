"""The SQLite decision store: round trips, snapshots, diffs and concurrent writers."""

from __future__ import annotations

import multiprocessing as mp
import sqlite3
import threading

import numpy as np
import pytest

from cellkit.core.errors import InputError
from cellkit.core.calib.observations import Observations
from cellkit.io.calib.store import DecisionStore, Decisions, edge


def test_store_lives_in_session_folder_and_uses_wal(tmp_path):
    store = DecisionStore.for_session(tmp_path)
    assert store.path == tmp_path / ".cellkit" / "cellkit.db"
    with sqlite3.connect(store.path) as con:
        assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_every_kind_of_decision_round_trips_through_a_new_store(tmp_path):
    store = DecisionStore.for_session(tmp_path)
    store.record_set(3, kept=False, reason="blurry")
    store.record_set(4, kept=True)
    store.record_view("C2", 7, kept=False, reason="occluded")
    store.record_corner("C1", 2, 5)
    store.record_edge("C3", "C1", enabled=False)
    store.record_reference("C2")
    run_id = store.record_run("ba", {"rms_px": np.float64(0.42), "per_camera_rms_px": {"C1": 0.4}, "x": np.arange(2)})

    again = DecisionStore.for_session(tmp_path).decisions()
    assert again.rejected_sets == {3: "blurry"}
    assert again.kept_sets == {4}
    assert again.rejected_views == {("C2", 7): "occluded"}
    assert again.dropped_corners == {("C1", 2, 5)}
    assert again.disabled_edges == {("C1", "C3")}
    assert again.reference == "C2"
    runs = store.runs()
    assert [r["id"] for r in runs] == [run_id]
    assert runs[0]["method"] == "ba" and runs[0]["rms_px"] == pytest.approx(0.42)
    assert runs[0]["metrics"]["x"] == [0, 1]
    times = store.decision_times()
    assert set(times) == {("set", 3), ("set", 4), ("view", "C2", 7)}


def test_undoing_decisions_removes_them(tmp_path):
    store = DecisionStore.for_session(tmp_path)
    store.record_set(1, kept=False, reason="x")
    store.record_set(1, kept=True)
    store.record_corner("C1", 0, 3)
    store.record_corner("C1", 0, 3, dropped=False)
    store.record_edge("C1", "C2", enabled=False)
    store.record_edge("C2", "C1", enabled=True)
    store.record_reference("C1")
    store.record_reference(None)
    d = store.decisions()
    assert d.rejected_sets == {} and d.kept_sets == {1}
    assert d.dropped_corners == frozenset() and d.disabled_edges == frozenset() and d.reference is None


def test_save_writes_only_the_difference_and_bumps_the_revision(tmp_path):
    store = DecisionStore.for_session(tmp_path)
    base = store.decisions()
    rev0 = store.revision
    edited = base.with_set(2, kept=False, reason="blurry").with_view("C1", 5, kept=False, reason="glare")
    edited = edited.with_corner("C2", 1, 9).with_edge("C2", "C1", enabled=False)
    edited = edited.with_view("C3", 5, kept=True)
    assert store.save(edited, base) == 5
    assert store.revision == rev0 + 1  # one transaction for the whole edit
    assert store.decisions() == edited
    assert store.save(edited, edited) == 0
    assert store.revision == rev0 + 1
    # A decision made elsewhere meanwhile survives an unrelated save.
    store.record_set(9, kept=False, reason="other tab")
    store.save(edited.with_set(2, kept=True), edited)
    d = store.decisions()
    assert d.rejected_sets == {9: "other tab"} and 2 in d.kept_sets


def test_decisions_apply_masks_observations_without_touching_the_input():
    corners = np.arange(2 * 3 * 4 * 2, dtype=float).reshape(2, 3, 4, 2)
    obs = Observations(("C1", "C2"), ((640, 480),) * 2, corners, np.arange(3.0))
    d = Decisions().with_set(0, kept=False).with_view("C2", 1, kept=False).with_corner("C1", 2, 3)
    out = d.apply(obs)
    assert np.isfinite(obs.corners).all()
    seen = np.isfinite(out.corners).all(axis=-1)
    expected = np.ones((2, 3, 4), bool)
    expected[:, 0] = False
    expected[1, 1] = False
    expected[0, 2, 3] = False
    np.testing.assert_array_equal(seen, expected)
    assert d.view_rejected("C1", 0) and d.view_rejected("C2", 1) and not d.view_rejected("C1", 1)


def test_edge_is_canonical():
    assert edge("b", "a") == ("a", "b") == edge("a", "b")


def test_a_file_that_is_not_sqlite_is_refused_with_its_name(tmp_path):
    bad = tmp_path / ".cellkit" / "cellkit.db"
    bad.parent.mkdir()
    bad.write_bytes(b"this is not a database" * 100)
    with pytest.raises(InputError, match="cellkit.db"):
        DecisionStore(bad)


def _writer(path, camera, n, barrier):
    store = DecisionStore(path)
    barrier.wait()
    for i in range(n):
        store.record_view(camera, i, kept=False, reason=f"{camera}-{i}")
        if i % 5 == 0:
            store.record_corner(camera, i, i % 28)


def test_two_processes_writing_at_once_lose_nothing(tmp_path):
    path = tmp_path / ".cellkit" / "cellkit.db"
    DecisionStore(path)
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(2)
    n = 60
    procs = [ctx.Process(target=_writer, args=(path, cam, n, barrier)) for cam in ("C1", "C2")]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    d = DecisionStore(path).decisions()
    assert len(d.rejected_views) == 2 * n
    assert d.rejected_views[("C2", 17)] == "C2-17"
    assert len(d.dropped_corners) == 2 * len(range(0, n, 5))


def test_two_threads_and_a_reader_see_each_others_decisions(tmp_path):
    a = DecisionStore.for_session(tmp_path)
    b = DecisionStore.for_session(tmp_path)
    errors = []

    def work(store, cam):
        try:
            for i in range(40):
                if cam == "a" and i % 2:
                    store.record_set(i, kept=True)
                store.record_view(cam, i, kept=False, reason="t")
        except Exception as exc:  # surfaced below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(s, c)) for s, c in ((a, "a"), (b, "b"))]
    for t in threads:
        t.start()
    seen_revisions = {a.revision}
    for t in threads:
        t.join(30)
    seen_revisions.add(b.revision)
    assert not errors
    assert len(b.decisions().rejected_views) == 80
    assert len(a.decisions().kept_sets) == 20
    assert max(seen_revisions) == a.revision == 100


def test_run_arrays_round_trip_atomically_and_bad_files_name_the_problem(tmp_path):
    from types import SimpleNamespace

    from cellkit.io.calib.review import read_run_arrays, write_run_arrays

    rng = np.random.default_rng(1)
    C, S, P = 3, 4, 6
    residuals = rng.normal(size=(C, S, P, 2))
    residuals[1, 2] = np.nan
    run = SimpleNamespace(residuals=residuals, outliers=rng.random((C, S, P)) > 0.8,
                          board_R=np.tile(np.eye(3), (S, 1, 1)), board_t=rng.normal(size=(S, 3)),
                          tree=(("cam1", "cam2"), ("cam1", "cam3")))
    path = write_run_arrays(run, tmp_path / "runs" / "0001.npz")
    assert sorted(p.name for p in path.parent.iterdir()) == ["0001.npz"]  # no temporary left behind
    back = read_run_arrays(path, (C, S, P, 2))
    np.testing.assert_array_equal(back["residuals"], residuals)
    np.testing.assert_array_equal(back["outliers"], run.outliers)
    np.testing.assert_array_equal(back["board_t"], run.board_t)
    assert [tuple(e) for e in back["tree"]] == list(run.tree)
    with pytest.raises(InputError, match="residuals has shape"):
        read_run_arrays(path, (C, S + 1, P, 2))
    bad = SimpleNamespace(**{**vars(run), "board_t": object()})  # fails while writing
    with pytest.raises(TypeError):
        write_run_arrays(bad, path)
    np.testing.assert_array_equal(read_run_arrays(path, (C, S, P, 2))["residuals"], residuals)  # old file kept
    assert sorted(p.name for p in path.parent.iterdir()) == ["0001.npz"]
    path.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(InputError, match="0001.npz"):
        read_run_arrays(path, (C, S, P, 2))
    with pytest.raises(InputError, match="missing"):
        read_run_arrays(tmp_path / "nope.npz", (C, S, P, 2))
