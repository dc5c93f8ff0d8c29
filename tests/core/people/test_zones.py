"""Zones in the core: names, keys, the plan's axes from the cameras, polygons."""

from __future__ import annotations

import numpy as np
import pytest

from cellkit.core.errors import InputError
from cellkit.core.people.labeling.zones import (PLAN, Zone, camera_wedges, clean_name, contains, key_for_zone,
                                                next_zone_name, plan_basis, polygon_centroid, to_plan, zone_for_key,
                                                zone_order)


def test_names_are_cleaned_and_bad_ones_refused():
    assert clean_name("  near   the table ") == "near the table"
    for bad, why in (("", "empty"), ("x" * 41, "longer"), ("a\x00b", "control"), ("a|b", "'|'"),
                     ("=cmd()", "formula"), ("@x", "formula")):
        with pytest.raises(InputError, match=why):
            clean_name(bad)
    assert clean_name("<b>zone</b>") == "<b>zone</b>"  # shown escaped, stored as typed


def test_keys_follow_the_zone_order():
    zones = zone_order(["door", "10", "2", "1"])
    assert zones == ["1", "2", "10", "door"]
    assert [zone_for_key(k, zones) for k in "12345"] == ["1", "2", "10", "door", None]
    assert zone_for_key("a", zones) is None
    assert key_for_zone("door", zones) == "4" and key_for_zone("nope", zones) is None
    assert next_zone_name(["1", "2", "4"]) == "3"


def test_zone_polygons_per_surface():
    z = Zone("1").with_polygon(PLAN, [(0, 0), (1, 0), (1, 1)]).with_polygon("cam1", [(5, 5), (6, 5), (6, 6)])
    assert z.polygon(PLAN) == ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)) and z.polygon("cam1")[0] == (5.0, 5.0)
    assert z.with_polygon("cam1", [(1, 1)]).images == {}  # fewer than three corners remove it
    assert z.with_cameras(["cam2", "cam1", "cam2"]).cameras == ("cam2", "cam1")


def _looking_down_at(center, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)):
    z = np.asarray(target, float) - center
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return R, -R @ center


def test_plan_axes_come_from_the_cameras_for_z_up_and_y_down_worlds():
    cams = [_looking_down_at(np.array([2000.0 * np.cos(a), 2000.0 * np.sin(a), 2200.0])) for a in (0.0, 2.0, 4.0)]
    R = np.stack([r for r, _ in cams])
    assert plan_basis(R) == pytest.approx(np.eye(3))
    # the same rig in a camera's frame (y down): up is -y
    flip = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # world z-up -> y-down
    basis = plan_basis(R @ flip.T)
    assert basis[2] == pytest.approx([0, -1, 0])
    assert np.linalg.det(basis) == pytest.approx(1.0)


def test_camera_wedges_start_at_the_camera_and_point_at_the_target():
    center = np.array([3000.0, 0.0, 2000.0])
    R, t = _looking_down_at(center)
    K = np.array([[600.0, 0, 639.5], [0, 600.0, 359.5], [0, 0, 1]])
    w = camera_wedges(R[None], t[None], K[None], np.array([[1280, 720]]), np.eye(3), length_mm=1000.0)[0]
    assert w[0] == pytest.approx([3000.0, 0.0])
    assert w[2] == pytest.approx([2000.0, 0.0])          # the optical axis points at the origin
    assert np.linalg.norm(w[1] - w[0]) == pytest.approx(1000.0)
    assert (w[1, 1] - w[0, 1]) * (w[3, 1] - w[0, 1]) < 0  # the edges lie either side
    assert to_plan(np.array([1.0, 2.0, 3.0]), np.eye(3)) == pytest.approx([1.0, 2.0])


def test_centroid_and_point_in_polygon():
    square = np.array([[0, 0], [2, 0], [2, 2], [0, 2]])
    assert polygon_centroid(square) == pytest.approx([1, 1])
    assert contains(square, np.array([[1, 1], [3, 1], [-0.5, 0.5]])).tolist() == [True, False, False]
    assert polygon_centroid(np.array([[0, 0], [1, 1], [2, 2]])) == pytest.approx([1, 1])  # degenerate
