"""Browser tests: Playwright on Debian's headless Chromium against served Panel apps.

Never ``playwright install`` (it downloads a browser); scripts/test.sh installs /usr/bin/chromium.
"""

from __future__ import annotations

import gc
import os
import time
import warnings
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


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
    # A server stopped with a websocket message in flight leaves an un-awaited send coroutine behind;
    # collect it here, where that is expected, rather than in whichever test runs the next GC.
    time.sleep(0.2)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="coroutine 'WSHandler.send_message' was never awaited",
                                category=RuntimeWarning)
        gc.collect()


@pytest.fixture(scope="session")
def rig_session(tmp_path_factory) -> Path:
    """A three-camera session (12 sets) in which cam3's third capture is a truncated PNG."""
    from rig_session import write_rig_session

    root = write_rig_session(tmp_path_factory.mktemp("ui") / "cell", n_sets=12)
    victim = sorted((root / "cam3").glob("*.png"), key=lambda p: int(p.stem))[2]
    data = victim.read_bytes()
    victim.write_bytes(data[: len(data) // 3])  # the image reader refuses it; the app must keep going
    return root
