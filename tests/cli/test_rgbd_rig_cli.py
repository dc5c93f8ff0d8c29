"""`cellkit synth --depth CAM`, then `cellkit calibrate`: a rendered multi-camera RGB-D session, end to end.

Three cameras on an arc (`--layout arc`, 640 x 360 colour), cam2 with a D455-like depth channel (424 x 240), 6 sets
and 2 close-ups per camera. The depth rows join the rig's bundle adjustment; the result is checked against the truth
the writer put in truth.json.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cellkit.core.calib.evaluation.accuracy import compare_to_truth
from cellkit.core.geometry import rotation_angle_deg
from cellkit.io.calibration_file import read_calibration
from cellkit.io.synth.session import read_synth_truth

SYNTH = ("--layout", "arc", "--image-scale", "0.5", "--cameras", "3", "--sets", "6", "--closeups", "2",
         "--depth", "cam2", "--jobs", "1", "--quiet")


@pytest.fixture(scope="module")
def rgbd_session(tmp_path_factory):
    from cellkit.cli import main

    root = tmp_path_factory.mktemp("rgbd_rig") / "session"
    assert main(["synth", str(root), *SYNTH]) == 0
    return root


def _colour_errors(calibration, root):
    return compare_to_truth(calibration, list(read_synth_truth(root).cameras))


def test_synth_writes_the_depth_channel_and_its_truth(rgbd_session):
    import tomllib

    config = tomllib.loads((rgbd_session / "cellkit.toml").read_text())
    assert set(config["depth"]) == {"board_margin_mm", "sigma_at_1m_mm", "cam2"}
    assert config["depth"]["cam2"]["size"] == [424, 240]
    frames = sorted((rgbd_session / "cam2" / "depth").iterdir())
    colour = sorted(p for p in (rgbd_session / "cam2").iterdir() if p.suffix == ".png")
    assert len(frames) == len(colour) == 6  # one depth frame per colour frame, 7 ms after it
    assert [int(p.stem) for p in frames] == [int(p.stem) + 7 for p in colour]
    assert not (rgbd_session / "cam1" / "depth").exists()
    synth = read_synth_truth(rgbd_session)
    (truth,) = synth.data["depth"]
    assert truth["camera"] == "cam2" and 0.003 <= abs(truth["scale"] - 1) <= 0.008
    # the depth pixels, through the true depth camera and scale, land on the room: the floor 800 mm below the table
    # top along the bottom row, the wall 2.6 m away along the top row (depth std 4 mm at 2 m, 14 mm at 3.8 m)
    image = cv2.imread(str(frames[0]), cv2.IMREAD_UNCHANGED)
    colour = synth.cameras[1]
    K, R, t = (np.array(truth[k]) for k in ("K", "R", "t"))
    for row, axis, where in ((image.shape[0] - 1, 2, -800.0), (0, 1, 2600.0)):
        u = np.flatnonzero(image[row])
        rays = np.linalg.solve(K, np.stack([u, np.full(u.size, row), np.ones(u.size)])).T
        x_depth = rays * (image[row, u] / truth["scale"])[:, None]
        x_world = ((x_depth - t) @ R - colour.t) @ colour.R  # depth -> colour -> table frame
        assert u.size > 0.25 * image.shape[1] and np.median(x_world[:, axis]) == pytest.approx(where, abs=5.0)


def test_calibrate_fits_the_depth_camera_with_the_rig(cli, rgbd_session, tmp_path):
    out = tmp_path / "joint.json"
    rc, stdout, err = cli("calibrate", rgbd_session, "--jobs", "1", "--out", out)
    assert rc == 0, err
    assert "board not found in depth" not in err and "depth cameras" in stdout
    calibration = read_calibration(out)
    errors = _colour_errors(calibration, rgbd_session)
    # worst camera on seeds 0-5 of this session: rotation 0.04-0.19 deg, camera centre 0.6-4.5 mm, focal
    # 0.03-0.14 %; this seed (0): 0.038 deg, 0.61 mm, 0.046 %
    assert max(e.rotation_deg for e in errors) < 0.25
    assert max(e.translation_mm for e in errors) < 5.0
    assert max(e.focal_pct for e in errors) < 0.2
    (depth,) = calibration.depth
    (truth,) = read_synth_truth(rgbd_session).data["depth"]
    R, t = np.array(truth["R"]), np.array(truth["t"])
    # the device's extrinsics start 0.6 deg / 4 mm and the scale 0.3-0.8 % off; the joint fit on seeds 0-5:
    # 0.04-0.12 deg, 0.2-2.9 mm (its 1 sigma 0.7-1.2 mm), scale +2e-4..+1.1e-3 (this seed: 0.043 deg, 1.3 mm, +8.9e-4)
    assert depth.camera == "cam2" and depth.n_views == 6 and not depth.aligned
    assert rotation_angle_deg(depth.nominal_R, R) == pytest.approx(0.6)
    assert rotation_angle_deg(depth.depth.R, R) < 0.15
    assert np.linalg.norm(depth.depth.t - t) < 3.0
    assert abs(depth.scale - truth["scale"]) < 1.5e-3 < abs(truth["scale"] - 1)
    assert depth.after.orthogonal_mm < 0.5 * depth.before.orthogonal_mm
    assert depth.after.depth_to_colour_px < depth.before.depth_to_colour_px
    assert len(depth.views) == 6 and set(depth.views) <= {p.name for p in (rgbd_session / "cam2" / "depth").iterdir()}


def test_depth_pass_off_leaves_the_depth_out(cli, rgbd_session, tmp_path):
    out = tmp_path / "off.json"
    rc, stdout, err = cli("calibrate", rgbd_session, "--jobs", "1", "--depth-pass", "off", "--out", out)
    assert rc == 0, err
    calibration = read_calibration(out)
    assert calibration.depth == () and "depth cameras" not in stdout
    errors = _colour_errors(calibration, rgbd_session)
    assert max(e.rotation_deg for e in errors) < 0.25 and max(e.translation_mm for e in errors) < 5.0


def test_synth_refuses_a_depth_camera_not_in_the_rig_and_a_scaled_table(cli, tmp_path):
    rc, _, err = cli("synth", tmp_path / "a", "--layout", "arc", "--cameras", "2", "--depth", "cam3", "--quiet",
                     "--sets", "1", "--closeups", "0")
    assert rc == 2 and "depth camera cam3: no such camera in the synthetic rig (cameras: cam1, cam2)" in err
    rc, _, err = cli("synth", tmp_path / "b", "--image-scale", "0.5", "--quiet")
    assert rc == 2 and "only the arc layout's images can be scaled" in err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
