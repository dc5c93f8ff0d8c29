"""CalibrationReview over a real (small, rendered) session: decisions reach the store and every widget,
other writers' decisions arrive by polling, calibration results reach the views, export writes files."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from cellkit.io.calibration_file import read_calibration
from cellkit.io.calib.review import ReviewSession
from cellkit.io.calib.store import DecisionStore
from cellkit.widgets.calib.calibration_review import SENSOR_TAB, CalibrationReview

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
    std = {r["camera"]: r for r in app.uncertainty.rows}
    assert std["cam2"]["fx_pct"] == pytest.approx(100 * run.calibration.camera("cam2").std.fx
                                                  / run.calibration.camera("cam2").K[0, 0])
    assert std["cam1"]["center_mm"] == 0.0  # the reference camera's pose is held fixed
    runs = review.store.runs()
    assert runs[-1]["method"] == "ba" and runs[-1]["metrics"]["rms_px"] == pytest.approx(run.calibration.metrics["rms_px"])
    assert "| ba |" in app._runs.object
    assert app.sensors is None and SENSOR_TAB not in app._tab_names  # colour cameras only: no sensor tab
    path = app.export("cellkit")[0]
    assert path.is_relative_to(review.root) and read_calibration(path).names == ["cam1", "cam2", "cam3"]
    opencv = app.export("opencv")
    assert [p.name for p in opencv] == ["calibration.yaml"] and opencv[0].parent == review.root / ".cellkit" / "exports"
    ros = {p.name for p in app.export("ros")}  # camera_info per camera, then the static transforms
    assert ros == {"cam1.yaml", "cam2.yaml", "cam3.yaml", "static_transforms.yaml", "static_transforms.launch.xml",
                   "cell.urdf"} and "Exported ros" in app._alert.object


def test_a_disconnected_graph_is_reported_not_raised(review):
    app = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    app.graph.decisions = app.graph.decisions.with_edge("cam1", "cam3", False).with_edge("cam2", "cam3", False)
    assert review.store.decisions().disabled_edges == {("cam1", "cam3"), ("cam2", "cam3")}
    assert app.calibrate() is None
    assert app._alert.visible and "disconnected" in app._alert.object
    assert "Calibration stopped" in app.graph._alert.object


def _forget_decisions(review) -> None:
    from cellkit.io.calib.store import Decisions

    review.store.save(Decisions(), review.store.decisions())


def test_a_reopened_app_restores_the_last_run(review):
    _forget_decisions(review)
    app = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    run = app.calibrate()
    assert run is not None, app._alert.object
    npz = review.root / ".cellkit" / "runs" / f"{review.store.runs()[-1]['id']:04d}.npz"
    assert npz.is_file()
    again = CalibrationReview(review=review, poll_ms=0, rig_3d=False)  # a reload, or a restarted server
    assert again.run is not None and not again._export.disabled and not again._alert.visible
    np.testing.assert_array_equal(again.run.residuals, run.residuals)
    np.testing.assert_array_equal(again.run.board_t, run.board_t)
    assert again.run.tree == tuple(run.tree)
    assert again.run.calibration.names == run.calibration.names
    np.testing.assert_allclose(again.run.calibration.cameras[1].t, run.calibration.cameras[1].t)
    np.testing.assert_array_equal(again.overlay.residuals, run.residuals)
    assert again.graph.tree == [list(e) for e in run.tree]
    assert "restored" in again._stage.object
    # the overlay opens on the view with the largest error, not on camera 1 / set 0
    rms = again.overlay.view_rms()
    c, s = np.unravel_index(np.nanargmax(rms), rms.shape)
    assert (again.overlay.camera, again.overlay.set_index) == (review.observations.cameras[c], s)
    assert again.export("cellkit")[0].is_file()


def test_an_unreadable_run_is_said_plainly_and_the_app_keeps_working(review):
    _forget_decisions(review)
    app = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    assert app.calibrate() is not None
    run_id = review.store.runs()[-1]["id"]
    npz = review.root / ".cellkit" / "runs" / f"{run_id:04d}.npz"
    npz.write_bytes(b"not a zip")
    again = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    assert again._alert.visible and f"Run {run_id}" in again._alert.object and "cannot be read" in again._alert.object
    assert again.run is not None and again.run.residuals is None  # the calibration itself still shows
    npz.with_suffix(".json").write_text("{")
    third = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    assert third.run is None and "cannot be read" in third._alert.object and third._export.disabled
    assert third.calibrate() is not None  # and calibrating again works
    assert CalibrationReview(review=review, poll_ms=0, rig_3d=False).run.residuals is not None


def test_a_calibration_json_from_the_cli_is_shown_when_the_store_has_no_run(tmp_path):
    from cellkit.io.calibration_file import write_calibration

    root = rig_session.write_rig_session(tmp_path / "cell", n_sets=10)
    first = ReviewSession.open(root)
    run = first.calibrate()
    # what `cellkit calibrate` (another day's: its principal points 2 px off this one's), then `cellkit handeye`
    # and `cellkit depth`, write
    import dataclasses

    shifted = tuple(dataclasses.replace(c, K=c.K + np.array([[0, 0, 2.0], [0, 0, 0], [0, 0, 0]]))
                    for c in run.calibration.cameras)
    write_calibration(_with_sensors(dataclasses.replace(run.calibration, cameras=shifted)), root / "calibration.json")
    import shutil

    shutil.rmtree(root / ".cellkit" / "runs")
    (root / ".cellkit" / "cellkit.db").unlink()
    review = ReviewSession.open(root)
    assert review.store.runs() == []
    app = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    assert app.run is not None and app.run.run_id is None
    # its residuals are computed on opening (issue 19: the RMS bars read 0, corners all in one colour); the
    # board poses fitted to the file's cameras take up most of the 2 px shift of every principal point
    res = app.run.residuals
    assert res.shape == review.observations.corners.shape and np.isfinite(res).sum() > 0.9 * np.isfinite(
        review.observations.corners).sum()
    assert 0.02 < float(np.sqrt(np.nanmean(np.sum(res ** 2, axis=-1)))) < 1.0
    assert np.isfinite(app.run.board_t).all()
    np.testing.assert_array_equal(app.overlay.residuals, res)
    assert "computed on opening" in app._alert.object and app._alert.alert_type == "info"
    assert "calibration.json" in app._stage.object and "RMS" in app._stage.object
    assert not app._export.disabled
    assert app.graph.pairs  # the pair graph shows the file's pair errors
    # its depth and hand-eye results get a tab of their own
    assert app._tab_names[-1] == SENSOR_TAB and len(app._tabs) == len(app._tab_names)
    assert [r["view"] for r in app.sensors.view_rows] == ["100.png", "200.png", "300.png"]
    assert app.sensors.hand_eye_summary["camera"] == "cam2" and "eye-in-hand" in app.sensors._hand_eye.object
    app._tabs.active = len(app._tab_names) - 1
    assert app._tab_name() == SENSOR_TAB
    # recalibrating here moves the cameras' intrinsics; the session has no depth frames and no robot poses, so
    # neither result can be re-run: both stay, marked stale with what to run
    assert app.sensors.stale_notes == {} and not app.sensors._stale.visible
    run = app.calibrate()
    assert run is not None, app._alert.object
    assert [r.camera for r in run.calibration.depth] == ["cam1"] and run.calibration.hand_eye.camera == "cam2"
    notes = app.sensors.stale_notes
    assert set(notes) == {"depth", "hand_eye"} and "from calibration.json" in notes["depth"]["cam1"]
    assert f"cellkit depth {root}" in notes["depth"]["cam1"]
    assert "cellkit handeye" in notes["hand_eye"] and "--camera cam2 --mode eye-in-hand" in notes["hand_eye"]
    assert app.sensors._stale.visible and "hand-eye** is stale" in app.sensors._stale.object
    assert "cam1 ⚠ stale" in app.sensors._depth.object and "Hand-eye** ⚠ stale" in app.sensors._hand_eye.object
    assert review.latest_run()[0].calibration.metrics["stale_sensors"] == notes  # the stored run keeps them


def _with_sensors(calibration):
    """``calibration`` with a hand-eye result for cam2 and a depth result for cam1 (3 views)."""
    import dataclasses

    from cellkit.core.calib.calibration import HandEye
    from cellkit.core.sensors.depth_fit import DepthErrors, DepthResult

    cam = calibration.camera("cam1")
    errors = DepthErrors(4.0, 6.0, 2.0, 300, 90, (3.0, 4.0, 5.0), (6.0, 6.0, 6.0))
    depth = DepthResult("cam1", cam, np.eye(3), np.zeros(3), 1.0, True, errors,
                        dataclasses.replace(errors, view_orthogonal_mm=(1.0, 1.2, 0.9)), 3,
                        views=("100.png", "200.png", "300.png"))
    hand_eye = HandEye("cam2", "eye-in-hand", np.eye(3), np.array([10.0, 20.0, 30.0]), n_views=12)
    return dataclasses.replace(calibration, depth=(depth,), hand_eye=hand_eye)


def test_exports_write_inside_the_sessions_exports_folder_only(review):
    _forget_decisions(review)
    app = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    assert app.run is not None or app.calibrate() is not None
    around = review.root.parent  # the session folder and its neighbours

    def files():
        return {p: p.stat().st_mtime_ns for p in around.rglob("*") if p.is_file()}

    before = files()
    written = [p for fmt in ("cellkit", "opencv", "pose2sim", "ros", "kalibr") for p in app.export(fmt)]
    assert written and "Exported kalibr" in app._alert.object
    changed = {p for p, t in files().items() if before.get(p) != t}
    exports = review.root / ".cellkit" / "exports"
    assert changed and all(p.is_relative_to(exports) for p in changed), sorted(changed)
    assert {Path(p).resolve() for p in written} <= {p.resolve() for p in changed}


def test_a_run_made_in_another_tab_shows_here_on_the_next_poll(review):
    _forget_decisions(review)
    here = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    there = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    before = here.run
    run = there.calibrate()
    assert run is not None, there._alert.object
    assert not there.poll() or there.run is run  # its own run is not reloaded over itself
    assert here.poll()
    assert here.run is not before and here.run.run_id == review.store.runs()[-1]["id"]
    np.testing.assert_array_equal(here.overlay.residuals, run.residuals)



def test_export_is_a_download_that_writes_nothing_in_the_session(review):
    """Issue 19: Export wrote a file on the server; now it is a FileDownload the browser saves."""
    import io
    import json
    import zipfile

    _forget_decisions(review)
    app = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    assert app.run is not None or app.calibrate() is not None
    around = review.root.parent
    before = {p: p.stat().st_mtime_ns for p in around.rglob("*") if p.is_file()}
    assert app._export.filename == "calibration.json" and not app._export.disabled
    assert json.loads(app._export.file.getvalue())["cameras"][0]["name"] == "cam1"
    app._export_fmt.value = "ros"
    assert app._export.filename == "calibration_ros.zip"
    names = set(zipfile.ZipFile(io.BytesIO(app._export.file.getvalue())).namelist())
    assert {"ros/cam1.yaml", "ros/static_transforms.yaml"} <= names
    assert {p: p.stat().st_mtime_ns for p in around.rglob("*") if p.is_file()} == before


def test_bulk_actions_reach_the_store_and_every_widget(review):
    _forget_decisions(review)
    app = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    plan = app.bulk.preview_best(1)
    assert review.store.decisions() == app.curator.decisions  # a preview stores nothing
    assert plan.rejected and app.bulk._preview.visible
    app.bulk.apply()
    stored = review.store.decisions()
    assert stored == app.curator.decisions == app.graph.decisions and len(stored.rejected_views) == len(plan.rejected)
    app.bulk.undo()
    assert review.store.decisions().rejected_views == {} and app.curator.decisions.rejected_views == {}
    assert app.curator.missing == review.missing()
