"""The RGB-D session layout (``<cam>/depth/<t_ms>.png``, ``[depth]`` in cellkit.toml) and the calibration's ``depth`` key."""

from __future__ import annotations

import dataclasses
import json
import tomllib

import cv2
import numpy as np
import pytest
import tomli_w

from cellkit.core.sensors.depth_fit import DepthErrors, DepthResult
from cellkit.core.errors import InputError
from cellkit.core.synth.depth import synthesize_rgbd
from cellkit.io.sensors.depth import match_depth_frames, read_depth_cameras, read_depth_png
from cellkit.io.calib.session import read_session
from cellkit.io.calibration_file import read_calibration, write_calibration
from cellkit.io.synth.depth import write_rgbd_session


@pytest.fixture(scope="module")
def scene():
    return synthesize_rgbd(2, 3, depth_size=(160, 120), colour_size=(320, 180))


@pytest.fixture
def session(tmp_path, scene):
    return write_rgbd_session(tmp_path / "s", scene)


def _edit_config(root, change):
    config = tomllib.loads((root / "cellkit.toml").read_text())
    change(config)
    (root / "cellkit.toml").write_text(tomli_w.dumps(config))


def test_depth_camera_as_the_device_reports_it(session, scene):
    (depth,) = read_depth_cameras(read_session(session))
    assert depth.camera == "rgbd" and not depth.aligned and len(depth.frames) == 3
    assert depth.margin_mm == scene.margin_mm and depth.noise == scene.errors.noise
    # cellkit.toml holds depth -> colour; the camera model holds colour -> depth, the nominal one
    np.testing.assert_allclose(depth.intrinsics.R, scene.nominal.R, atol=1e-12)
    np.testing.assert_allclose(depth.intrinsics.t, scene.nominal.t, atol=1e-9)
    np.testing.assert_allclose(depth.intrinsics.K, scene.depth.K)
    image = read_depth_png(depth.frames[0][1])
    assert image.dtype == np.uint16 and image.shape == (120, 160) and 500 < np.median(image[image > 0]) < 3000
    # depth frames are 7 ms after the colour ones: matched within the tolerance, not beyond
    colour_times = np.array([f.time_ms for f in read_session(session).frames["rgbd"]])
    assert list(match_depth_frames(depth, colour_times, 60.0)) == [0, 1, 2]
    assert list(match_depth_frames(depth, colour_times, 5.0)) == [-1, -1, -1]


def test_an_8_bit_depth_png_is_named(session):
    (depth,) = read_depth_cameras(read_session(session))
    path = depth.frames[1][1]
    cv2.imwrite(str(path), np.zeros((120, 160, 3), np.uint8))
    with pytest.raises(InputError, match=rf"{path.name}: a depth frame must be a single-channel 16-bit PNG.*8-bit with 3 channels"):
        read_depth_png(path)


def test_missing_depth_intrinsics_are_named(session):
    _edit_config(session, lambda c: c["depth"]["rgbd"].pop("K"))
    with pytest.raises(InputError, match=r"cellkit.toml: \[depth.rgbd\] needs size, K, R and t .* K is missing"):
        read_depth_cameras(read_session(session))
    _edit_config(session, lambda c: c["depth"].pop("rgbd"))
    with pytest.raises(InputError, match=r"rgbd/depth: camera 'rgbd' has depth frames but .*cellkit.toml has no \[depth.rgbd\]"):
        read_depth_cameras(read_session(session))


def test_missing_margin_and_a_section_without_frames_are_named(session):
    _edit_config(session, lambda c: c["depth"].pop("board_margin_mm"))
    with pytest.raises(InputError, match=r"\[depth\] needs board_margin_mm"):
        read_depth_cameras(read_session(session))
    _edit_config(session, lambda c: c["depth"].update(board_margin_mm=30))
    for path in (session / "rgbd" / "depth").iterdir():
        path.unlink()
    (session / "rgbd" / "depth").rmdir()
    with pytest.raises(InputError, match=r"\[depth.rgbd\] is given but .*rgbd/depth does not exist"):
        read_depth_cameras(read_session(session))


