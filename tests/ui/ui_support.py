"""Helpers for the browser tests: free ports, polling, screenshots, console capture, store reset."""

from __future__ import annotations

import os
import socket
import sqlite3
import subprocess
import tempfile
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path

# Not under test-results/: pytest-playwright empties that folder.
SHOTS = Path(os.environ.get("CELLKIT_SCREENSHOTS", Path(tempfile.gettempdir()) / "cellkit-screenshots"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listens(port: int) -> bool:
    """Whether a server accepts connections on the loopback port."""
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=1):
            return True
    except OSError:
        return False


def wait_for(predicate, timeout: float = 20.0, interval: float = 0.1, what: str = "condition"):
    """Poll ``predicate`` until it returns something truthy; fail with ``what`` after ``timeout`` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def answers(url: str) -> bool:
    """Whether ``url`` answers a GET at all."""
    try:
        with urllib.request.urlopen(url, timeout=2):
            return True
    except OSError:
        return False


@contextmanager
def served(command: list[str], port: int, log: Path, cwd: Path | None = None):
    """Run a server command (started with ``--liveness``) until it answers /liveness on ``port``; yields the
    process, and stops it after. Its output goes to ``log`` (read it when the server fails)."""
    with log.open("wb") as log_file:
        proc = subprocess.Popen(command, cwd=cwd, env={**os.environ, "PYTHONUNBUFFERED": "1"}, stdout=log_file,
                                stderr=subprocess.STDOUT)
    try:
        wait_for(lambda: answers(f"http://127.0.0.1:{port}/liveness") or proc.poll() is not None, timeout=60,
                 what=f"{' '.join(command[1:4])} to answer /liveness")
        assert proc.poll() is None, log.read_text()
        yield proc
    finally:
        proc.terminate()
        proc.wait(10)


def screenshot(page, name: str) -> Path:
    """Save a full-page PNG under $CELLKIT_SCREENSHOTS (default: the temp folder) to look at after a run."""
    SHOTS.mkdir(parents=True, exist_ok=True)
    path = SHOTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=True)
    return path


class ConsoleLog:
    """Collects console errors and uncaught page errors of a Playwright page."""

    def __init__(self, page):
        self.errors: list[str] = []
        page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: self.errors.append(f"uncaught: {e}"))


def clear_store(root: Path) -> None:
    """Forget every decision of a session (between tests that share it)."""
    db = root / ".cellkit" / "cellkit.db"
    if not db.exists():
        return
    with sqlite3.connect(db) as con:
        for table in ("set_decisions", "view_decisions", "dropped_corners", "disabled_edges", "calibration_runs"):
            con.execute(f"DELETE FROM {table}")
        con.execute("DELETE FROM meta WHERE key='reference'")
        con.execute("UPDATE meta SET value = CAST(value AS INTEGER) + 1 WHERE key='revision'")
