"""The calibration review app in headless Chromium: load, step, reject, reload, edit the graph, recalibrate,
bulk actions with preview and undo, the Export download; nothing fetched from other hosts."""

from __future__ import annotations

import re
import sys
import time
import urllib.request
from pathlib import Path
from urllib.parse import urlsplit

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


def block_other_hosts(context) -> list[str]:
    """Abort every request of ``context`` to a host other than this machine; returns the list of their URLs
    (the app must serve every script, style sheet and font itself: it is used offline)."""
    asked: list[str] = []

    def handle(route) -> None:
        url = route.request.url
        parts = urlsplit(url)
        if parts.scheme in ("data", "blob") or parts.hostname in ("127.0.0.1", "localhost"):
            route.continue_()
        else:
            asked.append(url)
            route.abort()

    context.route("**/*", handle)
    return asked


APP = Path(__file__).parents[2] / "apps" / "calibrate.py"


@pytest.mark.parametrize("how", ["cellkit serve", "panel serve"])
def test_served_the_page_loads_everything_from_this_server_without_console_errors(rig_session, page, tmp_path, how):
    clear_store(rig_session)
    elsewhere = block_other_hosts(page.context)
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
        # every tab, bulk previews (alerts), and alerts that change while their tab is hidden: each pane fetches
        # its own style sheets when it is drawn
        page.get_by_role("button", name="Reject all blurry…").click()
        page.locator(".ck-bulk-preview", has_text="No view is blurry").wait_for()
        for tab in ("Reprojection", "Pair graph", "Uncertainty", "Runs", "Pair graph"):
            page.locator(".bk-tab", has_text=tab).click()
            page.locator(".bk-tab.bk-active", has_text=tab).wait_for()
        page.get_by_label("cam1–cam3").uncheck()
        page.get_by_label("cam2–cam3").uncheck()
        page.locator(".ck-graph-alert", has_text="disconnected").wait_for()
        page.locator(".bk-tab", has_text="Curate").click()
        page.get_by_label("N", exact=True).fill("1")
        page.get_by_label("N", exact=True).press("Enter")
        page.get_by_role("button", name="Keep best N per cell…").click()
        page.get_by_role("button", name=re.compile("^Apply anyway")).click()
        wait_for(lambda: store(rig_session).decisions().rejected_views, what="the bulk action stored")
        page.locator(".bk-tab", has_text="Pair graph").click()
        page.locator(".ck-graph-alert", has_text="Rejections left too few sets").wait_for()
        page.locator(".bk-tab", has_text="Curate").click()
        page.get_by_role("button", name="Undo").click()
        wait_for(lambda: store(rig_session).decisions().rejected_views == {}, what="the undo stored")
        page.locator(".ck-status", has_text="0 views rejected").wait_for()
        url = f"http://127.0.0.1:{port}{path}"
        with urllib.request.urlopen(url, timeout=30) as answer:  # vtk.js only on the rig page
            assert "vtk.js" not in answer.read().decode()
        with urllib.request.urlopen(url + "?view=rig", timeout=60) as answer:
            assert "vtk.js" in answer.read().decode()
        page.goto(url + "?view=rig")  # the page that loads vtk.js (no calibration yet: it says so)
        page.locator(".ck-rig-note", has_text="No calibration yet").wait_for(timeout=60_000)
        time.sleep(0.5)  # late errors (deferred scripts) still count
        screenshot(page, f"app_loaded_{how.split()[0]}")
        assert elsewhere == []  # also a console error each: name them first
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


def test_a_reload_restores_the_last_calibration_on_its_worst_view(app_url, page, rig_session, tmp_path):
    import numpy as np

    from cellkit.io.calibration_file import read_calibration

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
    with page.expect_download() as download:  # a download to the browser, nothing written on the server
        page.get_by_role("button", name="Export").click()
    assert download.value.suggested_filename == "calibration.json"
    saved = tmp_path / download.value.suggested_filename
    download.value.save_as(saved)
    assert read_calibration(saved).names == ["cam1", "cam2", "cam3"]
    assert not (rig_session / ".cellkit" / "exports").exists()
    page.goto(app_url + "?view=rig")  # the 3-D rig has its own page (the only one that loads vtk.js)
    page.locator(".ck-rig-note", has_text="3 cameras").wait_for(timeout=60_000)
    page.locator("canvas").first.wait_for()
    time.sleep(0.5)
    screenshot(page, "rig_page")
    assert log.errors == []


