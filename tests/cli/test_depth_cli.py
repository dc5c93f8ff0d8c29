"""`cellkit depth` on rendered RGB-D sessions (colour 640 x 360, depth 160 x 120, 5 views)."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from cellkit.core.geometry import rotation_angle_deg
from cellkit.core.synth.depth import synthesize_rgbd
from cellkit.io.calibration_file import read_calibration
from cellkit.io.synth.depth import DEPTH_TRUTH_NAME, write_rgbd_session


@pytest.fixture(scope="module")
def scene():
    return synthesize_rgbd(0, 5, depth_size=(160, 120), colour_size=(640, 360))


@pytest.fixture(scope="module")
def pristine(tmp_path_factory, scene):
    return write_rgbd_session(tmp_path_factory.mktemp("rgbd") / "s", scene)


def test_depth_recovers_the_extrinsics_and_reports_before_and_after(cli, pristine, tmp_path):
    session = shutil.copytree(pristine, tmp_path / "s")
    out = tmp_path / "out.json"
    rc, stdout, err = cli("depth", session, "--calibration", session / "calibration.json", "--out", out, "--jobs", "1")
    assert rc == 0, err
    assert "depth cameras" in stdout and f"wrote {out}" in stdout
    truth = json.loads((session / DEPTH_TRUTH_NAME).read_text())
    (result,) = read_calibration(out).depth
    R, t = np.array(truth["R"]), np.array(truth["t"])
    # board poses by PnP on the rendered colour images, 160 x 120 depth, 5 views, the joint fit: measured 0.014 deg,
    # 0.8 mm, 9e-4 of scale from the truth (three scenes: 0.014-0.031 deg, 0.8-1.6 mm, 4e-4-1.1e-3; the second
    # stage 0.021-0.069 deg, 0.3-2.0 mm, 0-9e-4), starting 0.6 deg, 4 mm and 0.69 % off
    assert rotation_angle_deg(result.nominal_R, R) == pytest.approx(0.6)
    assert rotation_angle_deg(result.depth.R, R) < 0.2
    assert np.linalg.norm(result.depth.t - t) < 2.5
    assert abs(result.scale - truth["scale"]) < 1.5e-3 < abs(truth["scale"] - 1)
    assert result.n_views == 5 and not result.aligned
    assert result.after.orthogonal_mm < 0.5 * result.before.orthogonal_mm
    # the per-view errors follow the labelled depth frames, named by their files
    assert len(set(result.views)) == 5 and set(result.views) <= {p.name for p in (session / "rgbd" / "depth").iterdir()}
    assert len(result.before.view_orthogonal_mm) == len(result.after.view_longitudinal_mm) == 5
    assert np.all(np.array(result.after.view_orthogonal_mm) < np.array(result.before.view_orthogonal_mm))
    assert result.after.depth_to_colour_px < result.before.depth_to_colour_px
    # the colour calibration the result was added to is unchanged
    np.testing.assert_array_equal(read_calibration(out).cameras[0].K, read_calibration(session / "calibration.json").cameras[0].K)


def test_aligned_depth(cli, tmp_path):
    scene = synthesize_rgbd(0, 5, depth_size=(160, 120), colour_size=(320, 180))
    session = write_rgbd_session(tmp_path / "a", scene, aligned=True)
    rc, stdout, err = cli("depth", session, "--calibration", session / "calibration.json", "--jobs", "1")
    assert rc == 0, err
    (result,) = read_calibration(session / "calibration.json").depth
    assert result.aligned and result.depth.image_size == (320, 180)
    # registered depth: the truth is the identity, which the fit (started there) keeps within PnP's error
    assert rotation_angle_deg(result.depth.R, np.eye(3)) < 0.5 and np.linalg.norm(result.depth.t) < 3.0
    # within 4 of its own sigma (0.8e-3 here): a one-camera session retries every miss, so all 5 colour
    # views are used (the fifth, found by the SB retry, within 0.16 px of the truth), and the scale moved
    assert abs(result.scale - scene.errors.scale) < 4 * result.scale_std < 4e-3
    # holding the scale at 1 leaves the scale error to the translation along the axis
    rc, _, err = cli("depth", session, "--calibration", session / "calibration.json", "--jobs", "1", "--no-scale")
    (held,) = read_calibration(session / "calibration.json").depth
    assert rc == 0 and held.scale == 1.0 and abs(held.depth.t[2]) > 3.0


def test_a_board_never_found_in_depth_names_the_files(cli, pristine, tmp_path):
    session = shutil.copytree(pristine, tmp_path / "s")
    frames = sorted((session / "rgbd" / "depth").iterdir())
    for path in frames:
        cv2.imwrite(str(path), np.zeros((120, 160), np.uint16))
    rc, _, err = cli("depth", session, "--calibration", session / "calibration.json", "--jobs", "1")
    assert rc == 2
    assert "camera 'rgbd': the board was found in 0 depth frames of 5" in err
    assert f"{frames[0]}: only 0 pixels with depth where the board should be" in err


def test_an_8_bit_depth_frame_is_named(cli, pristine, tmp_path):
    session = shutil.copytree(pristine, tmp_path / "s")
    path = sorted((session / "rgbd" / "depth").iterdir())[2]
    cv2.imwrite(str(path), np.zeros((120, 160), np.uint8))
    rc, _, err = cli("depth", session, "--calibration", session / "calibration.json", "--jobs", "1")
    assert rc == 2 and f"{path}: a depth frame must be a single-channel 16-bit PNG" in err


def test_frames_missed_from_far_off_device_extrinsics_are_found_from_the_fit(cli, tmp_path):
    # 10 deg / 60 mm off: the board is found in 3 of the 5 depth frames where the device's extrinsics put it,
    # then in all 5 from the first fit's extrinsics
    scene = synthesize_rgbd(0, 5, depth_size=(160, 120), colour_size=(640, 360), nominal_error=(10.0, 60.0))
    session = write_rgbd_session(tmp_path / "far", scene)
    rc, _, err = cli("depth", session, "--calibration", session / "calibration.json", "--jobs", "1")
    assert rc == 0, err
    (result,) = read_calibration(session / "calibration.json").depth
    assert result.n_views == 5 and "board not found" not in err
    assert rotation_angle_deg(result.depth.R, scene.depth.R) < 0.6 and np.linalg.norm(result.depth.t - scene.depth.t) < 3.0
