"""`cellkit calibrate` on the shipped real fisheye camera (sample_data/ros_fisheye_mono): one camera, a 6 x 8
board that looks the same after a half turn, a lens the default model cannot follow."""

import json
import re
import shutil
from pathlib import Path

import pytest

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "ros_fisheye_mono"


@pytest.fixture
def session(tmp_path):
    return shutil.copytree(SAMPLE, tmp_path / "ros_fisheye_mono")


def test_calibrate_uses_every_view_and_matches_opencv(cli, session):
    rc, out, err = cli("calibrate", session, "--jobs", "1")
    assert rc == 0, err
    cal = json.loads((session / "calibration.json").read_text())
    (cam,) = cal["cameras"]
    assert cam["model"] == "fisheye" and cam["n_views"] == 24
    assert cam["K"][0][0] == pytest.approx(290.06, rel=0.01)  # plain cv2.fisheye.calibrate on the same images
    assert cal["metrics"]["rms_px"] <= 1.1 * 0.700
    assert "lens_misfit" not in json.dumps(cal["metrics"]["warnings"])


def test_the_option_wins_over_cellkit_toml_and_the_wrong_model_is_named(cli, session):
    rc, out, err = cli("calibrate", session, "--lens", "radtan", "--jobs", "1")
    assert rc == 0, err
    assert "note: --lens radtan: camera cam is a radtan lens (cellkit.toml's [lens] says fisheye)" in out
    assert re.search(r"WARNING: camera cam: the (fisheye|rational) lens model fits its views", out)
