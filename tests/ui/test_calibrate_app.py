"""The calibration review app in headless Chromium: load, step, reject, reload, edit the graph, recalibrate."""

from __future__ import annotations

import sys
import time
import urllib.request
from pathlib import Path

import pytest
from ui_support import ConsoleLog, clear_store, free_port, listens, screenshot, served, wait_for

from cellkit.io.calib.store import DecisionStore

pytestmark = pytest.mark.ui


@pytest.fixture
def app_url(rig_session):
    """The review app served in this process on a free loopback port, with an empty decision store."""
    import panel as pn

    from cellkit.widgets.calib.review_page import calibrate_app

    clear_store(rig_session)
    pn.extension("vtk")  # as `cellkit serve` does: only the rig page may load it
    port = free_port()
    pn.serve({"/": lambda: calibrate_app(rig_session, poll_ms=300)}, port=port, address="127.0.0.1", threaded=True,
             show=False, websocket_origin=[f"127.0.0.1:{port}"])
    # a TCP connect, not a GET of "/": a GET builds a whole page, which takes seconds on a loaded machine
    wait_for(lambda: listens(port), timeout=20, what="the server to listen")
    return f"http://127.0.0.1:{port}/"


def open_app(page, url: str) -> None:
    page.goto(url)
    page.locator(".ck-tile").first.wait_for(timeout=60_000)  # first open detects corners
    wait_for(lambda: page.locator(".ck-tile").count() == 6, what="the 2 x 3 grid")


def text_of(page, css: str) -> str:
    """Visible text of a Panel pane (its content sits in a shadow root: read the paragraphs)."""
    return "\n".join(page.locator(f"{css} p").all_inner_texts())


def status(page) -> str:
    return text_of(page, ".ck-status")


def store(root) -> DecisionStore:
    return DecisionStore.for_session(root)


APP = Path(__file__).parents[2] / "apps" / "calibrate.py"


@pytest.mark.parametrize("how", ["cellkit serve", "panel serve"])
def test_served_the_page_loads_without_console_errors(rig_session, page, tmp_path, how):
    port = free_port()
    out = tmp_path / "serve.log"
    where = ["--port", str(port), "--liveness"]
    if how == "cellkit serve":
        command, path = [sys.executable, "-m", "cellkit", "serve", "calibrate", str(rig_session), *where], "/"
    else:  # everything after --args goes to the app
        command = [sys.executable, "-m", "panel", "serve", str(APP), "--address", "127.0.0.1", *where,
                   "--args", str(rig_session)]
        path = "/calibrate"
    with served(command, port, out):
        log = ConsoleLog(page)
        open_app(page, f"http://127.0.0.1:{port}{path}")
        page.locator(".ck-title", has_text="3 cameras · 12 sets").wait_for()
        url = f"http://127.0.0.1:{port}{path}"
        with urllib.request.urlopen(url, timeout=30) as answer:  # vtk.js only on the rig page
            assert "vtk.js" not in answer.read().decode()
        with urllib.request.urlopen(url + "?view=rig", timeout=60) as answer:
            assert "vtk.js" in answer.read().decode()
        time.sleep(0.5)  # late errors (deferred scripts) still count
        screenshot(page, f"app_loaded_{how.split()[0]}")
        assert log.errors == []
        assert "Traceback" not in out.read_text()


def test_stepping_frames_updates_the_view(app_url, page):
    open_app(page, app_url)
    first = page.locator(".ck-tile img").first.get_attribute("src")
    assert "set 0 (1 of 12" in status(page)
    page.get_by_role("button", name="Next set ▶").click()
    wait_for(lambda: "set 1 (2 of 12" in status(page), what="the status to say set 1")
    wait_for(lambda: page.locator(".ck-tile img").first.get_attribute("src") != first, what="new pixels")
    assert page.locator(".ck-tile figcaption").first.inner_text().startswith("cam1 · set 1")
    page.locator(".ck-inspector-info", has_text="cam1 · set 1").wait_for()
    page.locator(".ck-grid").click(position={"x": 3, "y": 3})  # focus the grid for the keyboard
    page.keyboard.press("ArrowDown")
    wait_for(lambda: "set 2 (3 of 12" in status(page), what="the arrow key to step")
    screenshot(page, "stepped")


def test_a_rejected_set_survives_a_reload_shows_in_the_store_and_in_another_tab(app_url, page, context, rig_session):
    open_app(page, app_url)
    other = context.new_page()
    open_app(other, app_url)
    page.get_by_placeholder("reason (e.g. blurry)").fill("blurry")
    page.get_by_placeholder("reason (e.g. blurry)").press("Enter")
    page.get_by_role("button", name="Reject set").click()
    wait_for(lambda: store(rig_session).decisions().rejected_sets == {0: "blurry"}, what="the store to hold it")
    wait_for(lambda: "1 sets" in status(other), timeout=5, what="the other tab to see the decision")
    other.get_by_role("button", name="Next set ▶").click()  # the other tab decides too
    wait_for(lambda: "set 1 (2 of 12" in status(other), what="the other tab on set 1")
    other.get_by_placeholder("reason (e.g. blurry)").fill("dark")
    other.get_by_placeholder("reason (e.g. blurry)").press("Enter")
    other.get_by_role("button", name="Reject set").click()
    wait_for(lambda: store(rig_session).decisions().rejected_sets == {0: "blurry", 1: "dark"},
             what="both tabs' decisions in the store")
    for tab in (page, other):  # after a reload each tab shows both decisions
        tab.reload()
        open_app(tab, app_url)
        wait_for(lambda: "2 sets" in status(tab), what="both rejected sets after reload")
    wait_for(lambda: page.locator(".ck-tile.ck-rejected").count() == 6, what="sets 0 and 1 shown rejected")
    assert "rejected: blurry" in page.locator(".ck-tile figcaption").first.inner_text()
    screenshot(page, "rejected_after_reload")


