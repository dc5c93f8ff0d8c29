"""The view-selection app in headless Chromium: load, arrow keys, playback, timeline clicks, legends.

The tests wait for what the page says it has done (the status line, the key badge's acknowledgement, the
grid's ``data-ahead-*`` counts), never for time alone, with timeouts long enough for a machine whose cores
are busy elsewhere. (A ``wait_for`` predicate must call Playwright: the sync API delivers the page's events,
e.g. ``page.on("request")``, only while one of its calls runs, never during ``time.sleep``.)
"""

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


def ahead(page) -> dict:
    """How far the browser is with the next frames' pictures (the views grid's data-ahead-* counts)."""
    grid = page.locator(".ck-views")
    return {k: int(grid.get_attribute(f"data-ahead-{k}") or 0) for k in ("wanted", "asked", "ready")}


def keys_done(page, text: str) -> bool:
    """The key badge acknowledges every press, the last one with ``text``."""
    badge = page.locator(".ck-keys")
    return badge.get_attribute("data-pending") == "0" and badge.inner_text().strip() == text


def overlapping_names(page) -> list:
    """Camera names in the 3-D sketch that overlap another name, or a line of another camera's frustum, on
    screen: [name, what it overlaps] (a frustum is 8 lines, in the order of the names)."""
    return page.locator(".ck-sketch").evaluate("""svg => {
      const texts = [...svg.querySelectorAll('text')].filter(t => t.style.display !== 'none' && t.textContent);
      const frusta = svg.querySelector('.ck-sketch-frusta');
      const lines = [...frusta.children].filter(l => l.style.display !== 'none');
      const per = lines.length / texts.length, m = svg.getScreenCTM();
      const at = (x, y) => { const p = svg.createSVGPoint(); p.x = x; p.y = y; return p.matrixTransform(m); };
      const boxes = texts.map(t => t.getBoundingClientRect());
      const out = [];
      boxes.forEach((p, i) => {
        boxes.forEach((q, j) => {
          if (j > i && p.left < q.right && q.left < p.right && p.top < q.bottom && q.top < p.bottom)
            out.push([texts[i].textContent, texts[j].textContent]);
        });
        lines.forEach((l, k) => {  // a segment crossing the box: sampled along its length
          const j = Math.floor(k / per);
          if (j === i) return;
          const a = at(+l.getAttribute('x1'), +l.getAttribute('y1'));
          const b = at(+l.getAttribute('x2'), +l.getAttribute('y2'));
          for (let s = 0; s <= 1.0001; s += 0.02) {
            const x = a.x + s * (b.x - a.x), y = a.y + s * (b.y - a.y);
            if (x > p.left && x < p.right && y > p.top && y < p.bottom) {
              out.push([texts[i].textContent, 'frustum of ' + texts[j].textContent]);
              break;
            }
          }
        });
      });
      return out;
    }""")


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
    # before any key: the browser holds the next frames' pictures (1, 2 and 47 of every camera) decoded
    wait_for(lambda: (lambda a: a["wanted"] == 18 and a["ready"] == 18)(ahead(page)), timeout=120,
             what="the next frames' 18 pictures fetched ahead and decoded")
    assert len({u for u in asked if u.endswith("/1.jpg") and "cellkit-tiles/" in u}) == 6  # frame index 1's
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
    wait_for(lambda: int(status(page).split()[1]) >= 12, timeout=60, what="playback to move on")
    page.keyboard.press(" ")
    # the server acknowledges the pause after every step it took before it; the page then stays put
    wait_for(lambda: keys_done(page, "paused"), timeout=60, what="the pause to be acknowledged")
    paused = status(page)
    page.wait_for_timeout(1200)  # (playback steps 5 frames a second)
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


def test_the_3d_colours_and_the_camera_health_columns_have_a_legend_and_names_do_not_overlap(app_url, page):
    from cellkit.widgets.people.skeleton_view import CAMERA, HIGHLIGHT, LEFT, MIDDLE, RIGHT, SELECTED
    from cellkit.widgets.people.views.camera_health import COLUMNS, STATUSES

    log = ConsoleLog(page)
    open_app(page, app_url)
    wait_for(lambda: status(page).startswith("frame 0 "), what="frame 0")
    legend = page.locator(".ck-legend-3d")
    shown = dict(zip(legend.locator(".ck-legend-item").evaluate_all("items => items.map(i => i.dataset.color)"),
                     legend.locator(".ck-legend-item").all_inner_texts()))
    for color, meaning in ((SELECTED, "selected camera"), (HIGHLIGHT, "highlighted camera"), (CAMERA, "other camera"),
                           (LEFT, "left side"), (RIGHT, "right side"), (MIDDLE, "head and trunk")):
        assert meaning in shown.get(color, ""), (color, meaning, shown)  # each colour drawn is named
    assert page.locator(".ck-sketch text").count() == 6  # the six cameras' names
    wait_for(lambda: overlapping_names(page) == [], timeout=30, what="the camera names apart")
    page.locator(".ck-view").nth(1).click()  # highlighting a camera keeps them apart
    wait_for(lambda: page.locator(".ck-view-picked").count() == 1, timeout=30, what="a camera highlighted")
    page.wait_for_timeout(300)
    assert overlapping_names(page) == []
    page.locator(".ck-health-table").wait_for(timeout=120_000)  # the drift check runs on in the background
    key = wait_for(lambda: page.locator(".ck-health-key").inner_text(), timeout=30, what="the camera health legend")
    headers = page.locator(".ck-health-table th").all_inner_texts()
    for name, _ in COLUMNS:
        assert all(part in headers for part in name.split(", ")) and name in key  # a real column, explained
    for name, _ in STATUSES:
        assert f"{name}:" in key
    screenshot(page, "views_legends")
    assert log.errors == []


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
