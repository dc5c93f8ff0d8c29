"""BulkCurator and the curation plans behind it (no browser): preview counts, confirm, one undo, and the
cameras an action would cut off the pair graph.

The fixture rig: cameras C1-C3, sets 0-4 (C3 did not see set 1); sharpness 20 + 30 s + camera index; the
coverage cell alternates with the set's parity.
"""

from __future__ import annotations

from cellkit.io.calib.store import Decisions
from cellkit.widgets.calib.bulk_curator import BulkCurator
from cellkit.widgets.calib.curation import graph_groups, plan_keep_best, revert_plan
from cellkit.widgets.calib.pair_graph_editor import PairGraphEditor


def _bulk(rig, **params) -> BulkCurator:
    return BulkCurator(observations=rig.observations, quality=rig.quality, reference="C1", **params)


def test_reject_all_blurry_previews_the_count_changes_nothing_until_apply_and_undoes_in_one_step(rig):
    bulk = _bulk(rig)
    edits = []
    bulk.param.watch(lambda e: edits.append(e.new), "decisions")
    plan = bulk.preview_blurry()  # half of each camera's median: set 0 of every camera
    assert sorted(plan.rejected) == [("C1", 0), ("C2", 0), ("C3", 0)] and plan.cut_off == ()
    assert edits == [] and bulk.plan is plan
    assert "rejects **3** views" in bulk._preview.object and bulk._preview.visible and bulk._confirm.visible
    assert bulk._apply.label == "Apply"
    assert bulk.apply() is plan
    assert len(edits) == 1 and set(bulk.decisions.rejected_views) == {("C1", 0), ("C2", 0), ("C3", 0)}
    assert "blurry (sharpness 20, under 50% of C1's median 80)" == bulk.decisions.rejected_views[("C1", 0)]
    assert bulk.plan is None and not bulk._confirm.visible and bulk._undo.visible
    assert bulk.undo() and bulk.decisions == Decisions() and len(edits) == 2
    assert not bulk.undo() and not bulk._undo.visible  # one undo: the last action only
    assert len(bulk.preview_blurry(0.7).rejected) == 5  # sets 0 and 1 of C1 and C2 (C3 has no set 1), set 0 of C3


def test_an_action_that_changes_nothing_says_why(rig):
    bulk = _bulk(rig)
    plan = bulk.preview_blurry(0.1)
    assert plan.empty and bulk.plan is None and not bulk._confirm.visible
    assert "No view is blurry" in bulk._preview.object and "23%" in bulk._preview.object  # C3: 22 of median 97
    assert bulk.apply() is None and bulk.decisions == Decisions()


def test_cancel_drops_the_preview(rig):
    bulk = _bulk(rig)
    bulk.preview_best(1)
    bulk.cancel()
    assert bulk.plan is None and not bulk._preview.visible and bulk.apply() is None
    assert bulk.decisions == Decisions()


def test_keep_best_that_cuts_the_graph_names_the_cameras_and_offers_to_keep_it_connected(rig):
    bulk = _bulk(rig)
    plan = bulk.preview_best(1)
    # per camera the sharpest view of each cell is kept: sets 3 and 4; 3 + 3 + 2 rejected
    assert len(plan.rejected) == 8 and len(plan.kept) == 6
    # two sets left per pair, an edge needs three: C2 and C3 lose the reference C1
    assert plan.cut_off == ("C2", "C3")
    assert ("C1", "C2", 5, 2) in plan.thinned
    assert "cuts the camera-pair graph" in bulk._preview.object and "C2, C3" in bulk._preview.object
    assert bulk._preview.alert_type == "warning"
    assert bulk._apply.label == "Apply anyway (cuts off C2, C3)" and bulk._connected.visible
    assert bulk.decisions == Decisions()  # nothing applied yet
    applied = bulk.apply(keep_graph=True)
    assert applied.cut_off == () and len(applied.rejected) == 5  # set 2 of each camera stays
    assert graph_groups(rig.observations, bulk.decisions) == [["C1", "C2", "C3"]]
    assert not any(bulk.decisions.view_rejected(c, 2) for c in ("C1", "C2", "C3"))
    assert bulk.undo() and bulk.decisions == Decisions()  # the kept marks go too


def test_apply_anyway_then_the_graph_editor_names_the_thinned_pairs(rig):
    bulk = _bulk(rig)
    bulk.preview_best(1)
    bulk.apply()
    assert len(graph_groups(rig.observations, bulk.decisions)) == 3
    ed = PairGraphEditor(observations=rig.observations, decisions=bulk.decisions.with_edge("C1", "C2", enabled=False))
    text = ed._alert.object
    assert "disconnected" in text and "C1–C2 (2 of its 5 shared sets left)" in text and "undo the bulk action" in text
    assert "C1–C2" in ed._toggles.options  # a disabled pair stays listed after rejections thin it


def test_undo_leaves_views_edited_since_alone(rig):
    bulk = _bulk(rig)
    bulk.preview_blurry()
    bulk.apply()
    bulk.decisions = bulk.decisions.with_view("C1", 0, kept=True).with_view("C2", 4, kept=False, reason="glare")
    bulk.undo()
    d = bulk.decisions
    assert ("C1", 0) in d.kept_views and d.rejected_views == {("C2", 4): "glare"}


def test_a_plan_applies_to_decisions_made_after_its_preview(rig):
    bulk = _bulk(rig)
    bulk.preview_blurry()
    bulk.decisions = bulk.decisions.with_set(3, kept=False, reason="another tab")
    bulk.apply()
    assert bulk.decisions.rejected_sets == {3: "another tab"} and len(bulk.decisions.rejected_views) == 3


def test_keep_best_leaves_rejected_views_rejected(rig):
    before = Decisions().with_view("C1", 4, kept=False, reason="glare")
    plan = plan_keep_best(rig.observations, rig.quality, before, 1, reference="C1")
    assert plan.after.rejected_views[("C1", 4)] == "glare" and ("C1", 4) not in plan.kept
    assert ("C1", 2) in plan.kept  # the sharpest usable view of that cell now
    assert revert_plan(plan.after, plan) == before
