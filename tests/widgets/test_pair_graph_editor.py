"""PairGraphEditor through its public params (no browser)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cellkit.io.calib.store import Decisions
from cellkit.widgets.calib.pair_graph_editor import PairGraphEditor


def test_edges_carry_shared_sets_errors_and_the_tree(rig):
    ed = PairGraphEditor(observations=rig.observations, pairs=list(rig.calibration.pairs), tree=[("C1", "C2"), ("C1", "C3")])
    assert ed.candidate_edges() == [("C1", "C2"), ("C1", "C3"), ("C2", "C3")]
    labels = dict(zip(zip(ed._edges.data["a"], ed._edges.data["b"]), ed._edges.data["label"]))
    assert labels[("C1", "C2")] == "5 sets · 0.20 px²"
    assert labels[("C2", "C3")].startswith("4 sets")
    widths = dict(zip(zip(ed._edges.data["a"], ed._edges.data["b"]), ed._edges.data["width"]))
    assert widths[("C1", "C2")] > widths[("C2", "C3")]
    assert ed.components == [["C1", "C2", "C3"]]
    assert not ed._alert.visible


def test_tapping_an_edge_disables_and_enables_it(rig):
    ed = PairGraphEditor(observations=rig.observations)
    i = list(zip(ed._edges.data["a"], ed._edges.data["b"])).index(("C2", "C3"))
    ed._edges.selected.indices = [i]
    assert ed.decisions.disabled_edges == {("C2", "C3")}
    assert ed._edges.data["dash"][i] == "dashed"
    assert ed._toggles.value == ["C1–C2", "C1–C3"]
    ed.toggle_edge("C3", "C2")
    assert ed.decisions.disabled_edges == frozenset()


def test_toggle_buttons_and_reference(rig):
    ed = PairGraphEditor(observations=rig.observations)
    ed._toggles.value = ["C1–C2"]
    assert ed.decisions.disabled_edges == {("C1", "C3"), ("C2", "C3")}
    assert ed.components == [["C1", "C2"], ["C3"]]
    assert ed._alert.visible and "disconnected" in ed._alert.object and "{C3}" in ed._alert.object
    ed._reference.value = "C2"
    assert ed.decisions.reference == "C2"
    assert ed._nodes.data["color"][1] != ed._nodes.data["color"][0]


def test_rejected_sets_thin_the_graph(rig):
    # C3 saw sets 0, 2, 3, 4; rejecting two of them leaves it 2 shared sets: below min_shared = 3
    d = Decisions().with_set(0, kept=False).with_set(2, kept=False)
    ed = PairGraphEditor(observations=rig.observations, decisions=d)
    assert ed.candidate_edges() == [("C1", "C2")]
    assert ed.components == [["C1", "C2"], ["C3"]]
    np.testing.assert_array_equal(np.diag(ed.shared()), [3, 3, 2])
    ed.min_shared = 2
    assert ed.components == [["C1", "C2", "C3"]]


def test_a_message_from_calibration_is_shown(rig):
    ed = PairGraphEditor(observations=rig.observations, decisions=replace(Decisions(), reference="C3"))
    assert ed._reference.value == "C3"
    ed.message = "calibration failed: the camera-pair graph is disconnected"
    assert ed._alert.visible and "calibration failed" in ed._alert.object
