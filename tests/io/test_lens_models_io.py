"""Lens models in the calibration file and every exporter: carried, named, or refused, never dropped."""

import json
import tomllib

import numpy as np
import pytest
import yaml
from test_calibration_file import rig_calibration

from cellkit.core.calib.calibration import Calibration, CameraModel, CameraStd
from cellkit.core.errors import CalibrationError, InputError
from cellkit.io.calibration_file import read_calibration, write_calibration
from cellkit.io.exporters import export_calibration
from cellkit.io.importers import read_opencv_yaml, read_pose2sim_toml

FISHEYE = np.array([0.021, -0.0043, 0.0011, -0.00021])
RATIONAL = np.array([0.52, 0.081, -2e-4, 1e-4, 0.0013, 0.87, 0.19, 0.012])


def lens_rig() -> Calibration:
    """The three-camera rig with a radtan (k3 = 0), a fisheye and a rational camera."""
    base = rig_calibration(k3=0.0)
    left, right, top = base.cameras
    std = CameraStd(0.3, 0.3, 0.2, 0.2, dist=(1e-4, float("nan"), 2e-5, 3e-6))
    cameras = (left, CameraModel(right.name, right.image_size, right.K, FISHEYE, right.R, right.t, 0.2, 30, std, "fisheye"),
               CameraModel(top.name, top.image_size, top.K, RATIONAL, top.R, top.t, 0.25, 20, model="rational"))
    return Calibration(base.board, base.reference, cameras, base.pairs, base.metrics)


def test_json_round_trip_keeps_each_camera_model_and_its_coefficients(tmp_path):
    path = write_calibration(lens_rig(), tmp_path / "calibration.json")
    document = json.loads(path.read_text())
    assert [c["model"] for c in document["cameras"]] == ["radtan", "fisheye", "rational"]
    back = read_calibration(path)
    assert [c.model for c in back.cameras] == ["radtan", "fisheye", "rational"]
    np.testing.assert_array_equal(back.cameras[1].dist, FISHEYE)
    np.testing.assert_array_equal(back.cameras[2].dist, RATIONAL)
    assert back.cameras[1].std.dist[0] == 1e-4 and np.isnan(back.cameras[1].std.dist[1])
    # the projection uses the model: a fisheye camera projects as cv2.fisheye does
    points = np.array([[300.0, -200.0, 900.0], [-50.0, 80.0, 400.0]])
    np.testing.assert_allclose(back.cameras[1].project(points), lens_rig().cameras[1].project(points), atol=1e-9)


def test_files_without_model_read_as_radtan_and_wrong_counts_are_refused(tmp_path):
    path = write_calibration(rig_calibration(), tmp_path / "calibration.json")
    document = json.loads(path.read_text())
    for cam in document["cameras"]:
        del cam["model"]  # a file written before lens models
    path.write_text(json.dumps(document))
    assert {c.model for c in read_calibration(path).cameras} == {"radtan"}
    document["cameras"][1]["model"] = "fisheye"  # 5 coefficients: not a fisheye
    path.write_text(json.dumps(document))
    with pytest.raises(InputError, match=r"cameras\[1\] \('right'\)\.dist must have shape 4, got 5 .*fisheye lens model has 4"):
        read_calibration(path)
    document["cameras"][1]["model"] = "omnidir"
    path.write_text(json.dumps(document))
    with pytest.raises(InputError, match=r"model is 'omnidir'; expected one of radtan, rational, fisheye"):
        read_calibration(path)


def test_ros_camera_info_names_each_distortion_model(tmp_path):
    paths = export_calibration(lens_rig(), "ros", tmp_path)
    infos = [yaml.safe_load(p.read_text()) for p in paths if "distortion_model" in p.read_text()]
    assert [i["distortion_model"] for i in infos] == ["plumb_bob", "equidistant", "rational_polynomial"]
    assert infos[1]["distortion_coefficients"]["data"] == FISHEYE.tolist()
    assert infos[2]["distortion_coefficients"]["data"] == RATIONAL.tolist()


def test_opencv_and_pose2sim_carry_every_coefficient_and_read_back(tmp_path):
    calibration = lens_rig()
    [yml] = export_calibration(calibration, "opencv", tmp_path / "calibration.yaml")
    [toml] = export_calibration(calibration, "pose2sim", tmp_path / "Calib.toml")
    tables = tomllib.loads(toml.read_text())
    assert [tables[n]["fisheye"] for n in calibration.names] == [False, True, False]
    assert tables["top"]["distortions"] == pytest.approx(RATIONAL.tolist(), abs=0)
    for back in (read_opencv_yaml(yml), read_pose2sim_toml(toml)):
        assert [c.model for c in back.cameras] == ["radtan", "fisheye", "rational"]
        for a, b in zip(calibration.cameras, back.cameras):
            np.testing.assert_allclose(b.dist, a.dist, rtol=1e-12, atol=1e-15)


def test_kalibr_writes_pinhole_equi_and_refuses_what_it_cannot_hold(tmp_path):
    radtan, fisheye, rational = lens_rig().cameras
    two = Calibration(None, radtan.name, (radtan, fisheye))
    [path] = export_calibration(two, "kalibr", tmp_path / "camchain.yaml")
    chain = yaml.safe_load(path.read_text())
    assert chain["cam1"]["camera_model"] == "pinhole" and chain["cam1"]["distortion_model"] == "equidistant"
    assert chain["cam1"]["distortion_coeffs"] == FISHEYE.tolist()
    with pytest.raises(CalibrationError, match="camera 'top' to Kalibr: Kalibr has no rational"):
        export_calibration(Calibration(None, radtan.name, (radtan, rational)), "kalibr", tmp_path / "r.yaml")
    # k3 used to be dropped with a comment: a 13 px shift at an image corner in issue 12's experiment
    with_k3 = rig_calibration(k3=0.012)
    with pytest.raises(CalibrationError, match=r"camera 'left' to Kalibr: its k3 = 0\.012 .*only k1, k2, p1, p2"):
        export_calibration(with_k3, "kalibr", tmp_path / "k3.yaml")
    assert not (tmp_path / "r.yaml").exists() and not (tmp_path / "k3.yaml").exists()
