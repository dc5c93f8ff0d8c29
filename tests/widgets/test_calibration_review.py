"""CalibrationReview over a real (small, rendered) session: decisions reach the store and every widget,
other writers' decisions arrive by polling, calibration results reach the views, export writes files."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from cellkit.io.calibration_file import read_calibration
from cellkit.io.review import ReviewSession
from cellkit.io.store import DecisionStore
from cellkit.widgets.calibration_review import CalibrationReview

_spec = importlib.util.spec_from_file_location("rig_session", Path(__file__).parents[1] / "ui" / "rig_session.py")
rig_session = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rig_session)


@pytest.fixture(scope="module")
def review(tmp_path_factory):
    root = rig_session.write_rig_session(tmp_path_factory.mktemp("review") / "cell", n_sets=10)
    return ReviewSession.open(root)


def test_decisions_are_stored_at_once_and_shared_by_the_widgets(review):
    app = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    app.curator.reject_set(2, reason="blurry")
    app.inspector.drop_corner(5)
    stored = review.store.decisions()
    assert stored.rejected_sets == {2: "blurry"} and ("cam1", 0, 5) in stored.dropped_corners
    assert app.graph.decisions == app.inspector.decisions == app.curator.decisions == stored
    other = DecisionStore.for_session(review.root)  # another tab or process
    other.record_edge("cam2", "cam3", enabled=False)
    assert app.poll() and not app.poll()
    assert app.graph.decisions.disabled_edges == {("cam2", "cam3")}
    assert app.curator.decisions.rejected_sets == {2: "blurry"}
    app.curator.param.update(set_index=4, camera="cam2")
    assert (app.inspector.set_index, app.inspector.camera) == (4, "cam2")
    # a reopened app starts from the store
    again = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    assert again.curator.decisions == review.store.decisions()


def test_calibrate_feeds_the_views_records_the_run_and_exports(review):
    app = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    run = app.calibrate()
    assert run is not None, app._alert.object
    assert run.calibration.metrics["rms_px"] < 0.5
    np.testing.assert_array_equal(app.overlay.residuals, run.residuals)
    assert app.graph.tree == [list(e) for e in run.tree] and app.graph.pairs
    runs = review.store.runs()
    assert runs[-1]["method"] == "ba" and runs[-1]["metrics"]["rms_px"] == pytest.approx(run.calibration.metrics["rms_px"])
    assert "| ba |" in app._runs.object
    path = app.export("cellkit")[0]
    assert path.is_relative_to(review.root) and read_calibration(path).names == ["cam1", "cam2", "cam3"]
    opencv = app.export("opencv")
    assert [p.name for p in opencv] == ["calibration.yaml"] and opencv[0].parent == review.root / ".cellkit" / "exports"
    assert len(app.export("ros")) == 3 and "Exported ros" in app._alert.object


def test_a_disconnected_graph_is_reported_not_raised(review):
    app = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    app.graph.decisions = app.graph.decisions.with_edge("cam1", "cam3", False).with_edge("cam2", "cam3", False)
    assert review.store.decisions().disabled_edges == {("cam1", "cam3"), ("cam2", "cam3")}
    assert app.calibrate() is None
    assert app._alert.visible and "disconnected" in app._alert.object
    assert "Calibration stopped" in app.graph._alert.object
