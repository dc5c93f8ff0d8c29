"""A throwaway PostgreSQL server for tests: a private cluster in a temporary folder, on a free loopback port.

The server refuses to run as root, so under root it runs as the ``postgres`` user (Debian's package
creates it). The folder is made with ``tempfile.mkdtemp`` rather than under pytest's tmp_path, whose root
(``/tmp/pytest-of-root``) only root may enter.
"""

from __future__ import annotations

import glob
import os
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

APT_PACKAGE = "postgresql"


def server_binaries() -> Path | None:
    """The newest ``/usr/lib/postgresql/<version>/bin`` with initdb and pg_ctl (or $CELLKIT_PG_BIN)."""
    candidates = [os.environ["CELLKIT_PG_BIN"]] if os.environ.get("CELLKIT_PG_BIN") else sorted(
        glob.glob("/usr/lib/postgresql/*/bin"), key=lambda p: int(Path(p).parent.name) if Path(p).parent.name.isdigit() else 0)
    for folder in reversed(candidates):
        if all((Path(folder) / tool).exists() for tool in ("initdb", "pg_ctl", "postgres")):
            return Path(folder)
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class PostgresServer:
    """Start with `start`, use `url`, end with `stop` (which also removes the folder)."""

    def __init__(self, binaries: Path):
        self.bin = binaries
        self.folder = Path(tempfile.mkdtemp(prefix="cellkit-pg-"))
        self.port = _free_port()
        self.user = "postgres" if os.geteuid() == 0 else None
        self.url = f"postgresql://cellkit@127.0.0.1:{self.port}/postgres"

    def _run(self, *args: str) -> None:
        command = [str(self.bin / args[0]), *args[1:]]
        if self.user:
            command = ["runuser", "-u", self.user, "--", *command]
        done = subprocess.run(command, capture_output=True, text=True, timeout=120)
        if done.returncode:
            raise RuntimeError(f"{' '.join(command)} failed:\n{done.stdout}\n{done.stderr}")

    def start(self) -> "PostgresServer":
        if self.user:
            shutil.chown(self.folder, self.user)
        data = self.folder / "data"
        self._run("initdb", "-D", str(data), "-A", "trust", "-U", "cellkit", "--no-sync", "-E", "UTF8")
        # loopback only, a unix socket in the private folder; fsync off: the tests check our transactions,
        # not the disk's (a killed client never depends on it)
        options = f"-k {self.folder} -p {self.port} -h 127.0.0.1 -c fsync=off -c max_connections=60"
        self._run("pg_ctl", "-D", str(data), "-o", options, "-l", str(self.folder / "log"), "-w", "-t", "60", "start")
        return self

    def stop(self) -> None:
        try:
            self._run("pg_ctl", "-D", str(self.folder / "data"), "-m", "immediate", "-w", "stop")
        finally:
            shutil.rmtree(self.folder, ignore_errors=True)


def start_or_exit() -> "PostgresServer":
    """A started server for a benchmark script, or SystemExit saying what to install."""
    binaries = server_binaries()
    if binaries is None:
        raise SystemExit("no PostgreSQL server binaries (apt-get install postgresql)")
    return PostgresServer(binaries).start()
