"""Importers: Pose2Sim/anipose TOML, Qualisys qca, and clear errors on bad files."""

import tomllib
from pathlib import Path

import numpy as np
import pytest
from test_calibration_file import assert_same_geometry, rig_calibration

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import Calibration
from cellkit.core.errors import InputError
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.io.calibration_file import read_calibration, write_calibration
from cellkit.io.exporters import export_calibration
from cellkit.io.importers import read_opencv_yaml, read_pose2sim_toml, read_qualisys_qca

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "pose2sim_calibration"


def test_pose2sim_sample_reads_in_millimetres():
    calibration = read_pose2sim_toml(SAMPLE / "Calib_scene.toml", board=Board(4, 7, 60.0))
    assert calibration.names == ["int_cam01_img", "int_cam02_img", "int_cam03_img", "int_cam04_img"]
    assert calibration.reference == "int_cam01_img" and calibration.board == Board(4, 7, 60.0)
    cam = calibration.camera("int_cam01_img")
    assert cam.image_size == (1088, 1920)
    np.testing.assert_allclose(cam.t, [260.9476905995074, 964.1586618892432, 2932.963441842366], rtol=1e-15)
    assert cam.K[0, 0] == 1671.5012042021037 and cam.K[1, 2] == 933.0074897877159
    np.testing.assert_array_equal(cam.dist, [-0.05310342256182765, 0.1510044676505964, -0.00011989435671705446,
                                             0.0006503403122568441, 0.0])
    np.testing.assert_allclose(cam.R, rotvec_to_matrix(np.array([1.678784562972848, 1.031972654261743,
                                                                  -0.3910235872501538])), atol=1e-15)
    distances_m = [np.linalg.norm(c.center) / 1000.0 for c in calibration.cameras]
    assert all(3.0 < d < 4.5 for d in distances_m)  # the demo's cameras stand 3-4.5 m from the origin


def test_qualisys_qca_agrees_with_pose2sims_conversion_on_K_R_t():
    qca = read_qualisys_qca(SAMPLE / "Calib.qca.txt")
    toml = read_pose2sim_toml(SAMPLE / "Calib_qualisys.toml")
    assert qca.names == toml.names == ["cam_01", "cam_02", "cam_03", "cam_04"]
    for ours, theirs in zip(qca.cameras, toml.cameras):
        assert ours.image_size == theirs.image_size == (1088, 1920)
        np.testing.assert_allclose(ours.K, theirs.K, rtol=1e-12)
        np.testing.assert_allclose(ours.R, theirs.R, atol=1e-12)
        np.testing.assert_allclose(ours.t, theirs.t, atol=1e-9)  # mm
        # Only the distortion differs: Pose2Sim divided it by 64 as well; cellkit keeps it as written.
        np.testing.assert_allclose(ours.dist, theirs.dist * 64.0, rtol=1e-9, atol=1e-12)
    assert qca.metrics["qualisys_avg_residual_mm"]["cam_01"] == pytest.approx(0.402)


def test_qualisys_distortion_is_on_the_scale_the_checkerboard_photos_give():
    """Pose2Sim's own checkerboard calibration of the same cameras finds k1 of -0.03..-0.05."""
    qca = read_qualisys_qca(SAMPLE / "Calib.qca.txt")
    checkerboard = read_pose2sim_toml(SAMPLE / "Calib_scene.toml")
    for ours, photo in zip(qca.cameras, checkerboard.cameras):
        assert 0.5 < ours.dist[0] / photo.dist[0] < 2.0  # the /64 version would be off 64-fold
        assert abs(ours.K[0, 0] - photo.K[0, 0]) / photo.K[0, 0] < 0.01


def test_qualisys_camera_sees_the_lab_origin_in_front():
    for cam in read_qualisys_qca(SAMPLE / "Calib.qca.txt").cameras:
        x, y = cam.project(np.zeros((1, 3)))[0]  # the capture volume's centre is in every camera's image
        assert 0 < x < cam.image_size[0] and 0 < y < cam.image_size[1]


