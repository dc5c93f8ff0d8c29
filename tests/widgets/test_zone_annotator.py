"""ZoneAnnotator, AgreementReport, KeyListener and the zones page without a browser."""

from __future__ import annotations

import pytest
from people_sessions import people_session

from cellkit.core.people.labeling.agreement import cohen_kappa, confusion_matrix
from cellkit.io.people.keypoints import read_labels
from cellkit.io.people.label_store import LabelStore
from cellkit.widgets.people.zones.agreement_report import AgreementReport
from cellkit.widgets.keyboard import KeyListener
from cellkit.widgets.people.zones.zone_annotator import ZoneAnnotator
from cellkit.widgets.people.zones.zones_page import annotator_page, open_zones, zones_app


@pytest.fixture
def opened(tmp_path):
    import panel as pn

    root = people_session(tmp_path / "cell")
    session, store = open_zones(root)
    yield session, store
    store.close()
    pn.state.cache.clear()


def press(app: ZoneAnnotator, key: str, modifiers=()) -> tuple[int, str]:
    """A press as the browser sends it; returns (the press acknowledged, the badge text)."""
    app.keys._handle_msg({"key": key, "seq": app.keys.seq + 1, "modifiers": list(modifiers)})
    return app.keys.acked, app.keys.status


def test_key_presses_are_routed_to_the_labeler_and_acknowledged_after_the_commit(opened):
    session, store = opened
    app = ZoneAnnotator(session=session, store=store, annotator="alice", poll_ms=0)
    first = app.labeler.frame
    assert press(app, "3") == (1, f"frame {first} → zone 3 ✓ saved")
    assert store.labels("alice") == {first: "3"} and app.keys.key == "3"
    app._tabs.active = 1  # on the Zones tab keys do not label
    acked, text = press(app, "2")
    assert acked == 2 and "Label tab" in text and len(store.labels("alice")) == 1


def test_the_page_follows_other_pages_and_gives_frames_back_when_it_closes(opened):
    session, store = opened
    app = ZoneAnnotator(session=session, store=store, annotator="alice", poll_ms=0)
    other = LabelStore.for_session(session.root)
    other.record_label("bob", 7, "2")
    assert any("alice" in who for who in store.holders().values())
    other.set_overlap(2)  # raised: the frames held go back, to be handed out again
    from cellkit.core.people.labeling.zones import Zone

    other.save_zone(Zone("door", ("cam1",)))
    assert app.poll()
    assert [z.name for z in app.labeler.zones][-1] == "door" and app.report.zones[-1] == "door"
    assert app._overlap.value == 2 and app.overview.overlap == 2 and not app.poll()
    assert store.holders() == {}
    app.labeler.next_frame()
    assert app.labeler.frame == 7  # bob's frame, labelled once, first
    assert any("alice" in who for who in store.holders().values())
    app.leave()
    assert not any("alice" in who for who in store.holders().values())
    other.close()


def test_a_reload_comes_back_to_the_annotator_s_place(opened):
    session, store = opened
    app = ZoneAnnotator(session=session, store=store, annotator="alice", poll_ms=0)
    app.labeler.go(17)
    again = ZoneAnnotator(session=session, store=store, annotator="alice", poll_ms=0)
    assert again.labeler.frame == 17


def test_agreement_report_shows_cohen_s_kappa_and_exports_the_consensus(opened):
    session, store = opened
    a = ["1", "1", "2", "2", "3", "3", "4", "4", "1", "2"]
    b = ["1", "1", "2", "3", "3", "3", "4", "1", "1", "2"]
    for f, (za, zb) in enumerate(zip(a, b)):
        store.record_label("alice", f, za)
        store.record_label("<i>bob</i>", f, zb)
    store.record_label("alice", 20, "4")
    report = AgreementReport(store=store, session=session, zones=["1", "2", "3", "4"])
    idx = {z: i for i, z in enumerate(["1", "2", "3", "4"])}
    import numpy as np

    kappa = cohen_kappa(confusion_matrix(np.array([idx[z] for z in a]), np.array([idx[z] for z in b]), 4))
    assert f"Cohen's kappa: <span class='ck-kappa'>{kappa:.3f}</span>" in report._summary.object
    assert "10 frames labelled by at least two" in report._summary.object
    assert "&lt;i&gt;bob&lt;/i&gt;" in report._summary.object and "<i>bob" not in report._summary.object
    assert "<td style='background:#d7f0dd'>3</td>" in report._confusion.object  # zone 1 agreed three times
    text, n, ties = report.export()
    assert text.splitlines()[0] == "frame,user,zone,annotator" and ties == 2 and n == 9
    assert report.write_export()
    labels = read_labels(session.root / "zone_labels.csv")
    assert labels[0] == ("user1", "1") and labels[20] == ("user2", "4") and 3 not in labels


def test_key_listener_sets_its_parameters_from_a_press_and_ignores_junk():
    keys = KeyListener(keys=["1"])
    keys._handle_msg({"key": "1", "seq": 4, "modifiers": ["shift", "bogus"]})
    assert (keys.key, keys.seq, keys.modifiers, keys.presses) == ("1", 4, ["shift"], 1)
    keys._handle_msg("nonsense")
    keys._handle_msg({"seq": 5})
    assert keys.presses == 1


def test_key_listener_sends_the_browser_only_the_acknowledgement_in_a_badge_of_fixed_size():
    model = KeyListener(keys=["1"]).get_root()
    synced = set(model.data.properties())
    assert {"acked", "status"} <= synced and not synced & {"key", "seq", "modifiers", "presses"}
    assert (model.width, model.height) == (320, 26)  # its text cannot resize (and so re-lay out) the page


def test_the_page_asks_for_a_name_and_shows_errors(opened, tmp_path):
    session, _ = opened
    page = zones_app(session.root)
    assert "Start labelling" in [getattr(o, "label", "") for o in page.objects]
    broken = annotator_page(tmp_path / "missing", "alice")
    assert "Cannot open the session" in broken.objects[0].object
