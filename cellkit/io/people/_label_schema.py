"""The label store's tables and the statements of its labelling path (SQLAlchemy Core), opening the
engine (SQLite's transaction setup), and the zone row codec. Every row carries the session's key, so
several sessions can share one database."""

from __future__ import annotations

import importlib.util
import json
import time
from pathlib import Path

from sqlalchemy import (Column, Float, Integer, MetaData, String, Table, Text, UniqueConstraint, and_, bindparam,
                        create_engine, delete, event, select, text, update)
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.exc import ArgumentError, DBAPIError, DisconnectionError, NoSuchModuleError

from cellkit.core.errors import InputError
from cellkit.core.people.labeling.zones import Zone

META = MetaData()
INFO = Table("ck_label_store", META, Column("key", String(40), primary_key=True), Column("value", Text, nullable=False))
REVISIONS = Table("ck_revisions", META, Column("session", String(200), primary_key=True),
                  Column("value", Integer, nullable=False))
SETTINGS = Table("ck_settings", META, Column("session", String(200), primary_key=True),
                 Column("key", String(40), primary_key=True), Column("value", Text, nullable=False))
ZONES = Table("ck_zones", META, Column("id", Integer, primary_key=True, autoincrement=True),
              Column("session", String(200), nullable=False, index=True), Column("name", String(80), nullable=False),
              Column("cameras", Text, nullable=False), Column("plan", Text, nullable=False),
              Column("images", Text, nullable=False), Column("time", Float, nullable=False),
              UniqueConstraint("session", "name"))
ANNOTATORS = Table("ck_annotators", META, Column("session", String(200), primary_key=True),
                   Column("name", String(80), primary_key=True), Column("frame", Integer),
                   Column("last_seen", Float, nullable=False))
LABELS = Table("ck_labels", META, Column("session", String(200), primary_key=True),
               Column("frame", Integer, primary_key=True), Column("annotator", String(80), primary_key=True),
               Column("zone", String(80), nullable=False), Column("time", Float, nullable=False))
EVENTS = Table("ck_label_events", META, Column("id", Integer, primary_key=True, autoincrement=True),
               Column("session", String(200), nullable=False, index=True),
               Column("annotator", String(80), nullable=False), Column("frame", Integer, nullable=False),
               Column("zone", String(80)), Column("previous", String(80)), Column("time", Float, nullable=False),
               Column("undone", Integer, nullable=False, default=0))
LEASES = Table("ck_leases", META, Column("session", String(200), primary_key=True),
               Column("frame", Integer, primary_key=True), Column("annotator", String(80), primary_key=True),
               Column("expires", Float, nullable=False))
# What each key press committed, by the page's id for the press: a press the page sends again after a lost
# connection (it may or may not have been committed before) is answered from here instead of done twice.
PRESSES = Table("ck_presses", META, Column("session", String(200), primary_key=True),
                Column("press", String(80), primary_key=True), Column("annotator", String(80), nullable=False),
                Column("action", String(16), nullable=False), Column("frame", Integer), Column("zone", String(80)),
                Column("previous", String(80)), Column("place", Integer), Column("revision", Integer, nullable=False),
                Column("time", Float, nullable=False))


# The statements of the labelling path, built once (building a statement costs more than running it).
_B = bindparam
BUMP = (update(REVISIONS).where(REVISIONS.c.session == _B("ss")).values(value=REVISIONS.c.value + _B("by"))
        .returning(REVISIONS.c.value))
THIS_LABEL = and_(LABELS.c.session == _B("ss"), LABELS.c.frame == _B("ff"), LABELS.c.annotator == _B("aa"))
LABEL_OF = select(LABELS.c.zone).where(THIS_LABEL)
LABEL_SET = update(LABELS).where(THIS_LABEL).values(zone=_B("zz"), time=_B("tt"))
LABEL_DEL = delete(LABELS).where(THIS_LABEL)
LEASE_DROP = delete(LEASES).where(LEASES.c.session == _B("ss"), LEASES.c.frame == _B("ff"),
                                  LEASES.c.annotator == _B("aa"))