def test_imported_calibration_survives_the_cellkit_file(tmp_path):
    qca = read_qualisys_qca(SAMPLE / "Calib.qca.txt")
    back = read_calibration(write_calibration(qca, tmp_path / "calibration.json"))
    assert_same_geometry(qca, back)
    assert back.board is None and back.metrics["method"] == "qualisys import"


def test_reference_is_the_camera_with_identity_pose(tmp_path):
    calibration = rig_calibration(k3=0.0)
    reordered = Calibration(None, "left", (calibration.cameras[1], calibration.cameras[0], calibration.cameras[2]))
    [path] = export_calibration(reordered, "pose2sim", tmp_path / "Calib.toml")
    assert read_pose2sim_toml(path).reference == "left"


def test_pose2sim_toml_round_trip_every_camera(tmp_path):
    calibration = rig_calibration()
    [path] = export_calibration(calibration, "pose2sim", tmp_path / "Calib.toml")
    assert_same_geometry(calibration, read_pose2sim_toml(path, board=calibration.board))


@pytest.mark.parametrize(
    "text, message",
    [
        ("[cam]\nname = 'c'\nmatrix = [[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]]\n", r"missing key 'size' in table \[cam\]"),
        ("[metadata]\nadjusted = false\n", r"no camera tables"),
        ("[cam\nname = ", r"not a readable TOML file"),
    ],
)
def test_bad_pose2sim_toml_is_an_input_error(tmp_path, text, message):
    path = tmp_path / "Calib.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as info:
        read_pose2sim_toml(path)
    assert str(path) in str(info.value)


def test_pose2sim_toml_with_nan_is_refused_and_fisheye_is_read_as_fisheye(tmp_path):
    original = (SAMPLE / "Calib_scene.toml").read_text()
    nan_path, fisheye_path = tmp_path / "nan.toml", tmp_path / "fisheye.toml"
    nan_path.write_text(original.replace("translation = [ 0.2609476905995074", "translation = [ nan", 1))
    fisheye_path.write_text(original.replace("fisheye = false", "fisheye = true", 1))
    with pytest.raises(InputError, match=r"nan\.toml: \[int_cam01_img\]\.translation contains NaN or inf"):
        read_pose2sim_toml(nan_path)
    fisheye = read_pose2sim_toml(fisheye_path).cameras
    assert fisheye[0].model == "fisheye" and fisheye[0].dist.size == 4 and fisheye[1].model == "radtan"
    assert tomllib.loads(nan_path.read_text())  # the file itself is valid TOML: the check is ours


def test_bad_qca_is_an_input_error(tmp_path):
    original = (SAMPLE / "Calib.qca.txt").read_text()
    missing = tmp_path / "missing.qca.txt"
    missing.write_text(original.replace('focalLengthU="107599.671875" ', "", 1))
    with pytest.raises(InputError, match=r"missing\.qca\.txt: camera 'cam_01' <intrinsic> attribute 'focalLengthU'"):
        read_qualisys_qca(missing)
    truncated = tmp_path / "truncated.qca.txt"
    truncated.write_text(original[: len(original) // 2])
    with pytest.raises(InputError, match=r"truncated\.qca\.txt: not a readable Qualisys XML"):
        read_qualisys_qca(truncated)


def test_bad_opencv_yaml_is_an_input_error(tmp_path):
    [path] = export_calibration(rig_calibration(), "opencv", tmp_path / "rig.yaml")
    text = path.read_text()
    start = text.index("right_R:")
    path.write_text(text[:start] + text[text.index("right_T:"):])
    with pytest.raises(InputError, match=r"rig\.yaml: missing 'right_R'"):
        read_opencv_yaml(path)
    with pytest.raises(InputError, match="does not exist"):
        read_opencv_yaml(tmp_path / "nope.yaml")
