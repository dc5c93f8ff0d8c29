"""Helpers for the zones app's browser tests: ``cellkit serve zones`` as a child process that a test may kill
and start again on the same port and database, opening a page (logged in or by name), pressing keys and
reading what the page says."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from urllib.parse import quote

from ui_support import free_port, listens, wait_for

from cellkit.io.people.label_store import LabelStore

LABEL = re.compile(r"frame (\d+) → zone (\S+) ✓ saved")


class Served:
    """``cellkit serve zones SESSION [options]`` in a child process (which a test may kill and start again)."""

    def __init__(self, root, log, options=()):
        self.root, self.log, self.options, self.proc = root, log, list(options), None
        self.port = free_port()

    def start(self) -> "Served":
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        with open(self.log, "ab") as out:
            self.proc = subprocess.Popen([sys.executable, "-m", "cellkit", "serve", "zones", str(self.root),
                                          "--port", str(self.port), *self.options], env=env, stdout=out,
                                         stderr=subprocess.STDOUT)
        wait_for(lambda: listens(self.port) or self.proc.poll() is not None, timeout=90, what="the zones app")
        assert self.proc.poll() is None, self.log.read_text()
        return self

    def url(self, annotator: str | None = None) -> str:
        return f"http://127.0.0.1:{self.port}/" + (f"?annotator={quote(annotator)}" if annotator else "")

    def stop(self, sig=signal.SIGTERM) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
            self.proc.wait(20)


def unexpected_tracebacks(log: str) -> list[str]:
    """Tracebacks in the server log, but for tornado's about a page that closed mid-write."""
    blocks = log.split("Task exception was never retrieved")
    return [b for b in blocks if "Traceback" in b and "WebSocketClosedError" not in b]


def store_of(served) -> LabelStore:
    return LabelStore.for_session(served.root)


def wait_for_page(page) -> None:
    """Wait until the labeler shows its six camera tiles and the key badge."""
    page.locator(".ck-tile").first.wait_for(timeout=60_000)
    wait_for(lambda: page.locator(".ck-tile").count() == 6, what="six camera tiles")
    page.locator(".ck-keys").wait_for()


def open_page(page, served, annotator: str | None = None) -> None:
    page.goto(served.url(annotator))
    wait_for_page(page)


def log_in(page, served, user: str, password: str, annotator: str | None = None) -> None:
    """Sign in on the server's login page (basic auth) and open the app."""
    page.goto(served.url(annotator))
    page.locator("input[name=username]").fill(user)
    page.locator("input[name=password]").fill(password)
    page.locator("button[type=submit]").click()
    page.wait_for_url(lambda url: "/login" not in url)
    if annotator and "annotator=" not in page.url:
        page.goto(served.url(annotator))
    wait_for_page(page)


def status(page) -> str:
    return page.locator(".ck-status-text").inner_text()


def acks(page) -> list:
    return page.evaluate("window.cellkitKeyAcks || []")


def badge(page) -> dict:
    """What the key badge says: its text, whether it is online and how many presses wait."""
    b = page.locator(".ck-keys")
    return {"text": b.inner_text(), "online": b.get_attribute("data-online"),
            "pending": int(b.get_attribute("data-pending") or 0)}


def press(page, key: str) -> dict:
    """Press ``key`` and wait for its acknowledgement (the label committed)."""
    before = len(acks(page))
    page.keyboard.press(key)
    wait_for(lambda: len(acks(page)) > before, timeout=20, what=f"the acknowledgement of {key!r}")
    return acks(page)[-1]


def kill(served) -> None:
    served.stop(signal.SIGKILL)
