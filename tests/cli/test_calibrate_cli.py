"""`cellkit detect | calibrate | report | export` as a user runs them, on a rendered synthetic session.

Accuracy bars here are loose on purpose: 3 cameras x 36 sets with 3-5 shared sets per pair is a small
session (the acceptance bars live in test_synth_acceptance.py); these tests prove the commands turn
images into a real calibration, files and reports, not how good the solver is.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from cellkit.core.calib.evaluation.accuracy import compare_to_truth
from cellkit.core.geometry import compose, invert
from cellkit.io.calibration_file import read_calibration
from cellkit.io.importers import read_opencv_yaml, read_pose2sim_toml
from cellkit.io.synth.session import read_synth_truth

CAMERAS = ["cam1", "cam2", "cam3"]


def _errors_against_truth(calibration, root: Path):
    return compare_to_truth(calibration, list(read_synth_truth(root).cameras))


def test_calibrate_writes_session_calibration_json_that_report_prints(cli, cell, reference_calibration):
    rc, out, err = cli("calibrate", cell)
    assert rc == 0, err
    assert "Traceback" not in err and "warning" not in err
    written = cell / "calibration.json"
    assert f"wrote {written}" in out
    calibration = read_calibration(written)
    assert list(calibration.names) == CAMERAS and calibration.reference == "cam1"
    assert calibration.board.cols == 7 and calibration.board.rows == 4 and calibration.board.square_mm == 25
    ref = calibration.cameras[0]
    np.testing.assert_allclose(ref.R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(ref.t, 0.0, atol=1e-9)
    errors = _errors_against_truth(calibration, cell)
    assert max(e.rotation_deg for e in errors) < 0.6
    assert max(e.translation_mm for e in errors) < 20.0
    assert max(e.focal_pct for e in errors) < 0.5
    assert 0.05 < calibration.metrics["rms_px"] < 0.4  # rendered noise: about 0.15 px
    # deterministic: the same numbers as the fixture's run of the same command
    np.testing.assert_allclose([c.K for c in calibration.cameras],
                               [c.K for c in read_calibration(reference_calibration).cameras], rtol=1e-9)

    rc, report, err = cli("report", written)
    assert rc == 0, err
    assert report.strip() in out  # calibrate printed the same report before "wrote"
    assert f"overall reprojection RMS {calibration.metrics['rms_px']:.3f} px" in report
    for cam in calibration.cameras:
        assert f"{cam.K[0, 0]:.2f}" in report and cam.name in report
    assert "spanning tree: cam1->cam2, cam1->cam3" in report

    rc, metrics, err = cli("report", written, "--json")
    assert rc == 0, err
    assert json.loads(metrics)["per_camera_rms_px"].keys() == set(CAMERAS)


def _exported_intrinsics(fmt: str, paths: list[Path]) -> dict[str, np.ndarray]:
    """K per camera, read back with the other tool's own conventions (not cellkit's writer)."""
    if fmt == "opencv":
        return {c.name: c.K for c in read_opencv_yaml(paths[0]).cameras}
    if fmt == "pose2sim":
        return {c.name: c.K for c in read_pose2sim_toml(paths[0]).cameras}
    if fmt == "ros":
        infos = [yaml.safe_load(p.read_text()) for p in paths[:len(CAMERAS)]]  # then the static transforms
        return {i["camera_name"]: np.reshape(i["camera_matrix"]["data"], (3, 3)) for i in infos}
    chain = yaml.safe_load(paths[0].read_text())
    K = {}
    for i, cam in enumerate(CAMERAS):
        fx, fy, cx, cy = chain[f"cam{i}"]["intrinsics"]
        assert chain[f"cam{i}"]["rostopic"] == f"/{cam}/image_raw"
        K[cam] = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    return K


@pytest.mark.parametrize("fmt, name", [("opencv", "rig.yaml"), ("pose2sim", "Calib.toml"),
                                       ("ros", "camera_info"), ("kalibr", "camchain.yaml")])
def test_export_converts_the_calibration(cli, reference_calibration, tmp_path, fmt, name):
    out = tmp_path / name
    rc, stdout, err = cli("export", reference_calibration, "--format", fmt, "--out", out)
    assert rc == 0, err
    paths = [Path(line.removeprefix("wrote ")) for line in stdout.splitlines() if line.startswith("wrote ")]
    assert paths and all(p.is_file() for p in paths)
    assert len(paths) == (len(CAMERAS) + 3 if fmt == "ros" else 1)  # ros: camera_info each, 3 transform files
    calibration = read_calibration(reference_calibration)
    exported = _exported_intrinsics(fmt, paths)
    assert sorted(exported) == CAMERAS
    for cam in calibration.cameras:
        np.testing.assert_allclose(exported[cam.name], cam.K, rtol=1e-9)
    if fmt == "opencv":  # extrinsics too: OpenCV's own reader, mm
        fs = cv2.FileStorage(str(paths[0]), cv2.FileStorage_READ)
        try:
            np.testing.assert_allclose(fs.getNode("cam3_T").mat().ravel(), calibration.cameras[2].t, rtol=1e-9)
        finally:
            fs.release()


def test_reference_cam2_puts_cam2_at_the_origin(cli, cell, tmp_path, reference_calibration):
    out = tmp_path / "cam2.json"
    rc, _, err = cli("calibrate", cell, "--reference", "cam2", "--out", out)
    assert rc == 0, err
    calibration = read_calibration(out)
    assert calibration.reference == "cam2"
    cam2 = calibration.cameras[1]
    np.testing.assert_allclose(cam2.R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(cam2.t, 0.0, atol=1e-9)
    assert np.linalg.norm(calibration.cameras[0].t) > 1000  # cam1 is metres away now
    # the same rig as with cam1 as reference: cam1 -> cam3 relative pose agrees
    default = read_calibration(reference_calibration)

    def cam1_to_cam3(cal):
        c1, c3 = cal.cameras[0], cal.cameras[2]
        return compose(c3.R, c3.t, *invert(c1.R, c1.t))

    R_a, t_a = cam1_to_cam3(calibration)
    R_b, t_b = cam1_to_cam3(default)
    angle = np.degrees(np.arccos(np.clip((np.trace(R_a @ R_b.T) - 1) / 2, -1, 1)))
    assert angle < 0.2 and np.linalg.norm(t_a - t_b) < 10.0
    assert not (cell / "calibration.json").exists()  # --out was honoured


@pytest.mark.skipif(importlib.util.find_spec("cellkit.core.calib.pso") is None,
                    reason="cellkit/core/pso.py (the PSO baseline) is not in the tree yet")
def test_method_pso(cli, cell, tmp_path):
    out = tmp_path / "pso.json"
    rc, stdout, err = cli("calibrate", cell, "--method", "pso", "--out", out)
    assert rc == 0, err
    assert "method pso" in stdout
    calibration = read_calibration(out)
    assert calibration.metrics["method"] == "pso"
    errors = _errors_against_truth(calibration, cell)
    assert max(e.rotation_deg for e in errors) < 1.0
    assert max(e.translation_mm for e in errors) < 40.0


def test_detect_out_writes_the_detections(cli, cell, tmp_path):
    out = tmp_path / "det" / "detections.json"
    rc, stdout, err = cli("detect", cell, "--out", out)
    assert rc == 0, err
    assert stdout.startswith("board 7 x 4 (25 mm squares), 3 cameras, 36 synchronised sets")
    assert f"wrote {out}" in stdout
    doc = json.loads(out.read_text())
    assert doc["format"] == "cellkit.detections/1" and doc["cameras"] == CAMERAS
    assert doc["image_sizes"] == {c: [1280, 720] for c in CAMERAS}
    truth = read_synth_truth(cell).data
    views_of = {v["file"]: v for s in truth["sets"] for v in s["views"].values()}
    true_corners = {f: v["corners"] for f, v in views_of.items() if v["visible"]}
    # the renderer's "visible" also leaves out views more oblique than 55 deg: a board found there is scored too,
    # and so must have every corner in the image
    in_image = {f: v["corners"] for f, v in views_of.items() if v["facing"] and v.get("corners") is not None
                and ((np.asarray(v["corners"], float) >= 0) & (np.asarray(v["corners"], float) < [1280, 720])).all()}
    n_found, n_visible_found, errors = 0, 0, []
    for cam in CAMERAS:
        views = doc["views"][cam]
        assert len(views) == len(list((cell / cam).glob("*.png")))
        found = [v for v in views if v["found"]]
        assert f"{cam}: board in {len(found)} / {len(views)} captures" in stdout
        for view in found:
            key = Path(view["file"]).relative_to(cell).as_posix()
            assert key in in_image, f"{key}: found a board the renderer did not show whole"
            error = np.linalg.norm(np.asarray(view["corners"]) - in_image[key], axis=1)
            assert np.sqrt(np.mean(error**2)) < 0.5 and error.max() < 2.5, key  # small, blurred boards
            errors.append(error)
            n_visible_found += key in true_corners
        n_found += len(found)
        assert len(doc["closeups"][cam]) == 8 and all(v["found"] for v in doc["closeups"][cam])
    assert n_visible_found >= 0.8 * len(true_corners)  # recall on 4-6 px squares is the detector tests' subject
    assert np.sqrt(np.mean(np.concatenate(errors) ** 2)) < 0.3  # about 0.19 px on this session


def test_jobs_1_detects_what_the_pool_detected(cli, cell, tmp_path):
    # touching a few captures (new mtime) makes them miss the cache: they are detected again in one worker
    rc, _, err = cli("detect", cell, "--out", tmp_path / "pool.json")
    assert rc == 0, err
    touched = sorted((cell / "cam2").glob("*.png"))[:6] + sorted((cell / "intrinsics" / "cam2").glob("*.png"))[:2]
    for path in touched:
        st = os.stat(path)
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    rc, _, err = cli("detect", cell, "--jobs", "1", "--out", tmp_path / "one.json")
    assert rc == 0, err
    pool, one = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("pool", "one"))
    assert one == pool


def test_installed_entry_point_runs_calibrate(cell, tmp_path):
    out = tmp_path / "calibration.json"
    result = subprocess.run(
        [sys.executable, "-m", "cellkit", "calibrate", str(cell), "--board", "7x4", "--square", "25",
         "--jobs", "2", "--out", str(out)],
        capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    assert f"wrote {out}" in result.stdout
    assert list(read_calibration(out).names) == CAMERAS


@pytest.mark.parametrize("spec, needle", [("cam2=abc", "--clock-offset cam2=abc: expected CAMERA=MILLISECONDS"),
                                          ("cam9=5", "--clock-offset: clock offset for unknown camera 'cam9'")])
def test_a_bad_clock_offset_is_a_clear_error(cli, cell, spec, needle):
    rc, _, err = cli("detect", cell, "--clock-offset", spec)
    assert rc == 2 and needle in err and "Traceback" not in err, err
