"""The label store's tables and the statements of its labelling path (SQLAlchemy Core), and SQLite's
transaction setup. Every row carries the session's key, so several sessions can share one database."""

from __future__ import annotations

from sqlalchemy import (Column, Float, Integer, MetaData, String, Table, Text, UniqueConstraint, and_, bindparam,
                        delete, event, select, update)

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
TOUCH = (update(ANNOTATORS).where(ANNOTATORS.c.session == _B("ss"), ANNOTATORS.c.name == _B("aa"))
         .values(frame=_B("ff"), last_seen=_B("tt")))


def sqlite_transactions(engine) -> None:
    """SQLite in WAL mode, with cellkit (not the sqlite3 module) issuing BEGIN: ``BEGIN IMMEDIATE`` for
    writes, so two writers queue on the lock instead of failing to upgrade a read lock."""

    @event.listens_for(engine, "connect")
    def connect(dbapi_connection, record) -> None:
        dbapi_connection.isolation_level = None
        cur = dbapi_connection.cursor()
        cur.execute("PRAGMA busy_timeout=30000")
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=FULL")
        cur.close()

    @event.listens_for(engine, "begin")
    def begin(con) -> None:
        con.exec_driver_sql("BEGIN IMMEDIATE" if con.get_execution_options().get("cellkit_write") else "BEGIN")