def _run_count(root) -> int:
    return len(store(root).runs())


def test_disabling_an_edge_changes_the_next_calibrations_graph(app_url, page, rig_session):
    open_app(page, app_url)
    page.get_by_role("button", name="Calibrate", exact=True).click()
    wait_for(lambda: _run_count(rig_session) == 1, timeout=60, what="the first calibration")
    page.locator(".ck-stage", has_text="RMS").wait_for(timeout=10_000)
    first = store(rig_session).runs()[-1]["metrics"]
    a, b = first["tree"][0]
    page.locator(".bk-tab", has_text="Pair graph").click()
    page.get_by_label(f"{a}–{b}").uncheck()
    pair = tuple(sorted((a, b)))
    wait_for(lambda: store(rig_session).decisions().disabled_edges == {pair}, what="the disabled edge in the store")
    page.get_by_role("button", name="Calibrate", exact=True).click()
    wait_for(lambda: _run_count(rig_session) == 2, timeout=60, what="the second calibration")
    second = store(rig_session).runs()[-1]["metrics"]
    assert second["disabled_pairs"] == [list(pair)]
    tree = {tuple(sorted(e)) for e in second["tree"]}
    assert pair not in tree and len(tree) == 2
    assert tree != {tuple(sorted(e)) for e in first["tree"]}
    page.locator(".ck-graph-legend", has_text="2 tree edges").wait_for()
    screenshot(page, "graph_after_edit")


def test_a_corrupt_image_is_flagged_and_the_app_keeps_working(app_url, page):
    open_app(page, app_url)
    page.locator(".ck-title", has_text="1 views could not be read").wait_for()
    page.get_by_role("button", name="Next set ▶").click()
    page.get_by_role("button", name="Next set ▶").click()
    wait_for(lambda: "set 2 (3 of 12" in status(page), what="set 2")
    flagged = page.locator(".ck-tile.ck-flagged")
    wait_for(lambda: flagged.count() == 1, what="the corrupt view flagged")
    assert flagged.inner_text().startswith("cam3 · set 2 · ⚠")
    flagged.click()
    page.locator(".ck-inspector-info", has_text="⚠").wait_for()
    screenshot(page, "corrupt_flagged")
    page.get_by_role("button", name="Next set ▶").click()
    wait_for(lambda: "set 3 (4 of 12" in status(page), what="stepping on after the corrupt view")
    page.get_by_role("button", name="Calibrate", exact=True).click()
    page.locator(".ck-stage", has_text="RMS").wait_for(timeout=60_000)


def test_a_disconnected_graph_shows_a_clear_message(app_url, page):
    open_app(page, app_url)
    page.locator(".bk-tab", has_text="Pair graph").click()
    page.get_by_label("cam1–cam3").uncheck()
    page.get_by_label("cam2–cam3").uncheck()
    page.locator(".ck-graph-alert", has_text="disconnected").wait_for()
    text = text_of(page, ".ck-graph-alert")
    assert "{cam1, cam2} and {cam3}" in text and "Re-enable a pair" in text
    page.get_by_role("button", name="Calibrate", exact=True).click()
    page.locator(".ck-alert", has_text="disconnected").wait_for(timeout=60_000)
    screenshot(page, "disconnected")


def test_a_reload_restores_the_last_calibration_on_its_worst_view(app_url, page, rig_session):
    import numpy as np

    log = ConsoleLog(page)
    open_app(page, app_url)
    page.get_by_role("button", name="Calibrate", exact=True).click()
    wait_for(lambda: _run_count(rig_session) == 1, timeout=60, what="the calibration")
    page.locator(".ck-stage", has_text="RMS").wait_for(timeout=10_000)
    run_id = store(rig_session).runs()[-1]["id"]
    page.reload()
    open_app(page, app_url)
    page.locator(".ck-stage", has_text=f"run {run_id} (restored)").wait_for()
    assert page.get_by_role("button", name="Export").is_enabled()
    page.locator(".bk-tab", has_text="Uncertainty").click()
    page.locator(".ck-std-table", has_text="fx std %").filter(has_text="cam3").wait_for()
    page.locator(".bk-tab", has_text="Reprojection").click()
    summary = page.locator(".ck-overlay-summary p")
    summary.filter(has_text="view RMS").wait_for()
    residuals = np.load(rig_session / ".cellkit" / "runs" / f"{run_id:04d}.npz")["residuals"]
    norms = np.linalg.norm(residuals, axis=-1)
    seen = np.isfinite(norms).sum(axis=-1)
    rms = np.where(seen > 0, np.sqrt(np.nansum(norms ** 2, axis=-1) / np.maximum(seen, 1)), np.nan)
    c, s = np.unravel_index(np.nanargmax(rms), rms.shape)
    assert summary.inner_text().startswith(f"cam{c + 1} · set {s}:"), summary.inner_text()
    first = summary.inner_text()
    page.get_by_role("button", name="Next worse ▶").click()
    wait_for(lambda: summary.inner_text() != first and "view RMS" in summary.inner_text(), what="the next worse view")
    screenshot(page, "reprojection_restored")
    page.get_by_role("button", name="Export").click()
    page.locator(".ck-alert", has_text="Exported cellkit").wait_for()
    assert (rig_session / ".cellkit" / "exports" / "calibration.json").is_file()
    page.goto(app_url + "?view=rig")  # the 3-D rig has its own page (the only one that loads vtk.js)
    page.locator(".ck-rig-note", has_text="3 cameras").wait_for(timeout=60_000)
    page.locator("canvas").first.wait_for()
    time.sleep(0.5)
    screenshot(page, "rig_page")
    assert log.errors == []
