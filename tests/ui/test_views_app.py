"""The view-selection app in headless Chromium: load, arrow keys, playback, timeline clicks."""

from __future__ import annotations

import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from ui_support import ConsoleLog, free_port, listens, screenshot, served, wait_for

pytestmark = pytest.mark.ui

REPO = Path(__file__).parents[2]
SAMPLE = REPO / "sample_data"


def timeline_xy(page, index: int, n_frames: int = 48) -> dict:
    """Where frame ``index`` of the timeline is on the page (the whole clip shown: frames side by side)."""
    frame = page.locator(".ck-timeline-frame")
    frame.scroll_into_view_if_needed()
    box = frame.bounding_box()
    return {"x": box["x"] + (index + 0.5) * box["width"] / n_frames, "y": box["y"] + box["height"] / 2}


@pytest.fixture(scope="module")
def people_session(tmp_path_factory) -> Path:
    from cellkit.core.synth.people import synthesize_people
    from cellkit.io.synth.people import write_people_dataset

    data = synthesize_people(seed=6, n_users=2, frames_per_zone=6)  # 48 labelled frames
    return write_people_dataset(tmp_path_factory.mktemp("ui-views") / "people", data)


@pytest.fixture
def app_url(people_session):
    import panel as pn

    from cellkit.widgets.people.views.tile_route import tile_patterns
    from cellkit.widgets.people.views.views_page import views_app

    port = free_port()
    pn.serve({"/": lambda: views_app(people_session, n_folds=2, n_estimators=5, tile_route=True)}, port=port,
             address="127.0.0.1", threaded=True, show=False, websocket_origin=[f"127.0.0.1:{port}"],
             extra_patterns=tile_patterns())
    wait_for(lambda: listens(port), timeout=20, what="the server to listen")
    return f"http://127.0.0.1:{port}/"


def all_pictures_shown(page) -> bool:
    """Every view's picture is loaded and decoded (the views live in a shadow root)."""
    return page.locator(".ck-view img").evaluate_all("imgs => imgs.length > 0 && imgs.every(i => i.complete && "
                                                     "i.naturalWidth > 0)")


def status(page) -> str:
    return page.locator(".ck-views-status").inner_text()


def open_app(page, url: str) -> None:
    page.goto(url)
    page.locator(".ck-view").first.wait_for(timeout=120_000)  # the first open trains the forests


def test_cellkit_serve_views_loads_pose2sim_trial_without_console_errors(page, tmp_path):
    port = free_port()
    out = tmp_path / "serve.log"
    command = [sys.executable, "-m", "cellkit", "serve", "views", str(SAMPLE / "pose2sim_trial"), "--calibration",
               str(SAMPLE / "pose2sim_calibration" / "Calib_qualisys.toml"), "--port", str(port), "--liveness"]
    with served(command, port, out):
        log = ConsoleLog(page)
        open_app(page, f"http://127.0.0.1:{port}/")
        page.locator(".ck-title", has_text="pose2sim_trial · 4 cameras · 100 frames").wait_for()
        wait_for(lambda: page.locator(".ck-view").count() == 4, what="four views")
        assert "the session has no labels" in status(page)
        assert page.title() == "cellkit · view selection"
        time.sleep(0.5)  # late errors still count
        screenshot(page, "views_pose2sim_trial")
        assert log.errors == []
        assert "Traceback" not in out.read_text()


def test_panel_serve_apps_views_with_the_tile_route_plugin(page, people_session, tmp_path):
    port = free_port()
    out = tmp_path / "panel.log"
    command = [sys.executable, "-m", "panel", "serve", str(REPO / "apps" / "views.py"), "--plugins",
               "cellkit.widgets.people.views.tile_route", "--port", str(port), "--address", "127.0.0.1",
               "--allow-websocket-origin", f"127.0.0.1:{port}", "--liveness",
               "--args", str(people_session), "--folds", "2", "--trees", "5", "--tile-route"]
    with served(command, port, out, cwd=tmp_path):
        log = ConsoleLog(page)
        open_app(page, f"http://127.0.0.1:{port}/views")
        wait_for(lambda: status(page).startswith("frame 0 (1 of 48)"), what="frame 0")
        assert page.locator(".ck-view img").first.get_attribute("src").startswith("cellkit-tiles/")
        wait_for(lambda: all_pictures_shown(page), what="the pictures over the plugin's route")
        assert log.errors == [] and "Traceback" not in out.read_text()


