"""ReprojectionOverlay through its public params (no browser)."""

from __future__ import annotations

import numpy as np

from cellkit.widgets.calib.reprojection_overlay import ReprojectionOverlay


def test_vectors_run_from_detected_to_scaled_reprojection(rig, gray_images):
    ov = ReprojectionOverlay(observations=rig.observations, residuals=rig.residuals, images=gray_images,
                             camera="C1", set_index=3, scale=5.0)
    det = rig.observations.corners[0, 3]
    proj = det + rig.residuals[0, 3]
    np.testing.assert_allclose(np.c_[ov._proj.data["x"], ov._proj.data["y"]], proj)
    tips = np.c_[ov._vec.data["x1"], ov._vec.data["y1"]]
    np.testing.assert_allclose(tips, det + 5.0 * rig.residuals[0, 3])
    assert "max 10.00 px" in ov._summary.object
    ov.scale = 1.0
    np.testing.assert_allclose(np.c_[ov._vec.data["x1"], ov._vec.data["y1"]], proj)


def test_rms_bars_and_histogram_follow_the_camera(rig):
    ov = ReprojectionOverlay(observations=rig.observations, residuals=rig.residuals, camera="C2")
    res = rig.residuals
    expected = [np.sqrt(np.nanmean(np.sum(res[c] ** 2, axis=-1))) for c in range(3)]
    assert ov._bars.data["camera"] == ["C1", "C2", "C3"]
    np.testing.assert_allclose(ov._bars.data["rms"], expected)
    assert ov._bars.data["color"][1] != ov._bars.data["color"][0]
    n_c2 = np.isfinite(res[1, ..., 0]).sum()
    assert sum(ov._hist.data["top"]) == n_c2
    ov._bars.selected.indices = [2]  # a tap on the C3 bar
    assert ov.camera == "C3"
    assert sum(ov._hist.data["top"]) == np.isfinite(res[2, ..., 0]).sum()


def test_coverage_counts_every_corner_in_its_cell(rig):
    ov = ReprojectionOverlay(observations=rig.observations, camera="C3", coverage_bins=8)
    counts = ov.coverage()
    assert counts.shape == (6, 8)  # 240/320 * 8
    assert counts.sum() == 4 * 28  # C3 saw 4 of 5 sets
    pts = rig.observations.corners[2].reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(axis=1)]
    col, row = int((pts[0, 0] + 0.5) // 40), int((pts[0, 1] + 0.5) // 40)
    assert counts[row, col] >= 1
    assert np.array_equal(ov._cov.data["image"][0], counts)


def test_before_a_calibration_only_detections_show(rig, gray_images):
    ov = ReprojectionOverlay(observations=rig.observations, images=gray_images, camera="C1")
    assert len(ov._det.data["x"]) == 28 and ov._proj.data["x"] == []
    assert np.isnan(ov._bars.data["rms"]).all()  # no bars at 0 px: there are no residuals to show
    assert "no residuals yet" in ov._rms_fig.title.text


def test_opens_on_the_worst_view_and_steps_by_camera_and_by_worst(rig):
    res = rig.residuals.copy()
    res[:, 0] = np.nan  # set 0 has no residuals (the board was not used there)
    ov = ReprojectionOverlay(observations=rig.observations, residuals=res, camera="C1", set_index=0)
    assert (ov.camera, ov.set_index) == ("C1", 3)  # the 10 px corner makes C1 / set 3 the worst view
    assert "no residuals" not in ov._summary.object
    rms = ov.view_rms()
    ranking = ov.worst_views()
    assert len(ranking) == int(np.isfinite(rms).sum())
    values = [rms[rig.observations.index(c), s] for c, s in ranking]
    assert values == sorted(values, reverse=True)
    ov.step_worse()
    assert (ov.camera, ov.set_index) == ranking[1]
    ov.param.update(camera="C1", set_index=1)
    ov.show_camera("C2")  # C2 has residuals in set 1: the same set
    assert (ov.camera, ov.set_index) == ("C2", 1)
    ov.show_camera("C3")  # C3 has none in set 1: its worst view
    c3 = rms[2]
    assert ov.camera == "C3" and ov.set_index == int(np.nanargmax(c3)) and ov._camera.value == "C3"
    ov.set_index = 2
    ov.step_view(1)
    assert ov.set_index == 3
    ov.set_index = 2
    ov.step_view(-1)
    assert ov.set_index == 4  # wraps past set 0 and set 1, which C3 has no residuals for
    ov.residuals = rig.residuals  # a new calibration opens on its worst view again
    assert (ov.camera, ov.set_index) == ("C1", 3)
