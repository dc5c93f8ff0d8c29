"""Exporters: each file is opened with the format's own reader and checked for values and units."""

import re
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from test_calibration_file import assert_same_geometry, rig_calibration

from cellkit.core.calib.calibration import Calibration, CameraModel
from cellkit.core.errors import CalibrationError, CellkitError
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.io.exporters import export_calibration
from cellkit.io.importers import read_opencv_yaml, read_pose2sim_toml

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "pose2sim_calibration"


def test_opencv_yaml_opens_with_cv2_filestorage(tmp_path):
    calibration = rig_calibration()
    [path] = export_calibration(calibration, "opencv", tmp_path / "rig.yaml")
    fs = cv2.FileStorage(str(path), cv2.FileStorage_READ)
    assert fs.isOpened()
    names = fs.getNode("camera_names")
    assert [names.at(i).string() for i in range(names.size())] == ["left", "right", "top"]
    assert fs.getNode("nb_cameras").real() == 3 and fs.getNode("cam_ids").string() == "left,right,top"
    assert fs.getNode("units").string() == "mm" and fs.getNode("reference").string() == "left"
    assert fs.getNode("board_width").real() == 7 and fs.getNode("square_size").real() == 25.0
    cam = calibration.camera("top")
    np.testing.assert_array_equal(fs.getNode("top_camera_matrix").mat(), cam.K)
    np.testing.assert_array_equal(fs.getNode("top_distortion_coefficients").mat().ravel(), cam.dist)
    np.testing.assert_array_equal(fs.getNode("top_R").mat(), cam.R)
    np.testing.assert_array_equal(fs.getNode("top_T").mat().ravel(), cam.t)  # mm, bit for bit
    assert fs.getNode("top_image_width").real() == 1280 and fs.getNode("top_image_height").real() == 720
    fs.release()


def test_opencv_yaml_round_trip_with_awkward_names(tmp_path):
    calibration = rig_calibration(names=("cam 1", "2nd-cam", "cam/1"))
    [path] = export_calibration(calibration, "opencv", tmp_path / "rig.yml")
    back = read_opencv_yaml(path)
    assert_same_geometry(calibration, back)
    assert back.reference == "cam 1" and back.board == calibration.board
    assert [c.n_views for c in back.cameras] == [40, 41, 42]
    assert [c.rms_px for c in back.cameras] == pytest.approx([0.21, 0.22, 0.23])


def test_pose2sim_toml_values_and_units(tmp_path):
    calibration = rig_calibration(k3=0.0)
    [path] = export_calibration(calibration, "pose2sim", tmp_path / "Calib.toml")
    document = tomllib.loads(path.read_text())
    assert list(document) == ["left", "right", "top", "metadata"]
    assert document["metadata"] == {"adjusted": False, "error": 0.0}
    for cam in calibration.cameras:
        table = document[cam.name]
        assert table["name"] == cam.name and table["size"] == [1280.0, 720.0] and table["fisheye"] is False
        np.testing.assert_array_equal(table["matrix"], cam.K)
        assert table["distortions"] == pytest.approx(cam.dist[:4].tolist(), abs=0)  # k3 = 0 left out
        np.testing.assert_allclose(rotvec_to_matrix(np.array(table["rotation"])), cam.R, atol=1e-12)
        np.testing.assert_allclose(np.array(table["translation"]) * 1000.0, cam.t, atol=1e-9)  # metres
    assert_same_geometry(calibration, read_pose2sim_toml(path), atol_t_mm=1e-9)


def test_pose2sim_toml_keeps_a_nonzero_k3(tmp_path):
    calibration = rig_calibration(k3=0.012)
    [path] = export_calibration(calibration, "pose2sim", tmp_path / "Calib.toml")
    assert tomllib.loads(path.read_text())["top"]["distortions"][4] == pytest.approx(0.036)
    assert_same_geometry(calibration, read_pose2sim_toml(path))


def _layout(text: str) -> list[str]:
    """The file with numbers and camera names blanked out: what Pose2Sim's writer fixes."""
    text = re.sub(r"-?\d+\.\d+(e[-+]?\d+)?", "#", text)
    return [re.sub(r"int_cam0\d_img", "NAME", line) for line in text.splitlines()]


def test_pose2sim_toml_matches_pose2sims_own_layout(tmp_path):
    """Re-export Pose2Sim's real Calib_scene.toml: same lines, tables and value kinds as the original."""
    original = (SAMPLE / "Calib_scene.toml").read_text()
    calibration = read_pose2sim_toml(SAMPLE / "Calib_scene.toml")
    [path] = export_calibration(calibration, "pose2sim", tmp_path / "Calib.toml")
    assert _layout(path.read_text()) == _layout(original)
    ours, theirs = tomllib.loads(path.read_text()), tomllib.loads(original)
    for key in theirs:
        if key != "metadata":
            np.testing.assert_allclose(ours[key]["translation"], theirs[key]["translation"], rtol=0, atol=1e-15)
            np.testing.assert_allclose(ours[key]["rotation"], theirs[key]["rotation"], rtol=0, atol=1e-12)
            assert ours[key]["matrix"] == theirs[key]["matrix"]


