"""ZoneEditor without a browser: taps draw zones, the matrix edits names and cameras, the files follow."""

from __future__ import annotations

import json

import pytest
from people_sessions import people_session

from cellkit.core.people.labeling.zones import PLAN
from cellkit.io.people.keypoints import read_zone_map
from cellkit.io.people.label_store import LabelStore
from cellkit.io.people.zone_session import ZoneSession
from cellkit.io.people.zones_file import read_zones
from cellkit.widgets.people.zones.zone_editor import ZoneEditor


@pytest.fixture
def editor(tmp_path):
    root = people_session(tmp_path / "cell")
    store = LabelStore.for_session(root)
    zones, _ = read_zones(root)
    store.import_zones(zones)
    yield ZoneEditor(session=ZoneSession.open(root), store=store, zones=zones)
    store.close()


def test_taps_draw_a_new_zone_on_the_plan_and_the_session_files_follow(editor):
    root = editor.session.root
    editor.start_drawing()
    for x, y in ((-500, 1200), (500, 1200), (500, 2000), (-500, 2000)):
        editor.tap(x, y)
    assert editor._figure.draft.data["x"][-1] == -500  # the draft is drawn closed
    editor.tap(-510, 1195)                              # near the first corner: closes it
    assert [z.name for z in editor.zones] == ["1", "2", "3", "4", "5"]
    assert editor.zones[-1].plan == ((-500.0, 1200.0), (500.0, 1200.0), (500.0, 2000.0), (-500.0, 2000.0))
    assert editor.store.zones()[-1] == editor.zones[-1]
    assert read_zone_map(root / "zones.json")["5"] == ()
    assert json.loads((root / "zone_polygons.json").read_text())["zones"]["5"]["plan"][1] == [500.0, 1200.0]
    assert "saved to zones.json, zone_polygons.json" in editor.message


def test_drawing_onto_an_existing_zone_and_on_a_camera_image(editor):
    editor._target.value = "2"
    editor.surface = "cam4"
    assert editor._figure.fig.title.text.startswith("cam4")
    editor.start_drawing()
    for x, y in ((10, 10), (300, 10), (300, 200)):
        editor.tap(x, y)
    assert editor.finish_drawing()
    assert editor.store.zones()[1].images == {"cam4": ((10.0, 10.0), (300.0, 10.0), (300.0, 200.0))}
    editor.start_drawing()
    editor.tap(1, 1)
    assert not editor.finish_drawing() and "at least 3 corners" in editor.error


def test_the_matrix_renames_zones_and_ticks_cameras(editor):
    editor.store.record_label("ann", 3, "1")
    cells = editor._matrix.objects
    n = len(editor.session.cameras) + 2
    name_box = cells[n]  # the first zone's row: name, then a box per camera
    name_box.value = "near robot"
    assert [z.name for z in editor.zones][-1] == "near robot"  # numbers first, then names
    assert editor.store.labels("ann") == {3: "near robot"}
    assert "near robot" in read_zone_map(editor.session.root / "zones.json")
    row = [z.name for z in editor.zones].index("near robot") + 1
    editor._matrix.objects[row * n + 1].value = True  # tick cam1 for it
    assert editor.store.zones()[0].cameras == ("cam1", "cam4", "cam6")
    editor._matrix.objects[row * n].value = "=evil()"
    assert "formula" in editor.error and [z.name for z in editor.store.zones()][0] == "near robot"
    assert not editor.delete_zone("near robot") and "relabel them first" in editor.error
    assert editor.delete_zone("2") and "2" not in read_zone_map(editor.session.root / "zones.json")


def test_corners_moved_in_the_browser_are_saved_without_rebuilding_the_figure(editor):
    editor.set_polygon("1", [(0, 0), (100, 0), (100, 100)], surface=PLAN)
    fig = editor._figure.fig
    data = dict(editor._figure.patches.data)
    data["xs"] = [[0.0, 150.0, 100.0]]
    editor._on_patches("data", None, data)  # what the PolyEditTool sends after a drag
    assert editor.store.zones()[0].plan == ((0.0, 0.0), (150.0, 0.0), (100.0, 100.0))
    assert editor._figure.fig is fig


def test_zones_changed_elsewhere_replace_the_figure(editor):
    fig = editor._figure.fig
    changed = [editor.zones[0].with_polygon(PLAN, [(0, 0), (1000, 0), (0, 1000)]), *editor.zones[1:]]
    editor.zones = changed  # as the page's poll does when another page saved a zone
    assert editor._figure.fig is not fig  # bokeh#10670: a new figure, no stale PolyEdit vertices
    assert editor._figure.patches.data["name"] == ["1"]
