"""The review widgets on partial views (ChArUco boards, occlusions): any subset of corners shows."""

from __future__ import annotations

import numpy as np

from cellkit.core.calib.observations import Observations
from cellkit.widgets.calib.corner_inspector import CornerInspector
from cellkit.widgets.calib.frame_curator import FrameCurator
from cellkit.widgets.calib.reprojection_overlay import ReprojectionOverlay
from conftest import make_rig


def _partial():
    """The widget rig with C1's view of set 2 cut to its left 3 columns (12 of 28 corners)."""
    rig = make_rig()
    corners = rig.observations.corners.copy()
    grid = corners[0, 2].reshape(4, 7, 2)
    grid[:, 3:] = np.nan
    residuals = np.where(np.isnan(corners), np.nan, rig.residuals)
    obs = rig.observations
    return rig, Observations(obs.cameras, obs.image_sizes, corners, obs.set_times_ms), residuals


def test_partial_view_shows_its_corners_everywhere(gray_images):
    rig, obs, residuals = _partial()
    kept = np.flatnonzero(np.isfinite(obs.corners[0, 2]).all(axis=1))
    assert kept.size == 12
    insp = CornerInspector(observations=obs, images=gray_images, residuals=residuals, camera="C1", set_index=2)
    assert insp._points.data["index"] == kept.tolist()  # board ids kept: corner 7 is still corner 7
    np.testing.assert_allclose(np.c_[insp._points.data["x"], insp._points.data["y"]], obs.corners[0, 2, kept])
    ov = ReprojectionOverlay(observations=obs, residuals=residuals, images=gray_images, camera="C1")
    ov.param.update(camera="C1", set_index=2)  # it opens on the worst view
    assert len(ov._det.data["x"]) == 12 and len(ov._proj.data["x"]) == 12
    full = ReprojectionOverlay(observations=rig.observations, camera="C1", coverage_bins=8).coverage().sum()
    assert ov.coverage().sum() == full - 16
    cur = FrameCurator(observations=obs, images=gray_images, rows=5)
    tile = next(t for t in cur.__panel__().objects[-1].tiles if t["key"] == [2, "C1"])
    assert tile["status"] != "none" and "12/28 corners" in tile["label"]