def test_arrow_keys_step_and_space_plays(app_url, page):
    log = ConsoleLog(page)
    asked: list[str] = []
    page.on("request", lambda request: asked.append(request.url))
    open_app(page, app_url)
    wait_for(lambda: status(page).startswith("frame 0 (1 of 48)"), what="frame 0")
    # before any key: the browser has asked for frame index 1 of every camera (ahead), and it got them
    # 60 s: with both cores busy elsewhere, the server's first frame and its ahead list took over 20 s
    wait_for(lambda: len({u for u in asked if u.endswith("/1.jpg") and "cellkit-tiles/" in u}) == 6,
             timeout=60.0, what="the next frame's six pictures fetched ahead")
    first = page.locator(".ck-view img").first.get_attribute("src")
    page.keyboard.press("ArrowRight")
    wait_for(lambda: status(page).startswith("frame 1 (2 of 48)"), what="the arrow key to step")
    src = page.locator(".ck-view img").first.get_attribute("src")
    assert src != first and src.startswith("cellkit-tiles/")  # the pictures come over HTTP, beside the websocket
    wait_for(lambda: all_pictures_shown(page), what="the pictures to load")
    with urllib.request.urlopen(app_url + src, timeout=10) as reply:
        assert reply.headers["Content-Type"] == "image/jpeg" and reply.read(3) == b"\xff\xd8\xff"
    token = src.split("/")[1]
    for wrong in (src.replace(token, "x" * len(token)), src.replace("/0.jpg", "/999.jpg").replace("/1.jpg", "/999.jpg")):
        with pytest.raises(urllib.error.HTTPError) as err:  # another page's token, a frame the clip lacks
            urllib.request.urlopen(app_url + wrong, timeout=10)
        err.value.close()  # (an HTTPError holds the reply open)
        assert err.value.code == 404
    page.keyboard.press("Shift+ArrowRight")
    wait_for(lambda: status(page).startswith("frame 11 (12 of 48)"), what="Shift+arrow to step 10")
    page.keyboard.press("ArrowLeft")
    wait_for(lambda: status(page).startswith("frame 10 "), what="the left arrow to step back")
    page.keyboard.press(" ")
    wait_for(lambda: int(status(page).split()[1]) >= 12, timeout=10, what="playback to move on")
    page.keyboard.press(" ")
    time.sleep(0.6)
    paused = status(page)
    time.sleep(0.6)
    assert status(page) == paused  # stopped
    screenshot(page, "views_synthetic_cell")
    assert log.errors == []


def test_clicking_the_timeline_jumps_to_the_frame(app_url, page):
    open_app(page, app_url)
    wait_for(lambda: status(page).startswith("frame 0 "), what="frame 0")
    for index in (37, 5, 44):  # one click after the other
        xy = timeline_xy(page, index)
        page.mouse.click(xy["x"], xy["y"])
        wait_for(lambda: status(page).startswith(f"frame {index} ({index + 1} of 48)"), what=f"a jump to frame {index}")
    xy = timeline_xy(page, 20)
    page.mouse.dblclick(xy["x"], xy["y"])
    wait_for(lambda: status(page).startswith("frame 20 (21 of 48)"), what="a double click to jump to frame 20")
    page.keyboard.press("n")  # the next frame whose selection disagrees with its labels, if any
    time.sleep(0.5)
    assert status(page).startswith("frame ")
    # the drift check ran on in the background after the page came up: its verdicts are there now
    page.locator(".ck-health-table").wait_for(timeout=60_000)
    assert not page.locator("div.ck-camera-health-progress").is_visible()  # the progress bar went
    screenshot(page, "views_timeline_jump")


def test_the_tile_route_asks_for_the_pages_login():
    """Under Panel's --basic-auth a picture needs the login too (the token alone is not enough)."""
    import panel as pn

    from cellkit.widgets.people.views.tile_route import tile_patterns

    port = free_port()
    pn.serve({"/": lambda: pn.pane.Markdown("a page")}, port=port, address="127.0.0.1", threaded=True, show=False,
             websocket_origin=[f"127.0.0.1:{port}"], basic_auth="a-long-password", cookie_secret="cellkit-test-secret",
             extra_patterns=tile_patterns())
    wait_for(lambda: listens(port), timeout=20, what="the server to listen")
    url = f"http://127.0.0.1:{port}/cellkit-tiles/{'x' * 24}/0/0.jpg"
    with urllib.request.urlopen(url, timeout=10) as reply:  # redirected to the login page, not served
        assert "/login" in reply.geturl() and reply.headers["Content-Type"].startswith("text/html")
