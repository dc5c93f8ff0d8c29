"""The review app on a rendered multi-camera session with real depth frames: calibrating in the app refines the depth
camera with the rig (`RigDepth`), the Depth · hand-eye tab shows it, and a recalibration after a decision refits it.

Three cameras on an arc (640 x 360), cam2 with a D455-like depth channel (424 x 240), 6 sets, 2 close-ups per camera
(`write_synth_session(layout="arc", depth=("cam2",))`); checked against the truth the writer put in truth.json.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from cellkit.core.geometry import rotation_angle_deg
from cellkit.io.calib.review import ReviewSession
from cellkit.io.synth.session import read_synth_truth, write_synth_session
from cellkit.widgets.calib.calibration_review import SENSOR_TAB, CalibrationReview


@pytest.fixture(scope="module")
def review(tmp_path_factory):
    root = write_synth_session(tmp_path_factory.mktemp("rgbd_review") / "cell", seed=0, n_sets=6, n_closeups=2,
                               n_cameras=3, layout="arc", image_scale=0.5, depth=("cam2",), jobs=1)
    with ThreadPoolExecutor(1) as pool:  # 24 small images: a pool of spawned processes costs more than it saves
        return ReviewSession.open(root, executor=pool)


def _require_near_truth(result, root) -> None:
    (truth,) = read_synth_truth(root).data["depth"]
    # the device's extrinsics start 0.6 deg / 4 mm and the scale 0.43 % off; the CLI's joint fit of this session
    # (tests/cli/test_rgbd_rig_cli.py, its bars from seeds 0-5) lands 0.04 deg, 1.3 mm and 9e-4 of scale from the truth
    assert rotation_angle_deg(result.depth.R, np.array(truth["R"])) < 0.15
    assert np.linalg.norm(result.depth.t - np.array(truth["t"])) < 3.0
    assert abs(result.scale - truth["scale"]) < 1.5e-3 < abs(truth["scale"] - 1)


def test_calibrating_in_the_app_refines_the_depth_camera_and_its_tab_shows_it(review):
    app = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
    assert app.sensors is None and SENSOR_TAB not in app._tab_names  # nothing calibrated yet
    run = app.calibrate()
    assert run is not None, app._alert.object
    (depth,) = run.calibration.depth
    assert depth.camera == "cam2" and depth.n_views == 6
    _require_near_truth(depth, review.root)
    assert depth.after.orthogonal_mm < 0.5 * depth.before.orthogonal_mm
    # the tab appears with the result, fitted to this calibration (nothing stale)
    assert app._tab_names[-1] == SENSOR_TAB and app.sensors.shown_camera == "cam2"
    assert app.sensors.stale_notes == {} and not app.sensors._stale.visible
    frames = {p.name for p in (review.root / "cam2" / "depth").iterdir()}
    rows = app.sensors.view_rows
    assert len(rows) == 6 and {r["view"] for r in rows} == frames
    assert np.median([r["after_orthogonal_mm"] for r in rows]) < np.median([r["before_orthogonal_mm"] for r in rows])
    (after,) = [r for r in app.sensors.depth_rows if r["when"] == "after"]
    assert after["scale"] == depth.scale
    assert f"| cam2 | fitted | {after['orthogonal_mm']:.2f}" in app.sensors._depth.object
    assert "stale" not in app.sensors._depth.object

    # a set rejected in the app: the rig and its depth camera are fitted again without it, the result stays fresh
    time_ms = read_synth_truth(review.root).data["sets"][3]["views"]["cam2"]["time_ms"]
    app.curator.reject_set(3, reason="test")
    again = app.calibrate()
    assert again is not None, app._alert.object
    (refit,) = again.calibration.depth
    assert refit.n_views == 5 and f"{time_ms + 7}.png" not in refit.views
    _require_near_truth(refit, review.root)
    assert app.sensors.calibration is again.calibration and len(app.sensors.view_rows) == 5
    assert app.sensors.stale_notes == {} and "stale_sensors" not in again.calibration.metrics
    assert review.latest_run()[0].calibration.depth[0].views == refit.views  # the stored run keeps it