LEASE_RENEW = (update(LEASES).where(LEASES.c.session == _B("ss"), LEASES.c.annotator == _B("aa"))
               .values(expires=_B("ee")).returning(LEASES.c.frame))
PRESS_OF = select(PRESSES).where(PRESSES.c.session == _B("ss"), PRESSES.c.press == _B("pp"))
PRESS_PLACE = (update(PRESSES).where(PRESSES.c.session == _B("ss"), PRESSES.c.press == _B("pp"))
               .values(place=_B("ff")))
TOUCH = (update(ANNOTATORS).where(ANNOTATORS.c.session == _B("ss"), ANNOTATORS.c.name == _B("aa"))
         .values(frame=_B("ff"), last_seen=_B("tt")))

# PostgreSQL: a label with the hand-out of the next frame in one statement (one round trip after the
# revision bump, which took the session's lock, so this statement's snapshot sees every earlier writer).
# The parts touch disjoint rows (the labelled frame's lease is dropped, the annotator's other leases are
# renewed), so their common snapshot is the one the separate statements would see. Returns the previous
# label, the next held frame (NULL: none, a new block is needed) and whether the annotator's row existed.
# With a press id (:pp not NULL) the press is recorded too (its place is set after a new block, if any).
PG_RECORD = text("""
WITH prev AS (SELECT zone FROM ck_labels WHERE session = :ss AND frame = :ff AND annotator = :aa),
put AS (INSERT INTO ck_labels (session, frame, annotator, zone, time) VALUES (:ss, :ff, :aa, :zz, :tt)
        ON CONFLICT (session, frame, annotator) DO UPDATE SET zone = excluded.zone, time = excluded.time
        RETURNING 1),
ev AS (INSERT INTO ck_label_events (session, annotator, frame, zone, previous, time, undone)
       VALUES (:ss, :aa, :ff, :zz, (SELECT zone FROM prev), :tt, 0) RETURNING 1),
dropped AS (DELETE FROM ck_leases WHERE session = :ss AND frame = :ff AND annotator = :aa RETURNING 1),
mine AS (UPDATE ck_leases SET expires = :ee WHERE session = :ss AND annotator = :aa AND frame <> :ff
         RETURNING frame),
nxt AS (SELECT COALESCE((SELECT min(frame) FROM mine WHERE frame > :ff), (SELECT min(frame) FROM mine)) AS frame),
touched AS (UPDATE ck_annotators SET frame = COALESCE((SELECT frame FROM nxt), :ff), last_seen = :tt
            WHERE session = :ss AND name = :aa RETURNING 1),
pressed AS (INSERT INTO ck_presses (session, press, annotator, action, frame, zone, previous, place, revision, time)
            SELECT :ss, CAST(:pp AS VARCHAR), :aa, 'label', :ff, :zz, (SELECT zone FROM prev), (SELECT frame FROM nxt),
                   :rv, :tt WHERE CAST(:pp AS VARCHAR) IS NOT NULL RETURNING 1)
SELECT (SELECT zone FROM prev), (SELECT frame FROM nxt), (SELECT count(*) FROM touched)
""")


def sqlite_transactions(engine) -> None:
    """SQLite in WAL mode, with cellkit (not the sqlite3 module) issuing BEGIN: ``BEGIN IMMEDIATE`` for
    writes, so two writers queue on the lock instead of failing to upgrade a read lock.

    ``synchronous=NORMAL``: a commit has written its transaction to the write-ahead log when it returns, so
    it survives the server process dying at any moment (SIGKILL included); the log is flushed to the disk
    at checkpoints rather than at every commit (~12 ms per label here), so a power cut or a crash of the
    machine itself may lose the latest labels, never the database's consistency.
    """

    @event.listens_for(engine, "connect")
    def connect(dbapi_connection, record) -> None:
        dbapi_connection.isolation_level = None
        cur = dbapi_connection.cursor()
        cur.execute("PRAGMA busy_timeout=30000")
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    @event.listens_for(engine, "begin")
    def begin(con) -> None:
        con.exec_driver_sql("BEGIN IMMEDIATE" if con.get_execution_options().get("cellkit_write") else "BEGIN")


