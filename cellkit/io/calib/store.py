"""The decision store: every curation decision of a session, in ``SESSION/.cellkit/cellkit.db``.

SQLite in WAL mode; each decision is one short ``BEGIN IMMEDIATE`` transaction on a fresh connection, so
two browser tabs, two server threads or two processes can write the same session at once and each
sees the other's decisions on its next read (`DecisionStore.revision` tells when to re-read).
"""

from __future__ import annotations

import json
import sqlite3
import time
from contextlib import closing, contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Iterator

import numpy as np

from cellkit.core.errors import InputError
from cellkit.core.calib.observations import Observations

DB_NAME = "cellkit.db"
SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS set_decisions (
    set_index INTEGER PRIMARY KEY, kept INTEGER NOT NULL, reason TEXT NOT NULL, time REAL NOT NULL);
CREATE TABLE IF NOT EXISTS view_decisions (
    camera TEXT NOT NULL, set_index INTEGER NOT NULL, kept INTEGER NOT NULL, reason TEXT NOT NULL,
    time REAL NOT NULL, PRIMARY KEY (camera, set_index));
CREATE TABLE IF NOT EXISTS dropped_corners (
    camera TEXT NOT NULL, set_index INTEGER NOT NULL, corner INTEGER NOT NULL, time REAL NOT NULL,
    PRIMARY KEY (camera, set_index, corner));
CREATE TABLE IF NOT EXISTS disabled_edges (
    a TEXT NOT NULL, b TEXT NOT NULL, time REAL NOT NULL, PRIMARY KEY (a, b));
CREATE TABLE IF NOT EXISTS calibration_runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT, time REAL NOT NULL, method TEXT NOT NULL, rms_px REAL,
    metrics TEXT NOT NULL);
