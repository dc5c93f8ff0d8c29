"""The zones app in headless Chromium, served by ``cellkit serve zones`` as a real process: label from the
keyboard and reload, two pages at once, agreement of two annotators, draw and edit a zone on the plan
(a lost connection: test_zones_offline.py; logins, coordinator and Space after a skip: test_zones_team.py)."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from people_sessions import people_session
from ui_support import ConsoleLog, screenshot, wait_for
from zones_support import LABEL, Served, acks, open_page, press, status, store_of, unexpected_tracebacks

pytestmark = pytest.mark.ui


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    folder = tmp_path_factory.mktemp("zones-ui")
    root = people_session(folder / "cell", users=2, frames_per_zone=16)  # 128 frames: room for every test
    server = Served(root, folder / "serve.log").start()
    yield server
    server.stop()
    assert unexpected_tracebacks(server.log.read_text()) == []


def test_agreement_of_two_annotators_is_shown(served, page, context):
    # First in this module: it needs frames nobody labelled yet, so that the two get the same ones.
    with store_of(served) as store:
        assert store.labels() == {}, "the agreement test must run on a fresh session"
        store.set_overlap(2)  # both annotators get the same frames
    try:
        other = context.new_page()
        open_page(page, served, "cat")
        open_page(other, served, "dan")
        for key_a, key_b in zip("112233", "112243"):
            press(page, key_a)
            press(other, key_b)
        page.locator(".bk-tab", has_text="Agreement").click()
        kappa = page.locator(".ck-kappa")
        wait_for(lambda: kappa.count() and kappa.inner_text() != "", what="the kappa")
        with store_of(served) as store:
            labels = store.labels()
        both = sorted(f for (f, a) in labels if a == "cat" and (f, "dan") in labels)
        assert len(both) == 6
        text = page.locator(".ck-summary").inner_text()
        assert "Cohen's kappa" in text and "6 frames labelled by at least two" in text
        # by hand: p_o = 5/6, p_e = (2*2 + 2*2 + 2*1 + 0*1) / 36 = 10/36, kappa = (30 - 10) / (36 - 10)
        assert float(kappa.inner_text()) == pytest.approx(20 / 26, abs=1e-3)
        screenshot(page, "zones_agreement")
        other.close()
    finally:
        with store_of(served) as store:
            store.set_overlap(1)


def test_ten_frames_labelled_from_the_keyboard_survive_a_reload(served, page):
    log = ConsoleLog(page)
    failed = []
    page.on("requestfailed", lambda request: failed.append(request.url))
    open_page(page, served, "kim")
    keys = "1122334412"
    done = []
    for key in keys:
        ack = press(page, key)
        frame, zone = LABEL.search(ack["status"]).groups()
        done.append((int(frame), zone))
    assert [z for _, z in done] == list(keys)
    with store_of(served) as store:
        assert store.labels("kim") == dict(done)  # committed before acknowledged
    wait_for(lambda: "you: 10 labelled" in status(page), what="the count of labels")
    place = int(re.search(r"frame (\d+)", status(page)).group(1))
    screenshot(page, "zones_labelled")
    page.reload()
    page.locator(".ck-tile").first.wait_for(timeout=60_000)
    wait_for(lambda: f"frame {place} " in status(page), what="the annotator's place after the reload")
    page.keyboard.press("ArrowLeft")
    wait_for(lambda: f"frame {done[-1][0]} " in status(page) and "zone 2" in status(page) and "✓ saved" in status(page),
             what="the last label shown after the reload")
    time.sleep(0.5)
    screenshot(page, "zones_reloaded")
    assert log.errors == [], failed


def test_two_pages_labelling_at_once_lose_nothing_and_get_different_frames(served, page, context):
    other = context.new_page()
    open_page(page, served, "ann")
    open_page(other, served, "ben")
    for i in range(6):  # interleaved, without waiting for the other page
        page.keyboard.press("1")
        other.keyboard.press("2")
    wait_for(lambda: len(acks(page)) == 6 and len(acks(other)) == 6, what="twelve acknowledgements")
    with store_of(served) as store:
        ann, ben = store.labels("ann"), store.labels("ben")
    assert len(ann) == 6 and len(ben) == 6 and set(ann).isdisjoint(ben), (ann, ben, acks(page), acks(other))
    assert set(ann.values()) == {"1"} and set(ben.values()) == {"2"}
    shown = {int(LABEL.search(a["status"]).group(1)) for a in acks(page)}
    assert shown == set(ann)

    def ben_holds() -> bool:
        with store_of(served) as store:
            return any("ben" in who for who in store.holders().values())

    assert ben_holds()
    other.goto("about:blank")  # ben leaves (pagehide): his frames go back when Panel ends his session (seconds; leases last 120 s)
    wait_for(lambda: not ben_holds(), timeout=30, what="ben's frames to go back when his page closed")
    other.close()


_FRAME_JS = """
() => {
  for (const v of Bokeh.index.all_views()) {
    if (v.model.type !== 'Figure' || !v.model.title.text.startsWith('plan')) continue;
    const f = v.frame, r = v.canvas_view.el.getBoundingClientRect();
    return {frame: [r.left + f.bbox.left, r.top + f.bbox.top, f.bbox.width, f.bbox.height],
            x: [f.x_range.start, f.x_range.end], y: [f.y_range.start, f.y_range.end]};
  }
  return null;
}
"""


_ZONE_JS = """
(name) => {
  for (const v of Bokeh.index.all_views()) {
    if (v.model.type !== 'Figure' || !v.model.title.text.startsWith('plan')) continue;
    if (v.el && !v.el.isConnected) continue;  // a figure replaced by a newer one (bokeh#10670) is not shown
    for (const r of v.model.renderers) {
      const data = r.data_source && r.data_source.data;
      if (!data || !data.name || !data.xs) continue;
      const i = Array.from(data.name).indexOf(name);
      if (i >= 0) return Array.from(data.xs[i]).map((x, j) => [x, data.ys[i][j]]);
    }
  }
  return null;
}
"""


def shown_polygon(page, name: str):
    """The corners of zone ``name`` as the page's plan figure holds them (None when not drawn)."""
    return page.evaluate(_ZONE_JS, name)


