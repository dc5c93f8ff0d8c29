"""The zones app for a team, in headless Chromium, served with a login (``--basic-auth``) and a coordinator:
the annotator is the login, not the address; one annotator in two pages is warned; only the coordinator
changes 'Labels per frame', and raising it hands the frames labelled once to the others; Space works after
an auto-advance skipped frames; the overview says who labelled what."""

from __future__ import annotations

import pytest
from people_sessions import people_session
from ui_support import screenshot, wait_for
from zones_support import LABEL, Served, acks, log_in, press, status, store_of, unexpected_tracebacks

pytestmark = pytest.mark.ui

PASSWORD = "cell-team-pw"


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    folder = tmp_path_factory.mktemp("zones-team")
    root = people_session(folder / "cell", users=2, frames_per_zone=16)  # 128 frames
    server = Served(root, folder / "serve.log", ["--basic-auth", PASSWORD, "--cookie-secret", "team-test-secret",
                                                 "--coordinator", "cat"]).start()
    yield server
    server.stop()
    assert unexpected_tracebacks(server.log.read_text()) == []


@pytest.fixture
def new_page(browser):
    """Pages in browser contexts of their own (each its own login), closed after the test."""
    contexts = []

    def make():
        contexts.append(browser.new_context(viewport={"width": 1500, "height": 1000}))
        return contexts[-1].new_page()

    yield make
    for c in contexts:
        c.close()


def test_space_after_an_auto_advance_skip_carries_your_last_label(served, new_page):
    frames = list(range(128))
    with store_of(served) as store:
        for f in range(24):
            store.record_label("sam", f, "2")
        assert store.claim("tom", frames, after=25) == 25  # tom holds 25-49
        assert store.claim("sam", frames) == 24  # sam holds frame 24 alone (25 is tom's)
    page = new_page()
    log_in(page, served, "sam", PASSWORD)
    wait_for(lambda: "frame 24 " in status(page), what="sam's place")
    assert LABEL.search(press(page, "3")["status"]).groups() == ("24", "3")
    wait_for(lambda: "frame 50 " in status(page), what="the skip past tom's frames")
    assert press(page, " ")["status"] == "frame 50 → zone 3 ✓ saved (as frame 24)"
    with store_of(served) as store:
        assert store.labels("sam")[50] == "3"


def test_the_login_is_the_annotator_and_two_pages_of_one_are_warned(served, new_page):
    page = new_page()
    log_in(page, served, "cat", PASSWORD, annotator="mallory")  # the address names someone else
    assert page.locator(".ck-annotator").inner_text() == "cat"
    assert "signed in" in page.locator(".ck-identity").inner_text()
    assert page.get_by_text("Signed in as cat: the address's annotator name is not used").is_visible()
    assert page.locator(".ck-name").count() == 0  # no name to type with a login
    assert page.locator(".ck-twice").is_hidden()
    second = page.context.new_page()  # the same login in another tab
    second.goto(served.url())
    second.locator(".ck-annotator", has_text="cat").wait_for(timeout=60_000)
    for p in (page, second):
        p.get_by_text("has this app open in 2 pages").wait_for(timeout=20_000)
    screenshot(page, "zones_twice")
    second.close()
    page.get_by_text("has this app open in 2 pages").wait_for(state="hidden", timeout=20_000)


def test_only_the_coordinator_raises_the_labels_per_frame_which_hands_out_frames_labelled_once(served, new_page):
    dan, eve, cat = new_page(), new_page(), new_page()
    for p, who in ((dan, "dan"), (eve, "eve"), (cat, "cat")):
        log_in(p, served, who, PASSWORD)
    assert dan.locator(".ck-overlap input").is_disabled() and eve.locator(".ck-overlap input").is_disabled()
    assert "set by the coordinator (cat)" in dan.locator(".ck-overlap-text").inner_text()
    assert cat.locator(".ck-overlap input").is_enabled()
    dan_frames = [int(LABEL.search(press(dan, k)["status"]).group(1)) for k in "123"]
    for k in "44":
        press(eve, k)
    with store_of(served) as store:
        assert store.overlap == 1
        assert not set(store.labels("eve")) & set(dan_frames)
    field = cat.locator(".ck-overlap input")
    field.fill("2")
    field.press("Enter")
    with store_of(served) as store:
        wait_for(lambda: store.overlap == 2, what="the coordinator's setting in the store")
    wait_for(lambda: eve.locator(".ck-overlap input").input_value() == "2", what="eve's page following")
    # eve labels the frame she is on; from then on she is handed frames others had labelled once
    with store_of(served) as store:
        once = {f for (f, a) in store.labels() if a != "eve"}
    press(eve, "1")
    got = [int(LABEL.search(press(eve, k)["status"]).group(1)) for k in "1234"]
    assert set(got) <= once, (got, sorted(once))
    with store_of(served) as store:
        labels = store.labels()
    assert all((f, "eve") in labels for f in got)
    twice = len({f for (f, _) in labels if sum(1 for (f2, _) in labels if f2 == f) >= 2})
    assert twice == len(got)
    eve.locator(".bk-tab", has_text="Overview").click()
    row = eve.locator(".ck-overview-row[data-annotator='dan']")
    row.wait_for(timeout=20_000)
    assert row.locator("td").nth(1).inner_text() == "3"
    assert eve.locator(".ck-overview-summary").inner_text().startswith(f"{twice} of 128 frames have 2 labels")
    screenshot(eve, "zones_overview")
    assert acks(dan) and acks(eve)