def test_ros_camera_info_per_camera(tmp_path):
    calibration = rig_calibration()
    paths = export_calibration(calibration, "ros", tmp_path / "camera_info")
    assert [p.name for p in paths[:3]] == ["left.yaml", "right.yaml", "top.yaml"]  # then the transforms (test_ros.py)
    for cam, path in zip(calibration.cameras, paths):
        info = yaml.safe_load(path.read_text())
        assert info["image_width"] == 1280 and info["image_height"] == 720 and info["camera_name"] == cam.name
        assert info["distortion_model"] == "plumb_bob"
        assert info["camera_matrix"]["rows"] == 3 and info["camera_matrix"]["cols"] == 3
        assert info["camera_matrix"]["data"] == cam.K.ravel().tolist()
        assert info["distortion_coefficients"]["data"] == cam.dist.tolist()
        assert info["rectification_matrix"]["data"] == np.eye(3).ravel().tolist()
        P = np.array(info["projection_matrix"]["data"]).reshape(info["projection_matrix"]["rows"], 4)
        np.testing.assert_array_equal(P, np.hstack([cam.K, np.zeros((3, 1))]))
        numbers = info["camera_matrix"]["data"] + info["distortion_coefficients"]["data"]
        assert all(isinstance(v, float) for v in numbers)  # YAML 1.1 readers must not see strings


def test_ros_small_numbers_stay_floats_for_yaml_1_1_readers(tmp_path):
    cam = rig_calibration().cameras[0]
    tiny = CameraModel("c", cam.image_size, cam.K, np.array([1e-05, -1e-07, 0.0, 3e-20, 2.0]), cam.R, cam.t)
    path, *_transforms = export_calibration(Calibration(None, "c", (tiny,)), "ros", tmp_path)
    assert yaml.safe_load(path.read_text())["distortion_coefficients"]["data"] == [1e-05, -1e-07, 0.0, 3e-20, 2.0]


def test_kalibr_camchain_chains_relative_poses_in_metres(tmp_path):
    calibration = rig_calibration(k3=0.0)
    [path] = export_calibration(calibration, "kalibr", tmp_path / "camchain.yaml")
    chain = yaml.safe_load(path.read_text())
    assert list(chain) == ["cam0", "cam1", "cam2"] and "T_cn_cnm1" not in chain["cam0"]
    R_world, t_world = calibration.cameras[0].R, calibration.cameras[0].t / 1000.0
    for i, cam in enumerate(calibration.cameras):
        entry = chain[f"cam{i}"]
        assert entry["camera_model"] == "pinhole" and entry["distortion_model"] == "radtan"
        assert entry["intrinsics"] == [cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]]
        assert entry["distortion_coeffs"] == cam.dist[:4].tolist()
        assert entry["resolution"] == [1280, 720] and entry["rostopic"] == f"/{cam.name}/image_raw"
        if i:
            T = np.array(entry["T_cn_cnm1"])
            np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
            R_world, t_world = T[:3, :3] @ R_world, T[:3, :3] @ t_world + T[:3, 3]  # chain from cam0
            np.testing.assert_allclose(R_world, cam.R, atol=1e-12)
            np.testing.assert_allclose(t_world * 1000.0, cam.t, atol=1e-9)
    assert chain["cam0"]["cam_overlaps"] == [1] and chain["cam2"]["cam_overlaps"] == []  # right-top disabled


def test_single_file_formats_accept_a_folder(tmp_path):
    calibration = rig_calibration(k3=0.0)
    names = {fmt: export_calibration(calibration, fmt, tmp_path)[0].name for fmt in ("opencv", "pose2sim", "kalibr")}
    assert names == {"opencv": "calibration.yaml", "pose2sim": "Calib.toml", "kalibr": "camchain.yaml"}


def test_unknown_format_and_nan_geometry_are_refused(tmp_path):
    with pytest.raises(CellkitError, match="unknown export format 'colmap'"):
        export_calibration(rig_calibration(), "colmap", tmp_path / "x")
    cam = rig_calibration().cameras[0]
    bad = CameraModel("c", cam.image_size, np.where(np.eye(3) == 1, np.nan, cam.K), cam.dist, cam.R, cam.t)
    for fmt in ("opencv", "pose2sim", "ros", "kalibr"):
        with pytest.raises(CalibrationError, match=r"cameras\[0\] \('c'\)\.K contains NaN"):
            export_calibration(Calibration(None, "c", (bad,)), fmt, tmp_path / fmt)
    assert list(tmp_path.iterdir()) == []