def plan_to_page(page):
    """A function plan (x, y) mm -> page (x, y) px, from the plan figure's frame and ranges as drawn."""
    geometry = wait_for(lambda: page.evaluate(_FRAME_JS), what="the plan figure")
    (left, top, width, height), (x0, x1), (y0, y1) = geometry["frame"], geometry["x"], geometry["y"]
    return lambda x, y: (left + (x - x0) / (x1 - x0) * width, top + (y1 - y) / (y1 - y0) * height)


def test_a_zone_drawn_by_taps_on_the_plan_is_saved_and_its_corners_move(served, page):
    open_page(page, served, "eve")
    page.locator(".bk-tab", has_text="Zones").click()
    to_page = plan_to_page(page)
    page.get_by_role("button", name="Draw").click()
    corners = [(-400.0, -400.0), (400.0, -400.0), (400.0, 400.0), (-400.0, 400.0)]
    for x, y in corners:
        page.mouse.click(*to_page(x, y))
        time.sleep(0.4)  # taps closer than 300 ms are a double tap
    page.get_by_role("button", name="Finish").click()
    page.locator(".ck-zone-note", has_text="zone 5 added").wait_for(timeout=20_000)
    with store_of(served) as store:
        zone = next(z for z in store.zones() if z.name == "5")
    assert np.asarray(zone.plan) == pytest.approx(np.asarray(corners), abs=30.0)  # a pixel or two off the taps
    assert '"5"' in (served.root / "zones.json").read_text()
    screenshot(page, "zones_drawn")
    # Another page moves the zone: this page's poll brings it in as a new figure (bokeh#10670), whose
    # corners still show and move with the edit tool.
    shifted = [(x + 600.0, y) for x, y in zone.plan]
    with store_of(served) as store:
        store.save_zone(zone.with_polygon("plan", shifted))
    wait_for(lambda: (shown_polygon(page, "5") or [[0]])[0][0] == pytest.approx(shifted[0][0]),
             what="the zone moved by the other page on this page's plan")
    time.sleep(0.5)  # the new figure settles
    to_page = plan_to_page(page)
    page.locator(".bk-tool-icon-poly-edit").first.click()
    page.mouse.move(*to_page(600.0, 0.0))
    page.mouse.down()
    time.sleep(0.6)  # a press shows the corners
    page.mouse.up()
    time.sleep(0.5)
    vx, vy = to_page(*shifted[2])
    page.mouse.move(vx, vy)
    page.mouse.down()
    page.mouse.move(vx + 40, vy + 30, steps=6)
    page.mouse.up()

    def corner():
        with store_of(served) as store:
            return next(z for z in store.zones() if z.name == "5").plan[2]

    wait_for(lambda: abs(corner()[0] - shifted[2][0]) > 100, timeout=15, what="the dragged corner in the store")
    assert corner()[1] < shifted[2][1] - 100  # dragged down on the page: smaller plan y
    screenshot(page, "zones_edited")
