"""cellkit.calibration/1 JSON: round trip, validation on read, atomic writing."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import Calibration, CameraModel, CameraStd, PairResult
from cellkit.core.errors import CalibrationError, InputError
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.io.calibration_file import read_calibration, write_calibration


def rig_calibration(k3: float = 0.012, names=("left", "right", "top")) -> Calibration:
    """Three cameras with distinct, non-trivial intrinsics and poses (x_cam = R x_world + t, mm)."""
    rotvecs = [[0.0, 0.0, 0.0], [0.05, -0.61, 0.02], [1.2, 0.3, -0.4]]
    translations = [[0.0, 0.0, 0.0], [412.5, -3.25, 87.0], [-150.0, 920.75, 1333.3]]
    cameras = []
    for i, name in enumerate(names):
        K = np.array([[640.5 + 3.3 * i, 0.0, 641.25 - i], [0.0, 641.75 + 2.1 * i, 359.5 + 0.5 * i], [0.0, 0.0, 1.0]])
        dist = np.array([-0.0531 + 0.001 * i, 0.1510, -1.2e-4, 6.5e-4 * (i + 1), k3 * (i + 1)])
        cameras.append(CameraModel(name, (1280, 720), K, dist, rotvec_to_matrix(np.array(rotvecs[i])),
                                   np.array(translations[i]), rms_px=0.21 + 0.01 * i, n_views=40 + i))
    pairs = (
        PairResult(names[0], names[1], 37, 0.25, 0.081, True),
        PairResult(names[1], names[2], 12, float("nan"), 0.133, False),
    )
    metrics = {
        "rms_px": 0.23,
        "per_camera_rms_px": {c.name: c.rms_px for c in cameras},
        "method": "ba",
        "tree": [[names[0], names[1]], [names[1], names[2]]],
        "n_sets": np.int64(40),
        "residual_hist": np.array([1.0, 2.5, 0.0]),
    }
    return Calibration(Board(7, 4, 25.0), names[0], tuple(cameras), pairs, metrics)


def assert_same_geometry(a: Calibration, b: Calibration, atol_t_mm: float = 1e-9) -> None:
    assert a.names == b.names
    for ca, cb in zip(a.cameras, b.cameras):
        assert ca.image_size == cb.image_size
        np.testing.assert_allclose(cb.K, ca.K, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(cb.dist, ca.dist, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(cb.R, ca.R, atol=1e-12)
        np.testing.assert_allclose(cb.t, ca.t, atol=atol_t_mm)


def write_document(path, document) -> None:
    path.write_text(json.dumps(document))  # Python's json writes NaN/Infinity as bare words


def test_round_trip_keeps_every_field(tmp_path):
    original = rig_calibration()
    path = write_calibration(original, tmp_path / "out" / "calibration.json")
    back = read_calibration(path)
    assert_same_geometry(original, back)
    assert back.board == original.board and back.reference == "left"
    assert [c.n_views for c in back.cameras] == [40, 41, 42]
    assert [c.rms_px for c in back.cameras] == pytest.approx([0.21, 0.22, 0.23])
    assert back.pairs[0] == original.pairs[0]
    assert math.isnan(back.pairs[1].rms_px) and back.pairs[1].enabled is False
    assert back.metrics["n_sets"] == 40 and back.metrics["residual_hist"] == [1.0, 2.5, 0.0]
    assert back.metrics["per_camera_rms_px"] == pytest.approx(original.metrics["per_camera_rms_px"])


def test_file_is_strict_json_with_the_documented_layout(tmp_path):
    calibration = rig_calibration()
    nan_metrics = {**calibration.metrics, "rms_px": float("nan"), "extra": [float("inf"), 1.0]}
    path = write_calibration(Calibration(calibration.board, calibration.reference, calibration.cameras,
                                         calibration.pairs, nan_metrics), tmp_path / "c.json")
    document = json.loads(path.read_text(), parse_constant=lambda word: pytest.fail(f"non-JSON constant {word}"))
    assert document["format"] == "cellkit.calibration/1" and document["units"] == "mm"
    assert document["board"] == {"inner_cols": 7, "inner_rows": 4, "square_mm": 25.0}
    cam = document["cameras"][1]
    assert set(cam) == {"name", "image_size", "model", "K", "dist", "R", "t", "rms_px", "n_views"}
    assert cam["image_size"] == [1280, 720] and len(cam["dist"]) == 5 and len(cam["t"]) == 3
    assert set(document["pairs"][0]) == {"a", "b", "n_shared", "rms_px", "mse_px2", "enabled"}
    assert document["pairs"][1]["rms_px"] is None
    assert document["metrics"]["rms_px"] is None and document["metrics"]["extra"] == [None, 1.0]
    assert math.isnan(read_calibration(path).metrics["rms_px"])


def test_board_may_be_null_for_imported_calibrations(tmp_path):
    calibration = rig_calibration()
    path = write_calibration(Calibration(None, "left", calibration.cameras), tmp_path / "c.json")
    assert read_calibration(path).board is None


@pytest.mark.parametrize("field, value", [("K", float("nan")), ("dist", float("inf")), ("R", float("nan")),
                                          ("t", float("-inf"))])
def test_nan_or_inf_in_a_calibration_file_names_file_and_field(tmp_path, field, value):
    path = write_calibration(rig_calibration(), tmp_path / "c.json")
    document = json.loads(path.read_text())
    target = document["cameras"][2][field]
    if isinstance(target[0], list):
        target[1][1] = value
    else:
        target[0] = value
    bad = tmp_path / "bad.json"
    write_document(bad, document)
    with pytest.raises(InputError, match=rf"bad\.json: cameras\[2\] \('top'\)\.{field} contains NaN or inf"):
        read_calibration(bad)


def test_non_rotation_r_names_file_and_field(tmp_path):
    path = write_calibration(rig_calibration(), tmp_path / "c.json")
    document = json.loads(path.read_text())
    document["cameras"][1]["R"][0][0] *= 1.001  # a 0.1 % scale error: not a rotation any more
    write_document(path, document)
    with pytest.raises(InputError, match=r"c\.json: cameras\[1\] \('right'\)\.R is not a rotation"):
        read_calibration(path)
    document["cameras"][1]["R"] = np.diag([1.0, 1.0, -1.0]).tolist()  # orthogonal, but a reflection
    write_document(path, document)
    with pytest.raises(InputError, match=r"\.R is not a rotation matrix \(determinant -1"):
        read_calibration(path)


def test_truncated_json_names_the_file(tmp_path):
    path = write_calibration(rig_calibration(), tmp_path / "calib.json")
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    with pytest.raises(InputError, match=r"calib\.json: not valid JSON .*truncated"):
        read_calibration(path)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.pop("format"), r"no 'format' key"),
        (lambda d: d.update(format="cellkit.calibration/2"), r"'format' is 'cellkit.calibration/2'"),
        (lambda d: d.pop("pairs"), r"missing key 'pairs'"),
        (lambda d: d["cameras"][0].pop("K"), r"missing key 'cameras\[0\]\.K'"),
        (lambda d: d.update(reference="nobody"), r"'reference' 'nobody' is not one of the cameras"),
        (lambda d: d["cameras"][1].update(K=[[1.0, 0.0], [0.0, 1.0]]), r"cameras\[1\] \('right'\)\.K must have shape 3x3, got 2x2"),
        (lambda d: d["cameras"][1].update(dist=[0.1, 0.2, 0.0]), r"\.dist must have shape 5, got 3"),
        (lambda d: d["cameras"][1].update(t=[1.0, "x", 2.0]), r"\.t must be a 3 array of numbers"),
        (lambda d: d["cameras"][0].update(image_size=[1280]), r"image_size must be \[width, height\]"),
        (lambda d: d["cameras"][2].update(name="left"), r"repeated: left"),
        (lambda d: d["pairs"][0].update(b="ghost"), r"pairs\[0\]\.b 'ghost' is not one of the cameras"),
        (lambda d: d.update(units="m"), r"only 'mm' is supported"),
        (lambda d: d["board"].update(inner_cols=1), r"invalid 'board'"),
    ],
)
def test_malformed_files_are_refused_with_the_field_named(tmp_path, edit, message):
    path = write_calibration(rig_calibration(), tmp_path / "c.json")
    document = json.loads(path.read_text())
    edit(document)
    write_document(path, document)
    with pytest.raises(InputError, match=message) as info:
        read_calibration(path)
    assert str(path) in str(info.value)


def test_missing_file_and_non_object_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_calibration(tmp_path / "nope.json")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(InputError, match=r"list\.json: expected a JSON object"):
        read_calibration(tmp_path / "list.json")


def test_writing_refuses_nan_geometry_and_leaves_no_file(tmp_path):
    calibration = rig_calibration()
    cam = calibration.cameras[1]
    bad_cam = CameraModel(cam.name, cam.image_size, cam.K, cam.dist, cam.R, np.array([1.0, np.nan, 0.0]))
    bad = Calibration(calibration.board, "left", (calibration.cameras[0], bad_cam))
    with pytest.raises(CalibrationError, match=r"cameras\[1\] \('right'\)\.t contains NaN"):
        write_calibration(bad, tmp_path / "c.json")
    assert list(tmp_path.iterdir()) == []


def test_failed_serialisation_leaves_the_old_file_intact(tmp_path):
    path = write_calibration(rig_calibration(), tmp_path / "calibration.json")
    before = path.read_bytes()
    calibration = rig_calibration()
    broken = Calibration(calibration.board, calibration.reference, calibration.cameras, calibration.pairs,
                         {**calibration.metrics, "opaque": object()})  # fails after cameras were streamed out
    with pytest.raises(CalibrationError, match=r"calibration\.metrics\.opaque is a object"):
        write_calibration(broken, path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.json"]  # no temporary file left


def test_crash_before_the_rename_leaves_the_old_file_intact(tmp_path, monkeypatch):
    path = write_calibration(rig_calibration(), tmp_path / "calibration.json")
    before = path.read_bytes()

    def power_cut(src, dst):
        raise OSError("simulated crash before the rename")

    monkeypatch.setattr("cellkit.io.calibration_file.os.replace", power_cut)
    with pytest.raises(OSError, match="simulated crash"):
        write_calibration(rig_calibration(k3=0.0), path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.json"]


def with_std(calibration: Calibration) -> Calibration:
    """The calibration with 1-sigma values on every camera (k3 held fixed: NaN) and one warning."""
    cameras = tuple(
        replace(cam, std=CameraStd(0.5 + i, 0.6, 0.7, 0.8, dist=(1e-3, 2e-3, 1e-4, 2e-4, float("nan")),
                                   rotation_deg=(0.0, 0.0, 0.0) if i == 0 else (0.05, 0.06, 0.01),
                                   translation_mm=(0.0, 0.0, 0.0) if i == 0 else (1.5, 2.5, 3.5),
                                   center_mm=(0.0, 0.0, 0.0) if i == 0 else (2.0, 1.0, 4.0)))
        for i, cam in enumerate(calibration.cameras))
    warning = {"camera": "top", "kind": "focal_std", "message": "camera top: focal length is poorly determined"}
    return replace(calibration, cameras=cameras, metrics={**calibration.metrics, "warnings": [warning]})


def test_round_trip_keeps_std_and_warnings(tmp_path):
    original = with_std(rig_calibration())
    back = read_calibration(write_calibration(original, tmp_path / "c.json"))
    for a, b in zip(original.cameras, back.cameras):
        assert (b.std.fx, b.std.fy, b.std.cx, b.std.cy) == (a.std.fx, a.std.fy, a.std.cx, a.std.cy)
        np.testing.assert_array_equal(b.std.dist, a.std.dist)  # NaN (held fixed) comes back as NaN
        assert b.std.rotation_deg == a.std.rotation_deg and b.std.center_mm == a.std.center_mm
        assert b.std.translation_mm == a.std.translation_mm
    assert back.warnings == ("camera top: focal length is poorly determined",)
    document = json.loads((tmp_path / "c.json").read_text())
    assert document["cameras"][1]["std"]["dist"][4] is None


def test_file_without_std_or_warnings_still_loads(tmp_path):
    path = write_calibration(rig_calibration(), tmp_path / "old.json")
    assert "std" not in json.loads(path.read_text())["cameras"][0]  # files written before std existed
    back = read_calibration(path)
    assert all(cam.std is None for cam in back.cameras) and back.warnings == ()


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d["cameras"][1]["std"].update(fx=-1.0), r"\('right'\)\.std\.fx .* cannot be negative"),
        (lambda d: d["cameras"][1]["std"].update(center_mm=[1.0, 2.0]), r"std\.center_mm must be a list of 3"),
        (lambda d: d["cameras"][1]["std"].pop("cy"), r"missing key 'cameras\[1\] \('right'\)\.std\.cy'"),
        (lambda d: d["cameras"][1]["std"].update(fy="big"), r"std\.fy must be a number or null"),
        (lambda d: d["cameras"][1].update(std=[1.0]), r"\.std must be an object"),
        (lambda d: d["metrics"].update(warnings="oops"), r"metrics\.warnings must be a list"),
        (lambda d: d["metrics"]["warnings"][0].pop("message"), r"metrics\.warnings\[0\] must be an object"),
        (lambda d: d["metrics"]["warnings"][0].update(camera="ghost"), r"warnings\[0\]\.camera 'ghost' is not one"),
    ],
)
def test_malformed_std_or_warnings_are_refused(tmp_path, edit, message):
    path = write_calibration(with_std(rig_calibration()), tmp_path / "c.json")
    document = json.loads(path.read_text())
    edit(document)
    write_document(path, document)
    with pytest.raises(InputError, match=message):
        read_calibration(path)
