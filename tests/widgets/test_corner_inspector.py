"""CornerInspector through its public params (no browser)."""

from __future__ import annotations

import base64

import cv2
import numpy as np

from cellkit.widgets.calib.corner_inspector import CornerInspector


def _points(insp):
    return insp._points.data  # the glyph data the browser draws


def test_shows_the_view_at_full_resolution_with_corner_order(rig, gray_images):
    insp = CornerInspector(observations=rig.observations, images=gray_images, camera="C2", set_index=2)
    data = _points(insp)
    assert data["index"] == list(range(28))
    np.testing.assert_allclose(np.c_[data["x"], data["y"]], rig.observations.corners[1, 2])
    assert data["label"][:3] == ["0", "1", "2"]
    url = insp._image.data["url"][0]
    img = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (240, 320)  # full resolution, not a thumbnail
    assert abs(float(img.mean()) - (10 + 40 * 2)) < 3
    insp.show_indices = False
    assert set(_points(insp)["label"]) == {""}


def test_per_corner_residuals_and_the_worst_corner(rig, gray_images):
    insp = CornerInspector(observations=rig.observations, images=gray_images, residuals=rig.residuals,
                           camera="C1", set_index=3)
    res = np.asarray(_points(insp)["residual"])
    np.testing.assert_allclose(res, np.linalg.norm(rig.residuals[0, 3], axis=1))
    assert "worst corner 5: 10.0" in insp._info.object.replace("**", "")
    insp.corner = 5
    assert "residual 10.00 px" in insp._info.object


def test_drop_and_restore_a_corner_and_reject_the_view(rig, gray_images):
    insp = CornerInspector(observations=rig.observations, images=gray_images, camera="C1", set_index=0)
    insp.corner = 7
    insp.drop_corner()
    assert insp.decisions.dropped_corners == {("C1", 0, 7)}
    assert 7 not in _points(insp)["index"] and len(insp._dropped.data["x"]) == 1
    insp.restore_corner(7)
    assert insp.decisions.dropped_corners == frozenset()
    insp.reject_view()
    assert insp.decisions.view_rejected("C1", 0)
    assert "view rejected" in insp._info.object


def test_tapping_a_corner_selects_it(rig, gray_images):
    insp = CornerInspector(observations=rig.observations, images=gray_images, camera="C1", set_index=0)
    insp._points.selected.indices = [4]
    assert insp.corner == 4


def test_unreadable_image_and_unseen_view_are_said_plainly(rig):
    def broken(cam, s):
        raise OSError("C3/1000.png: truncated PNG")

    insp = CornerInspector(observations=rig.observations, images=broken, camera="C3", set_index=1)
    assert "truncated" in insp.error
    assert "board not detected" in insp._info.object
    assert _points(insp)["x"] == []
    insp.set_index = 0
    assert len(_points(insp)["x"]) == 28


def test_the_image_keeps_its_aspect_ratio(rig, gray_images):
    """Issue 19: the frame (the area inside the axes) was the figure's size minus axes and colour bar, which
    stretched a 4:3 image about 12 % vertically."""
    insp = CornerInspector(observations=rig.observations, images=gray_images, camera="C1", display_width=640)
    assert (insp._fig.frame_width, insp._fig.frame_height) == (640, 480)  # 320 x 240 images


def test_a_missing_capture_is_said_plainly(rig):
    def loader(cam, s):
        raise LookupError(f"camera {cam} has no capture in set {s}")

    insp = CornerInspector(observations=rig.observations, images=loader, camera="C3", set_index=1)
    assert insp.error == "missing: camera C3 has no capture in set 1"
    assert "missing: camera C3" in insp._info.object and "⚠" not in insp._info.object
    assert "board not detected" not in insp._info.object
