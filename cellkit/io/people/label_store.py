"""The label store: zones, per-annotator zone labels, annotators' places and frame leases, through SQLAlchemy.

SQLite (WAL) in ``SESSION/.cellkit/labels.db`` by default; a PostgreSQL URL for a team. Several sessions
can share one database: every row carries the session's key (the session folder's name by default).

Every change is one short transaction that first bumps the session's revision counter. That row update
serialises the writers of a session (a row lock in PostgreSQL; SQLite writes with ``BEGIN IMMEDIATE``), so
handing out frames is race-free across threads, processes and machines, and a page knows when to re-read
(`LabelStore.revision`). A method returns only after its transaction committed: what it acknowledges
survives the server process being killed (SQLite: in the write-ahead log, ``synchronous=NORMAL``, which
a power cut of the machine may roll back to the last checkpoint; PostgreSQL: its default synchronous
commit, on disk).

Frames are handed out in leases: an annotator holds a block of consecutive frames until they label them,
leave (`LabelStore.leave`) or go idle (every lease expires ``lease_s`` after the holder's last action),
so two annotators are not given the same frames unless the session's ``overlap`` setting asks for more
than one label per frame. Times are the writing machine's clock (keep a team's machines in sync).
"""

from __future__ import annotations

import time
import weakref
from bisect import bisect_left
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from sqlalchemy import Table, and_, delete, insert, select, text, update
from sqlalchemy.engine import Connection
from sqlalchemy.exc import DBAPIError

from cellkit.core.errors import CellkitError, InputError
from cellkit.core.people.handout import next_block
from cellkit.io.people._label_zones import ZoneRows
from cellkit.io.people._label_schema import (ANNOTATORS, BUMP, EVENTS, INFO, LABEL_DEL, LABEL_OF, LABEL_SET, LABELS,
                                             LEASE_DROP, LEASE_RENEW, LEASES, META, PG_RECORD, REVISIONS, SETTINGS,
                                             TOUCH, driver_reason, open_engine)

DB_NAME = "labels.db"
SCHEMA_VERSION = 1
DEFAULT_LEASE_S = 120.0
DEFAULT_BLOCK = 25
AHEAD = 4  # blocks' worth of frames the hand-out reads ahead of the annotator's place first

class StoreError(CellkitError):
    """The database could not be reached or refused a read or a write (nothing was committed)."""


@dataclass(frozen=True)
class Ack:
    """What a label write committed.

    Parameters
    ----------
    frame : int
    zone : str or None
        The annotator's label of ``frame`` now (None: no label, after an undo).
    previous : str or None
        The label before.
    next_frame : int or None
        Where the annotator goes next (the next frame handed out; None when nothing is left).
    revision : int
        The session's revision after the commit.
    """

    frame: int
    zone: str | None
    previous: str | None
    next_frame: int | None
    revision: int


