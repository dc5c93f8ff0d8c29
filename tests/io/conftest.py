"""Database fixtures: the label store tests run on SQLite and on a real PostgreSQL server."""

from __future__ import annotations

import uuid

import pytest
from postgres_server import APT_PACKAGE, PostgresServer, server_binaries


@pytest.fixture(scope="session")
def postgres_url():
    """URL of a private PostgreSQL server started for this test run (stopped at its end)."""
    binaries = server_binaries()
    if binaries is None:
        pytest.skip(f"PostgreSQL server binaries (initdb, pg_ctl, postgres) not found under /usr/lib/postgresql/*/bin: "
                    f"apt-get install {APT_PACKAGE}")
    server = PostgresServer(binaries).start()
    try:
        yield server.url
    finally:
        server.stop()


@pytest.fixture(params=["sqlite", "postgresql"])
def database(request, tmp_path):
    """(url, session key) of an empty label store: a SQLite file, or a fresh session in the PostgreSQL server."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'labels.db'}", "cell"
    return request.getfixturevalue("postgres_url"), f"cell-{uuid.uuid4().hex[:8]}"