def test_aligned_session_uses_the_colour_intrinsics(tmp_path, scene):
    root = write_rgbd_session(tmp_path / "a", scene, aligned=True)
    (depth,) = read_depth_cameras(read_session(root))
    assert depth.aligned and depth.intrinsics is None
    assert read_depth_png(depth.frames[0][1]).shape == (180, 320)


def test_calibration_file_round_trips_the_depth_entry(session, scene, tmp_path):
    base = read_calibration(session / "calibration.json")
    errors = DepthErrors(3.0, 12.5, float("nan"), 100, 20, (2.5, float("nan"), 3.0), (11.0, 12.0, 14.0))
    views = ("1000.png", "2000.png", "3000.png")
    result = DepthResult("rgbd", scene.depth, scene.nominal.R, scene.nominal.t, 1.004, False, errors,
                         dataclasses.replace(errors, orthogonal_mm=1.5, view_orthogonal_mm=(1.0, 2.0, 1.5)), 3,
                         (0.01, 0.02, 0.03), (0.2, 0.3, 0.4), 1e-4, views)
    path = write_calibration(dataclasses.replace(base, depth=(result,)), tmp_path / "c.json")
    (back,) = read_calibration(path).depth
    assert back.views == views and back.after.view_orthogonal_mm == (1.0, 2.0, 1.5)
    assert back.before.view_longitudinal_mm == (11.0, 12.0, 14.0) and np.isnan(back.before.view_orthogonal_mm[1])
    np.testing.assert_allclose(back.depth.R, scene.depth.R, atol=1e-12)
    np.testing.assert_allclose(back.depth.t, scene.depth.t)
    np.testing.assert_allclose(back.depth.K, scene.depth.K)
    assert (back.scale, back.n_views, back.after.orthogonal_mm, back.before.n_limit_points) == (1.004, 3, 1.5, 20)
    assert np.isnan(back.before.depth_to_colour_px) and back.translation_std_mm == (0.2, 0.3, 0.4)
    # a file from before the per-view errors reads with none; a list that does not match the views is named
    bare = dataclasses.replace(result, views=(), before=DepthErrors(3.0, 12.5, 1.0, 100, 20),
                               after=DepthErrors(1.5, 12.5, 1.0, 100, 20))
    (old,) = read_calibration(write_calibration(dataclasses.replace(base, depth=(bare,)), tmp_path / "o.json")).depth
    assert old.views == () and old.after.view_orthogonal_mm == () == old.before.view_longitudinal_mm
    document = json.loads(path.read_text())
    document["depth"][0]["after"]["view_orthogonal_mm"] = [1.0, 2.0]
    (tmp_path / "s.json").write_text(json.dumps(document))
    with pytest.raises(InputError, match=r"depth\[0\].after.view_orthogonal_mm must be a list of 3 numbers"):
        read_calibration(tmp_path / "s.json")
    text = path.read_text().replace('"camera": "rgbd",\n      "aligned"', '"camera": "nope",\n      "aligned"')
    path.write_text(text)
    with pytest.raises(InputError, match=r"depth\[0\].camera 'nope' is not one of the cameras"):
        read_calibration(path)


def test_a_section_for_an_unknown_camera_and_a_session_without_depth(session):
    _edit_config(session, lambda c: c["depth"].update(cam9={"aligned": True}))
    with pytest.raises(InputError, match=r"\[depth.cam9\] names no camera of the session \(cameras: rgbd\)"):
        read_depth_cameras(read_session(session))
    _edit_config(session, lambda c: (c["depth"].pop("cam9"), c["depth"].pop("rgbd")))
    for path in (session / "rgbd" / "depth").iterdir():
        path.unlink()
    (session / "rgbd" / "depth").rmdir()
    assert read_depth_cameras(read_session(session)) == ()