class LabelStore(ZoneRows):
    """Zones, labels, annotators and leases of one session in a SQLite or PostgreSQL database.

    Parameters
    ----------
    url : str
        A SQLAlchemy database URL (``sqlite:///path``, ``postgresql://user@host:port/db``).
    session : str
        The session's key in the database.
    lease_s : float
        Seconds a frame stays held after its holder's last action.
    block : int
        Frames handed out at once.

    Raises
    ------
    InputError
        The database cannot be reached or opened, or was written by a newer cellkit.
    """

    def __init__(self, url: str, session: str, *, lease_s: float = DEFAULT_LEASE_S, block: int = DEFAULT_BLOCK):
        self.session = str(session)
        self.lease_s = float(lease_s)
        self.block = int(block)
        self._engine, self.url, self.dialect = open_engine(url)
        weakref.finalize(self, self._engine.dispose)  # pooled connections close with the store
        self._writer = self._engine.execution_options(cellkit_write=True)
        self._reader = (self._engine.execution_options(isolation_level="REPEATABLE READ")
                        if self.dialect == "postgresql" else self._engine)
        try:
            self._create()
        except DBAPIError as exc:
            raise InputError(f"{self.url}: cannot open the label store ({driver_reason(exc)})") from None

    @classmethod
    def for_session(cls, root: str | Path, url: str | None = None, **options) -> "LabelStore":
        """The store of session folder ``root``: ``root/.cellkit/labels.db``, or database ``url`` with the
        folder's name as the session key."""
        root = Path(root)
        if url is None:
            url = f"sqlite:///{(root / '.cellkit' / DB_NAME).resolve()}"
        return cls(url, session=root.resolve().name, **options)

    def close(self) -> None:
        """Release the database connections (a later call opens new ones)."""
        self._engine.dispose()

    def __enter__(self) -> "LabelStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- plumbing ----
    def _create(self) -> None:
        with self._writer.begin() as con:
            if self.dialect == "postgresql":  # two servers starting at once must not both create the tables
                con.execute(text("SELECT pg_advisory_xact_lock(71530001)"))
            META.create_all(con)
            row = con.execute(select(INFO.c.value).where(INFO.c.key == "schema")).first()
            if row is None:
                con.execute(insert(INFO).values(key="schema", value=str(SCHEMA_VERSION)))
            elif int(row[0]) > SCHEMA_VERSION:
                raise InputError(f"{self.url}: label store schema {row[0]} is newer than this cellkit's "
                                 f"({SCHEMA_VERSION}); upgrade cellkit")
            if con.execute(select(REVISIONS.c.value).where(REVISIONS.c.session == self.session)).first() is None:
                con.execute(insert(REVISIONS).values(session=self.session, value=0))

    @contextmanager
    def _write(self, bump: bool = True) -> Iterator[Connection]:
        """One write transaction. The revision bump comes first, so it also takes the session's write lock;
        the revision it will commit is in ``con.info["revision"]`` (read it inside the block)."""
        try:
            with self._writer.begin() as con:
                con.info["revision"] = con.execute(BUMP, dict(ss=self.session, by=int(bump))).scalar_one()
                yield con
        except DBAPIError as exc:
            raise StoreError(f"{self.url}: the write did not happen ({driver_reason(exc)})") from None

    @contextmanager
    def _read(self) -> Iterator[Connection]:
        try:
            with self._reader.begin() as con:
                yield con
        except DBAPIError as exc:
            raise StoreError(f"{self.url}: cannot read the label store ({driver_reason(exc)})") from None

    def _s(self, table: Table):
        return table.c.session == self.session

    # ---- revision and settings ----
    @property
    def revision(self) -> int:
        """A counter bumped by every committed change of this session, from any connection or process."""
        with self._read() as con:
            return int(con.execute(select(REVISIONS.c.value).where(self._s(REVISIONS))).scalar_one())

    def setting(self, key: str, default: str | None = None) -> str | None:
        """A session setting (e.g. ``overlap``), or ``default``."""
        with self._read() as con:
            return self._setting(con, key, default)

    def _setting(self, con, key: str, default=None):
        row = con.execute(select(SETTINGS.c.value).where(self._s(SETTINGS), SETTINGS.c.key == key)).first()
        return default if row is None else row[0]

    def set_setting(self, key: str, value: str) -> None:
        """Store a session setting."""
        with self._write() as con:
            self._put_setting(con, key, str(value))

    def _put_setting(self, con, key: str, value: str) -> None:
        where = and_(self._s(SETTINGS), SETTINGS.c.key == key)
        if con.execute(update(SETTINGS).where(where).values(value=value)).rowcount == 0:
            con.execute(insert(SETTINGS).values(session=self.session, key=key, value=value))

    @property
    def overlap(self) -> int:
        """How many annotators each frame is handed out to (1: nobody gets a frame another has)."""
        return max(1, int(self.setting("overlap", "1")))

    def set_overlap(self, n: int) -> None:
        """Hand each frame out to ``n`` annotators (at least 1)."""
        if int(n) < 1:
            raise InputError(f"overlap must be at least 1, got {n}")
        self.set_setting("overlap", str(int(n)))

    # ---- annotators and places ----
    def join(self, annotator: str) -> int | None:
        """Register ``annotator`` (again); returns the frame they were on last, None for a newcomer."""
        now = time.time()
        with self._write(bump=False) as con:
            row = con.execute(select(ANNOTATORS.c.frame).where(self._s(ANNOTATORS),
                                                               ANNOTATORS.c.name == annotator)).first()
            self._touch(con, annotator, None if row is None else row[0], now)
        return None if row is None else row[0]

    def annotators(self) -> list[str]:
        """Everyone who joined or labelled, sorted."""
        with self._read() as con:
            joined = set(con.execute(select(ANNOTATORS.c.name).where(self._s(ANNOTATORS))).scalars())
            labelled = set(con.execute(select(LABELS.c.annotator).where(self._s(LABELS)).distinct()).scalars())
        return sorted(joined | labelled)

    def move(self, annotator: str, frame: int) -> None:
        """Remember where ``annotator`` is (a reload comes back here) and renew their leases."""
        now = time.time()
        with self._write(bump=False) as con:
            self._touch(con, annotator, int(frame), now)
            con.execute(LEASE_RENEW, dict(ss=self.session, aa=annotator, ee=now + self.lease_s)).all()

    def leave(self, annotator: str) -> int:
        """Give back every frame ``annotator`` holds (the page closed); returns how many."""
        with self._write() as con:
            return con.execute(delete(LEASES).where(self._s(LEASES), LEASES.c.annotator == annotator)).rowcount

    def _touch(self, con, annotator: str, frame, now: float) -> None:
        if con.execute(TOUCH, dict(ss=self.session, aa=annotator, ff=frame, tt=now)).rowcount == 0:
            con.execute(insert(ANNOTATORS).values(session=self.session, name=annotator, frame=frame, last_seen=now))

    # ---- labels ----
    def record_label(self, annotator: str, frame: int, zone: str | None, frames: list[int] | None = None) -> Ack:
        """Label ``frame`` with ``zone`` for ``annotator`` (None removes their label), committed before
        it returns. With ``frames`` (the session's frames, in order) the next frame is handed out in the
        same transaction and becomes the annotator's place."""
        now, frame = time.time(), int(frame)
        if self.dialect == "postgresql" and zone is not None and frames is not None:
            return self._record_pg(annotator, frame, zone, frames, now)
        with self._write() as con:
            previous = self._label(con, annotator, frame)
            self._put_label(con, annotator, frame, zone, now)
            con.execute(insert(EVENTS), dict(session=self.session, annotator=annotator, frame=frame, zone=zone,
                                              previous=previous, time=now, undone=0))
            if zone is not None:  # a frame one has labelled is nobody's work any more
                con.execute(LEASE_DROP, dict(ss=self.session, ff=frame, aa=annotator))
            following = self._claim(con, annotator, frames, frame, now) if frames is not None else frame
            self._touch(con, annotator, frame if following is None else following, now)
            revision = con.info["revision"]
        return Ack(frame, zone, previous, following, revision)

    def _record_pg(self, annotator: str, frame: int, zone: str, frames: list[int], now: float) -> Ack:
        """`record_label` on PostgreSQL in four round trips (BEGIN, the revision bump, `PG_RECORD`, COMMIT)
        instead of ten; the block hand-out (every ``block`` labels) adds its own statements."""
        with self._write() as con:
            previous, following, touched = con.execute(PG_RECORD, dict(
                ss=self.session, aa=annotator, ff=frame, zz=zone, tt=now, ee=now + self.lease_s)).one()
            if following is None:  # the annotator's block is done: a new one
                following = self._claim(con, annotator, frames, frame, now, holds=False)
                if following is not None or not touched:
                    self._touch(con, annotator, frame if following is None else following, now)
            elif not touched:
                self._touch(con, annotator, following, now)
            revision = con.info["revision"]
        return Ack(frame, zone, previous, None if following is None else int(following), revision)

    def undo(self, annotator: str) -> Ack | None:
        """Take back ``annotator``'s newest label change (across reloads); None when there is none.
        The annotator's place becomes that frame."""
        now = time.time()
        with self._write() as con:
            row = con.execute(select(EVENTS).where(self._s(EVENTS), EVENTS.c.annotator == annotator,
                                                   EVENTS.c.undone == 0)
                              .order_by(EVENTS.c.id.desc()).limit(1)).first()
            if row is None:
                return None
            con.execute(update(EVENTS).where(EVENTS.c.id == row.id).values(undone=1))
            current = self._label(con, annotator, row.frame)
            self._put_label(con, annotator, row.frame, row.previous, now)
            self._touch(con, annotator, row.frame, now)
            return Ack(row.frame, row.previous, current, row.frame, con.info["revision"])

    def _label(self, con, annotator: str, frame: int) -> str | None:
        return con.execute(LABEL_OF, dict(ss=self.session, ff=frame, aa=annotator)).scalar()

    def _put_label(self, con, annotator: str, frame: int, zone: str | None, now: float) -> None:
        key = dict(ss=self.session, ff=frame, aa=annotator)
        if zone is None:
            con.execute(LABEL_DEL, key)
        elif con.execute(LABEL_SET, dict(key, zz=zone, tt=now)).rowcount == 0:
            con.execute(insert(LABELS), dict(session=self.session, frame=frame, annotator=annotator, zone=zone,
                                              time=now))

    def labels(self, annotator: str | None = None) -> dict:
        """Labels of one annotator ``{frame: zone}``, or of everyone ``{(frame, annotator): zone}``."""
        with self._read() as con:
            q = select(LABELS.c.frame, LABELS.c.annotator, LABELS.c.zone).where(self._s(LABELS))
            if annotator is not None:
                q = q.where(LABELS.c.annotator == annotator)
            rows = con.execute(q).all()
        if annotator is not None:
            return {int(f): z for f, _, z in rows}
        return {(int(f), a): z for f, a, z in rows}

    def label_times(self) -> dict:
        """When each label was last written: ``{(frame, annotator): unix time}``."""
        with self._read() as con:
            rows = con.execute(select(LABELS.c.frame, LABELS.c.annotator, LABELS.c.time)
                               .where(self._s(LABELS))).all()
        return {(int(f), a): float(t) for f, a, t in rows}

    # ---- handing out frames ----
    def claim(self, annotator: str, frames: list[int], after: int | None = None) -> int | None:
        """The next frame for ``annotator`` from the frames they hold, else from a newly leased block;
        None when every frame has its labels (or is held by enough others)."""
        now = time.time()
        with self._write() as con:
            frame = self._claim(con, annotator, frames, after, now)
            if frame is not None:
                self._touch(con, annotator, frame, now)
            return frame

    def holders(self) -> dict[int, set[str]]:
        """Who holds which frame now: ``{frame: {annotator, ...}}`` (expired leases left out)."""
        with self._read() as con:
            rows = con.execute(select(LEASES.c.frame, LEASES.c.annotator)
                               .where(self._s(LEASES), LEASES.c.expires >= time.time())).all()
        out: dict[int, set[str]] = {}
        for f, a in rows:
            out.setdefault(int(f), set()).add(a)
        return out

    def _claim(self, con, annotator: str, frames: list[int], after: int | None, now: float,
               holds: bool = True) -> int | None:
        # The frames one holds are the ones one has not labelled (a label drops its lease): renewing them
        # lists them, and usually that is all it takes (``holds=False``: the caller renewed them, none).
        mine = sorted(con.execute(LEASE_RENEW, dict(ss=self.session, aa=annotator, ee=now + self.lease_s))
                      .scalars()) if holds else []
        if mine:
            later = [f for f in mine if after is None or f > after]
            return int((later or mine)[0])
        # A new block: the first frames, from ``after`` on, that fewer than ``overlap`` others labelled or hold.
        con.execute(delete(LEASES).where(self._s(LEASES), LEASES.c.expires < now))
        overlap = max(1, int(self._setting(con, "overlap", "1")))
        order = [int(f) for f in frames]
        block = self._block_ahead(con, annotator, order, after, overlap)
        if block is None:  # nothing open just ahead (or frames out of order): look at the whole session
            block = next_block(order, annotator, *self._who(con), overlap, after, self.block)
        if not block:
            return None
        con.execute(insert(LEASES), [dict(session=self.session, frame=f, annotator=annotator,
                                           expires=now + self.lease_s) for f in block])
        return int(block[0])

    def _who(self, con, lo: int | None = None, hi: int | None = None) -> tuple[dict, dict]:
        """Who labelled and who holds each frame (``lo`` <= frame <= ``hi`` when given): ``{frame: {name}}``."""
        out: tuple[dict, dict] = ({}, {})
        for table, seen in zip((LABELS, LEASES), out):
            q = select(table.c.frame, table.c.annotator).where(self._s(table))
            if lo is not None:
                q = q.where(table.c.frame >= lo, table.c.frame <= hi)
            for f, a in con.execute(q):
                seen.setdefault(int(f), set()).add(a)
        return out

    def _block_ahead(self, con, annotator: str, order: list[int], after: int | None, overlap: int) -> list[int] | None:
        """The next block when it lies within the ``AHEAD`` blocks' worth of frames from ``after`` on, reading
        only those frames' labels and leases (not the whole session's, as `next_block` on every frame
        would); None when it does not, or when ``order`` is not ascending (then frame ranges are not runs)."""
        if after is None or any(a >= b for a, b in zip(order, order[1:])):
            return None
        start = bisect_left(order, int(after))
        window = order[start:start + AHEAD * self.block]
        if not window:
            return None
        block = next_block(window, annotator, *self._who(con, window[0], window[-1]), overlap, after, self.block)
        if not block or (len(block) < self.block and block[-1] == window[-1] and window[-1] != order[-1]):
            return None  # none open here, or the run may go on past the window
        return block