def database_url(url: str) -> str:
    """A SQLAlchemy URL for ``url``: ``postgresql://`` and ``postgres://`` use the psycopg (3) driver."""
    if url.startswith("postgres://"):
        url = "postgresql://" + url[len("postgres://"):]
    if url.startswith("postgresql://"):
        url = "postgresql+psycopg://" + url[len("postgresql://"):]
    return url


def zone_row(zone: Zone) -> dict:
    """A zone as a ZONES row (cameras and polygons as JSON text)."""
    return dict(name=zone.name, cameras=json.dumps(list(zone.cameras)), plan=json.dumps([list(p) for p in zone.plan]),
                images=json.dumps({k: [list(p) for p in v] for k, v in zone.images.items()}))


def zone_from(row) -> Zone:
    """The zone of a ZONES row."""
    images = {k: tuple(tuple(p) for p in v) for k, v in json.loads(row.images).items()}
    return Zone(row.name, tuple(json.loads(row.cameras)), tuple(tuple(p) for p in json.loads(row.plan)), images)


def driver_reason(exc: DBAPIError) -> str:
    """The driver's own first line (no SQL, no parameters)."""
    text = str(getattr(exc, "orig", exc)).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def open_engine(url: str) -> tuple[Engine, str, str]:
    """The SQLAlchemy engine of a label store URL, the URL as shown (password hidden) and its dialect.

    Raises
    ------
    InputError
        Not a usable URL, not SQLite or PostgreSQL, or PostgreSQL without its driver installed.
    """
    try:
        parsed = make_url(database_url(str(url)))
        shown = parsed.render_as_string(hide_password=True)
        dialect = parsed.get_backend_name()
        if dialect not in ("sqlite", "postgresql"):
            raise InputError(f"{shown}: the label store needs SQLite or PostgreSQL, not {dialect}")
        if dialect == "postgresql" and importlib.util.find_spec("psycopg") is None:
            raise InputError(f"{shown}: a PostgreSQL label store needs psycopg: pip install 'cellkit[team]'")
        if dialect == "sqlite" and parsed.database not in (None, "", ":memory:"):
            Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
        options = dict(connect_args={"timeout": 30.0}) if dialect == "sqlite" else dict(pool_use_lifo=True)
        engine = create_engine(parsed, **options)
    except (ArgumentError, NoSuchModuleError, ValueError) as exc:
        raise InputError(f"{url}: not a usable database URL ({exc})") from None
    if dialect == "sqlite":
        sqlite_transactions(engine)
    else:
        ping_when_idle(engine)
    return engine, shown, dialect


IDLE_PING_S = 5.0


def ping_when_idle(engine, idle_s: float = IDLE_PING_S) -> None:
    """Check a pooled server connection before use only when it sat idle for ``idle_s`` (a server restart
    or an idle timeout since), rather than at every checkout (``pool_pre_ping``: one more round trip per
    label). A connection that broke within ``idle_s`` fails its next transaction, which reports
    `StoreError` (nothing committed, nothing acknowledged) and discards the pool."""

    @event.listens_for(engine, "connect")
    def connect(dbapi_connection, record) -> None:
        record.info["cellkit_used"] = time.monotonic()

    @event.listens_for(engine, "checkout")
    def checkout(dbapi_connection, record, proxy) -> None:
        if time.monotonic() - record.info.get("cellkit_used", 0.0) > idle_s:
            autocommit = dbapi_connection.autocommit  # the ping opens no transaction: one round trip
            try:
                dbapi_connection.autocommit = True
                dbapi_connection.execute("SELECT 1")
                dbapi_connection.autocommit = autocommit
            except Exception:
                raise DisconnectionError("the pooled connection is gone") from None  # the pool opens a new one
        record.info["cellkit_used"] = time.monotonic()

    @event.listens_for(engine, "checkin")
    def checkin(dbapi_connection, record) -> None:
        record.info["cellkit_used"] = time.monotonic()
