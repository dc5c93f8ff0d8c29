"""Browser tests: Playwright on Debian's headless Chromium against served Panel apps.

Never ``playwright install`` (it downloads a browser); scripts/test.sh installs /usr/bin/chromium.
"""

from __future__ import annotations

import os
import socket
import sqlite3
import time
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SHOTS = Path(os.environ.get("CELLKIT_SCREENSHOTS", "test-results/screenshots"))


@pytest.fixture(scope="session")
def browser_type_launch_args(browser_type_launch_args):
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} is missing: run scripts/test.sh, which installs Debian's chromium")
    return {**browser_type_launch_args, "executable_path": CHROMIUM, "args": CHROMIUM_ARGS}


@pytest.fixture(scope="session")
def browser_context_args(browser_context_args):
    return {**browser_context_args, "viewport": {"width": 1500, "height": 1000}}


@pytest.fixture(autouse=True)
def _stop_servers():
    yield
    import panel as pn

    pn.state.kill_all_servers()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float = 20.0, interval: float = 0.1, what: str = "condition"):
    """Poll ``predicate`` until it returns something truthy; fail with ``what`` after ``timeout`` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def screenshot(page, name: str) -> Path:
    """Save a full-page PNG under test-results/screenshots (look at them after a run)."""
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


@pytest.fixture(scope="session")
def synth_session(tmp_path_factory) -> Path:
    """A six-camera synthetic session with one corrupt image, detected once (the cache is warm)."""
    from cellkit.io.synth_session import write_synth_session

    root = write_synth_session(tmp_path_factory.mktemp("ui") / "cell", seed=3, n_sets=10, n_closeups=0, jobs=2)
    victim = sorted((root / "cam3").glob("*.png"))[2]
    data = victim.read_bytes()
    victim.write_bytes(data[: len(data) // 3])  # truncated: the reader refuses it
    return root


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
