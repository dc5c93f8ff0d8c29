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
than one label per frame (see `cellkit.io.people._label_handout`). Times are the writing machine's clock
(keep a team's machines in sync).

A write a key press asked for may carry the page's id of that press: the outcome is committed with it
(`LabelStore.committed`), so a press the page sends again after losing its connection, not knowing whether
the server had committed it, is answered from the record instead of being done twice.
"""

from __future__ import annotations

import time
import weakref
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from sqlalchemy import Table, and_, insert, select, text, update
from sqlalchemy.engine import Connection
from sqlalchemy.exc import DBAPIError

from cellkit.core.errors import CellkitError, InputError
from cellkit.io.people._label_handout import Handout
from cellkit.io.people._label_schema import (ANNOTATORS, BUMP, EVENTS, INFO, LABEL_DEL, LABEL_OF, LABEL_SET, LABELS,
                                             LEASE_DROP, LEASE_RENEW, META, PG_RECORD, PRESS_OF, PRESS_PLACE, PRESSES,
                                             REVISIONS, SETTINGS, TOUCH, driver_reason, open_engine)
from cellkit.io.people._label_zones import ZoneRows

DB_NAME = "labels.db"
SCHEMA_VERSION = 1
DEFAULT_LEASE_S = 120.0
DEFAULT_BLOCK = 25
MAX_PRESS = 80  # characters of a press id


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


@dataclass(frozen=True)
class Press:
    """What one key press committed.

    Parameters
    ----------
    press : str
        The page's id of the press.
    annotator : str
    action : str
        ``label``, ``undo``, ``move`` or ``claim``.
    frame : int or None
        The frame labelled (``label``), whose label was taken back (``undo``; None: nothing to undo) or
        gone to (``move``, ``claim``; None: nothing handed out).
    zone, previous : str or None
        The label of ``frame`` after and before (``label``, ``undo``).
    place : int or None
        The annotator's frame after the press (for ``label``: the next frame handed out).
    revision : int
        The session's revision after the commit.
    """

    press: str
    annotator: str
    action: str
    frame: int | None
    zone: str | None
    previous: str | None
    place: int | None
    revision: int


class LabelStore(ZoneRows, Handout):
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

    def move(self, annotator: str, frame: int, press: str | None = None) -> None:
        """Remember where ``annotator`` is (a reload comes back here) and renew their leases; ``press``: the
        key press that asked (recorded, see `committed`)."""
        now = time.time()
        with self._write(bump=False) as con:
            self._touch(con, annotator, int(frame), now)
            con.execute(LEASE_RENEW, dict(ss=self.session, aa=annotator, ee=now + self.lease_s)).all()
            if press is not None:
                self._put_press(con, press, annotator, "move", int(frame), place=int(frame))

    def _touch(self, con, annotator: str, frame, now: float) -> None:
        if con.execute(TOUCH, dict(ss=self.session, aa=annotator, ff=frame, tt=now)).rowcount == 0:
            con.execute(insert(ANNOTATORS).values(session=self.session, name=annotator, frame=frame, last_seen=now))

    # ---- labels ----
    def record_label(self, annotator: str, frame: int, zone: str | None, frames: list[int] | None = None,
                     press: str | None = None) -> Ack:
        """Label ``frame`` with ``zone`` for ``annotator`` (None removes their label), committed before
        it returns. With ``frames`` (the session's frames, in order) the next frame is handed out in the
        same transaction and becomes the annotator's place. ``press``: the key press that asked (recorded
        with the outcome in the same transaction, see `committed`)."""
        now, frame = time.time(), int(frame)
        if self.dialect == "postgresql" and zone is not None and frames is not None:
            return self._record_pg(annotator, frame, zone, frames, now, press)
        with self._write() as con:
            previous = self._label(con, annotator, frame)
            self._put_label(con, annotator, frame, zone, now)
            con.execute(insert(EVENTS), dict(session=self.session, annotator=annotator, frame=frame, zone=zone,
                                              previous=previous, time=now, undone=0))
            if zone is not None:  # a frame one has labelled is nobody's work any more
                con.execute(LEASE_DROP, dict(ss=self.session, ff=frame, aa=annotator))
            following = self._claim(con, annotator, frames, frame, now) if frames is not None else frame
            place = frame if following is None else following
            self._touch(con, annotator, place, now)
            if press is not None:
                self._put_press(con, press, annotator, "label", frame, zone, previous, place)
            revision = con.info["revision"]
        return Ack(frame, zone, previous, following, revision)

    def _record_pg(self, annotator: str, frame: int, zone: str, frames: list[int], now: float,
                   press: str | None) -> Ack:
        """`record_label` on PostgreSQL in four round trips (BEGIN, the revision bump, `PG_RECORD`, COMMIT)
        instead of ten; the block hand-out (every ``block`` labels) adds its own statements."""
        press = None if press is None else str(press)[:MAX_PRESS]
        with self._write() as con:
            previous, following, touched = con.execute(PG_RECORD, dict(
                ss=self.session, aa=annotator, ff=frame, zz=zone, tt=now, ee=now + self.lease_s, pp=press,
                rv=con.info["revision"])).one()
            if following is None:  # the annotator's block is done: a new one
                following = self._claim(con, annotator, frames, frame, now, holds=False)
                if following is not None or not touched:
                    self._touch(con, annotator, frame if following is None else following, now)
                if press is not None:
                    con.execute(PRESS_PLACE, dict(ss=self.session, pp=press,
                                                  ff=frame if following is None else following))
            elif not touched:
                self._touch(con, annotator, following, now)
            revision = con.info["revision"]
        return Ack(frame, zone, previous, None if following is None else int(following), revision)

    def undo(self, annotator: str, press: str | None = None) -> Ack | None:
        """Take back ``annotator``'s newest label change (across reloads); None when there is none.
        The annotator's place becomes that frame. ``press``: the key press that asked (recorded, see
        `committed`)."""
        now = time.time()
        with self._write() as con:
            row = con.execute(select(EVENTS).where(self._s(EVENTS), EVENTS.c.annotator == annotator,
                                                   EVENTS.c.undone == 0)
                              .order_by(EVENTS.c.id.desc()).limit(1)).first()
            if row is None:
                if press is not None:
                    self._put_press(con, press, annotator, "undo", None)
                return None
            con.execute(update(EVENTS).where(EVENTS.c.id == row.id).values(undone=1))
            current = self._label(con, annotator, row.frame)
            self._put_label(con, annotator, row.frame, row.previous, now)
            self._touch(con, annotator, row.frame, now)
            if press is not None:
                self._put_press(con, press, annotator, "undo", row.frame, row.previous, current, row.frame)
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

    # ---- key presses ----
    def committed(self, press: str) -> Press | None:
        """What the key press with the page's id ``press`` committed; None when it committed nothing (it
        never arrived, or its transaction did not commit)."""
        with self._read() as con:
            row = con.execute(PRESS_OF, dict(ss=self.session, pp=str(press)[:MAX_PRESS])).first()
        if row is None:
            return None
        return Press(row.press, row.annotator, row.action, row.frame, row.zone, row.previous, row.place,
                     int(row.revision))

    def _put_press(self, con, press: str, annotator: str, action: str, frame: int | None, zone: str | None = None,
                   previous: str | None = None, place: int | None = None) -> None:
        con.execute(insert(PRESSES), dict(session=self.session, press=str(press)[:MAX_PRESS], annotator=annotator,
                                           action=action, frame=frame, zone=zone, previous=previous, place=place,
                                           revision=con.info["revision"], time=time.time()))