INSERT OR IGNORE INTO meta (key, value) VALUES ('schema', '1'), ('revision', '0');
"""


def edge(a: str, b: str) -> tuple[str, str]:
    """The canonical (sorted) form of an undirected camera pair."""
    return (a, b) if a <= b else (b, a)


@dataclass(frozen=True)
class Decisions:
    """A snapshot of every decision made on a session (what the widgets show and edit).

    Parameters
    ----------
    rejected_sets : dict of int -> str
        Synchronised set index -> reason it was rejected.
    rejected_views : dict of (str, int) -> str
        (camera, set index) -> reason that one view was rejected.
    kept_sets, kept_views : frozenset
        Sets / views explicitly marked as kept (a kept mark overrides nothing; it records a review).
    dropped_corners : frozenset of (str, int, int)
        (camera, set index, corner index) removed from the observations.
    disabled_edges : frozenset of (str, str)
        Camera pairs (sorted names) the pair graph must not use.
    reference : str or None
        The camera pinned as the world frame, None for the session's default.
    """

    rejected_sets: dict = field(default_factory=dict)
    rejected_views: dict = field(default_factory=dict)
    kept_sets: frozenset = frozenset()
    kept_views: frozenset = frozenset()
    dropped_corners: frozenset = frozenset()
    disabled_edges: frozenset = frozenset()
    reference: str | None = None

    def view_rejected(self, camera: str, set_index: int) -> bool:
        """True when the view or its whole set was rejected."""
        return set_index in self.rejected_sets or (camera, set_index) in self.rejected_views

    # Pure edits: each returns a new snapshot (widgets replace their `decisions` param with it).
    def with_set(self, set_index: int, kept: bool, reason: str = "") -> "Decisions":
        """Mark a whole synchronised set kept or rejected."""
        rejected = {k: v for k, v in self.rejected_sets.items() if k != set_index}
        kept_sets = self.kept_sets - {set_index}
        if kept:
            kept_sets = kept_sets | {set_index}
        else:
            rejected[set_index] = reason
        return replace(self, rejected_sets=rejected, kept_sets=kept_sets)

    def with_view(self, camera: str, set_index: int, kept: bool, reason: str = "") -> "Decisions":
        """Mark one view kept or rejected."""
        key = (camera, set_index)
        rejected = {k: v for k, v in self.rejected_views.items() if k != key}
        kept_views = self.kept_views - {key}
        if kept:
            kept_views = kept_views | {key}
        else:
            rejected[key] = reason
        return replace(self, rejected_views=rejected, kept_views=kept_views)

    def with_corner(self, camera: str, set_index: int, corner: int, dropped: bool = True) -> "Decisions":
        """Drop (or restore) one corner of one view."""
        key = (camera, set_index, int(corner))
        corners = self.dropped_corners | {key} if dropped else self.dropped_corners - {key}
        return replace(self, dropped_corners=corners)

    def with_edge(self, a: str, b: str, enabled: bool) -> "Decisions":
        """Enable or disable the camera pair (a, b)."""
        key = edge(a, b)
        edges = self.disabled_edges - {key} if enabled else self.disabled_edges | {key}
        return replace(self, disabled_edges=edges)

    def apply(self, observations: Observations) -> Observations:
        """Observations with rejected sets and views and dropped corners set to NaN (input unchanged).

        Returns
        -------
        Observations
            Same shapes, corners (C, S, P, 2) with NaN where a decision removed data.
        """
        corners = observations.corners.copy()
        n_sets = corners.shape[1]
        sets = [s for s in self.rejected_sets if 0 <= s < n_sets]
        corners[:, sets] = np.nan
        for cam, s in self.rejected_views:
            if cam in observations.cameras and 0 <= s < n_sets:
                corners[observations.index(cam), s] = np.nan
        for cam, s, p in self.dropped_corners:
            if cam in observations.cameras and 0 <= s < n_sets and 0 <= p < corners.shape[2]:
                corners[observations.index(cam), s, p] = np.nan
        return replace(observations, corners=corners)


class DecisionStore:
    """The SQLite file holding a session's decisions and calibration runs.

    Parameters
    ----------
    path : path-like
        The database file; its folder is created. Use `DecisionStore.for_session` for the usual place.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with closing(self._connect()) as con:
                con.execute("PRAGMA journal_mode=WAL")
                con.executescript(_SCHEMA)
        except sqlite3.DatabaseError as exc:
            raise InputError(f"{self.path}: not a usable cellkit decision store ({exc})") from None

    @classmethod
    def for_session(cls, root: str | Path) -> "DecisionStore":
        """The store of session folder ``root``: ``root/.cellkit/cellkit.db``."""
        return cls(Path(root) / ".cellkit" / DB_NAME)

    def _connect(self) -> sqlite3.Connection:
        # isolation_level=None: we issue BEGIN ourselves; the timeout waits out another writer's lock.
        con = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
        con.execute("PRAGMA busy_timeout=30000")
        con.execute("PRAGMA synchronous=NORMAL")
        return con

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        with closing(self._connect()) as con:
            con.execute("BEGIN IMMEDIATE")
            try:
                yield con
                con.execute("UPDATE meta SET value = CAST(value AS INTEGER) + 1 WHERE key = 'revision'")
                con.execute("COMMIT")
            except BaseException:
                con.execute("ROLLBACK")
                raise

    # ---- single decisions (one transaction each) ----
    def record_set(self, set_index: int, kept: bool, reason: str = "") -> None:
        """Keep or reject synchronised set ``set_index`` with a reason."""
        with self._write() as con:
            con.execute(
                "INSERT OR REPLACE INTO set_decisions VALUES (?, ?, ?, ?)",
                (int(set_index), int(bool(kept)), str(reason), time.time()),
            )

    def record_view(self, camera: str, set_index: int, kept: bool, reason: str = "") -> None:
        """Keep or reject the view of ``camera`` in set ``set_index`` with a reason."""
        with self._write() as con:
            con.execute(
                "INSERT OR REPLACE INTO view_decisions VALUES (?, ?, ?, ?, ?)",
                (str(camera), int(set_index), int(bool(kept)), str(reason), time.time()),
            )

    def record_corner(self, camera: str, set_index: int, corner: int, dropped: bool = True) -> None:
        """Drop (or restore) one corner of one view."""
        with self._write() as con:
            self._corner(con, (camera, set_index, corner), dropped)

    def record_edge(self, a: str, b: str, enabled: bool) -> None:
        """Enable or disable the camera pair (a, b) in the pair graph."""
        with self._write() as con:
            self._edge(con, edge(a, b), enabled)

    def record_reference(self, camera: str | None) -> None:
        """Pin ``camera`` as the reference (world) camera; None returns to the session default."""
        with self._write() as con:
            self._reference(con, camera)

    def record_run(self, method: str, metrics: dict) -> int:
        """Append one calibration run; returns its id. ``metrics`` must be JSON-serialisable
        (numpy scalars and arrays are converted)."""
        text = json.dumps(metrics, default=_jsonable, sort_keys=True)
        rms = metrics.get("rms_px")
        with self._write() as con:
            cur = con.execute(
                "INSERT INTO calibration_runs (time, method, rms_px, metrics) VALUES (?, ?, ?, ?)",
                (time.time(), str(method), None if rms is None else float(rms), text),
            )
            return int(cur.lastrowid)

    @staticmethod
    def _corner(con, key, dropped: bool) -> None:
        cam, s, p = key
        if dropped:
            con.execute("INSERT OR REPLACE INTO dropped_corners VALUES (?, ?, ?, ?)", (cam, int(s), int(p), time.time()))
        else:
            con.execute("DELETE FROM dropped_corners WHERE camera=? AND set_index=? AND corner=?", (cam, int(s), int(p)))

    @staticmethod
    def _edge(con, key, enabled: bool) -> None:
        if enabled:
            con.execute("DELETE FROM disabled_edges WHERE a=? AND b=?", key)
        else:
            con.execute("INSERT OR REPLACE INTO disabled_edges VALUES (?, ?, ?)", (*key, time.time()))

    @staticmethod
    def _reference(con, camera) -> None:
        if camera is None:
            con.execute("DELETE FROM meta WHERE key='reference'")
        else:
            con.execute("INSERT OR REPLACE INTO meta VALUES ('reference', ?)", (str(camera),))

    # ---- a whole edit (what a widget produced) in one transaction ----
    def save(self, new: Decisions, old: Decisions) -> int:
        """Write the difference between two snapshots in one transaction; returns the number of changes.

        A bulk action in a widget (reject all blurry views) becomes one transaction; the rows of
        decisions another tab made meanwhile are untouched unless this edit changed the same row.
        """
        ops = []
        for s in set(new.rejected_sets) | set(old.rejected_sets) | new.kept_sets | old.kept_sets:
            state = _set_state(new, s)
            if state != _set_state(old, s):
                ops.append(("set", int(s), state))
        for cam, s in set(new.rejected_views) | set(old.rejected_views) | new.kept_views | old.kept_views:
            state = _view_state(new, (cam, s))
            if state != _view_state(old, (cam, s)):
                ops.append(("view", (cam, int(s)), state))
        ops += [("corner", key, key in new.dropped_corners) for key in new.dropped_corners ^ old.dropped_corners]
        ops += [("edge", key, key not in new.disabled_edges) for key in new.disabled_edges ^ old.disabled_edges]
        if new.reference != old.reference:
            ops.append(("reference", None, new.reference))
        if not ops:
            return 0
        now = time.time()
        with self._write() as con:
            for kind, key, state in ops:
                if kind == "set" and state is None:
                    con.execute("DELETE FROM set_decisions WHERE set_index=?", (key,))
                elif kind == "set":
                    con.execute("INSERT OR REPLACE INTO set_decisions VALUES (?, ?, ?, ?)", (key, *state, now))
                elif kind == "view" and state is None:
                    con.execute("DELETE FROM view_decisions WHERE camera=? AND set_index=?", key)
                elif kind == "view":
                    con.execute("INSERT OR REPLACE INTO view_decisions VALUES (?, ?, ?, ?, ?)", (*key, *state, now))
                elif kind == "corner":
                    self._corner(con, key, state)
                elif kind == "edge":
                    self._edge(con, key, state)
                else:
                    self._reference(con, state)
        return len(ops)

    # ---- reading ----
    @property
    def revision(self) -> int:
        """A counter bumped by every committed write, from any connection or process."""
        with closing(self._connect()) as con:
            return int(con.execute("SELECT value FROM meta WHERE key='revision'").fetchone()[0])

    def decisions(self) -> Decisions:
        """The current snapshot of every decision."""
        with closing(self._connect()) as con:
            con.execute("BEGIN")  # one consistent read across the tables
            sets = con.execute("SELECT set_index, kept, reason FROM set_decisions").fetchall()
            views = con.execute("SELECT camera, set_index, kept, reason FROM view_decisions").fetchall()
            corners = con.execute("SELECT camera, set_index, corner FROM dropped_corners").fetchall()
            edges = con.execute("SELECT a, b FROM disabled_edges").fetchall()
            ref = con.execute("SELECT value FROM meta WHERE key='reference'").fetchone()
            con.execute("COMMIT")
        return Decisions(
            rejected_sets={s: r for s, k, r in sets if not k},
            rejected_views={(c, s): r for c, s, k, r in views if not k},
            kept_sets=frozenset(s for s, k, _ in sets if k),
            kept_views=frozenset((c, s) for c, s, k, _ in views if k),
            dropped_corners=frozenset((c, s, p) for c, s, p in corners),
            disabled_edges=frozenset((a, b) for a, b in edges),
            reference=None if ref is None else ref[0],
        )

    def decision_times(self) -> dict:
        """When each set and view decision was made: {("set", s) | ("view", cam, s): unix time, s}."""
        with closing(self._connect()) as con:
            out = {("set", s): t for s, t in con.execute("SELECT set_index, time FROM set_decisions")}
            out.update({("view", c, s): t for c, s, t in con.execute("SELECT camera, set_index, time FROM view_decisions")})
        return out

    def runs(self) -> list[dict]:
        """Every calibration run, oldest first: {id, time, method, rms_px, metrics}."""
        with closing(self._connect()) as con:
            rows = con.execute("SELECT id, time, method, rms_px, metrics FROM calibration_runs ORDER BY id").fetchall()
        return [dict(id=i, time=t, method=m, rms_px=r, metrics=json.loads(x)) for i, t, m, r, x in rows]


def _set_state(d: Decisions, s: int):
    if s in d.rejected_sets:
        return (0, d.rejected_sets[s])
    return (1, "") if s in d.kept_sets else None


def _view_state(d: Decisions, key):
    if key in d.rejected_views:
        return (0, d.rejected_views[key])
    return (1, "") if key in d.kept_views else None


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot store {type(value).__name__} in a calibration run's metrics")