def test_a_bulk_action_is_previewed_confirmed_and_undone_and_names_the_cameras_it_cuts_off(app_url, page, rig_session):
    """Issue 19: "Keep best N per cell" rejected dozens of views at once, with no preview, confirmation or undo,
    and cut the pair graph; and "Reject all blurry" did nothing visible."""
    from cellkit.io.calib.store import Decisions
    from cellkit.widgets.calib.curation import graph_groups

    open_app(page, app_url)
    page.get_by_role("button", name="Reject all blurry…").click()
    page.locator(".ck-bulk-preview", has_text="No view is blurry by this rule").wait_for()
    page.get_by_label("N", exact=True).fill("2")
    page.get_by_label("N", exact=True).press("Enter")
    page.get_by_role("button", name="Keep best N per cell…").click()
    preview = page.locator(".ck-bulk-preview", has_text="Keep best 2 per cell")
    preview.wait_for()
    text = text_of(page, ".ck-bulk-preview")
    assert "rejects 23 views" in text and "cam3 would share no pair" in text, text
    assert store(rig_session).decisions() == Decisions()  # a preview changes nothing
    assert page.get_by_role("button", name="Apply anyway (cuts off cam3)").is_visible()
    page.get_by_role("button", name="Apply, keeping the graph connected (22 views)").click()
    wait_for(lambda: len(store(rig_session).decisions().rejected_views) == 22, what="22 views rejected in the store")
    wait_for(lambda: "22 views rejected" in status(page), what="the status to count them")
    assert len(graph_groups(page_observations(rig_session), store(rig_session).decisions())) == 1
    screenshot(page, "bulk_applied")
    page.get_by_role("button", name="Undo").click()
    wait_for(lambda: store(rig_session).decisions() == Decisions(), what="the undo in the store")
    wait_for(lambda: "0 sets and 0 views rejected" in status(page), what="the status after the undo")
    # applied anyway, the pair graph says which pair the rejections thinned (it is still listed)
    page.get_by_role("button", name="Keep best N per cell…").click()
    page.get_by_role("button", name="Apply anyway (cuts off cam3)").click()
    wait_for(lambda: len(store(rig_session).decisions().rejected_views) == 23, what="23 views rejected")
    page.locator(".bk-tab", has_text="Pair graph").click()
    page.locator(".ck-graph-alert", has_text="Rejections left too few sets").filter(has_text="cam3").wait_for()
    page.locator(".bk-tab", has_text="Curate").click()
    page.get_by_role("button", name="Undo").click()
    wait_for(lambda: store(rig_session).decisions() == Decisions(), what="the second undo")
    # the page shows it too before the test ends (the server is still writing to a page closed earlier)
    page.locator(".ck-bulk-done", has_text="Undone: Keep best 2 per cell (23 views back").wait_for()


def page_observations(root):
    from cellkit.widgets.calib.review_page import open_review

    return open_review(root).observations


def test_reject_view_right_after_typing_a_reason_leaves_no_server_traceback(rig_session, page, tmp_path):
    """Issue 19: a click that arrived while the reason box's change was pending ran without the document lock,
    and the corner inspector's redraw raised ``_pending_writes should be non-None``."""
    clear_store(rig_session)
    port = free_port()
    out = tmp_path / "serve.log"
    command = [sys.executable, "-m", "cellkit", "serve", "calibrate", str(rig_session), "--port", str(port),
               "--liveness", "--no-3d"]
    with served(command, port, out):
        open_app(page, f"http://127.0.0.1:{port}/")
        buttons = page.get_by_role("button", name="Reject view")  # the curator's, then the inspector's
        for s, button in ((1, buttons.first), (2, buttons.last), (3, buttons.first), (4, buttons.last)):
            page.get_by_role("button", name="Next set ▶").click()
            wait_for(lambda: f"set {s} ({s + 1} of 12" in status(page), what=f"the status to say set {s}")
            page.locator(".ck-inspector-info", has_text=f"set {s} ·").wait_for()
            page.get_by_placeholder("reason (e.g. blurry)").fill(f"glare {s}")  # sent when the box loses focus
            button.click()
            wait_for(lambda: store(rig_session).decisions().view_rejected("cam1", s), what=f"set {s} rejected")
            page.locator(".ck-inspector-info", has_text=f"set {s} ·").filter(has_text="view rejected").wait_for()
        assert store(rig_session).decisions().rejected_views[("cam1", 1)] == "glare 1"
        assert "Traceback" not in out.read_text(), out.read_text()[-3000:]
