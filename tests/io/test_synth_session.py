"""A written synthetic session reads back: layout, cellkit.toml, truth.json and the images."""

import json
import tomllib

import cv2
import numpy as np
import pytest

from cellkit.core.errors import InputError
from cellkit.core.synth.cell import synthesize_cell, view_truth
from cellkit.io.calib.session import read_session
from cellkit.io.synth.session import TRUTH_FORMAT, compare_with_truth, read_synth_truth, write_synth_session

SIZE = dict(seed=4, n_sets=5, n_closeups=2, n_cameras=3)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    calls = []
    root = write_synth_session(tmp_path_factory.mktemp("synth") / "cell", progress=lambda d, n: calls.append((d, n)), jobs=2, **SIZE)
    return root, calls


def test_layout_and_progress(session):
    root, calls = session
    truth = json.loads((root / "truth.json").read_text())
    assert truth["format"] == TRUTH_FORMAT
    n_images = sum(v["captured"] for s in truth["sets"] for v in s["views"].values()) + 3 * 2
    assert calls[-1] == (n_images, n_images) and len(calls) == n_images
    assert sorted(p.name for p in (root / "intrinsics" / "cam2").iterdir()) == ["000.png", "001.png"]
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*.png"))
    assert len(files) == n_images
    image = cv2.imread(str(root / files[0]), cv2.IMREAD_UNCHANGED)
    assert image.dtype == np.uint8 and image.shape == (720, 1280)


def test_file_names_are_jittered_capture_times(session):
    root, _ = session
    truth = json.loads((root / "truth.json").read_text())
    for s in truth["sets"]:
        for cam, view in s["views"].items():
            if not view["captured"]:
                assert view["file"] is None and not (root / cam / f"{s['time_ms']}.png").exists()
                continue
            assert view["file"] == f"{cam}/{view['time_ms']}.png" and (root / view["file"]).is_file()
            assert abs(view["time_ms"] - s["time_ms"]) <= 20


def test_truth_matches_the_cell(session):
    root, _ = session
    cell = synthesize_cell(**SIZE)
    truth = read_synth_truth(root)
    assert truth.board == cell.board and truth.reference == "cam1"
    assert truth.noise_sigma == cell.noise_sigma and truth.blur_sigma_px == cell.blur_sigma_px
    for a, b in zip(truth.cameras, cell.cameras):
        assert a.name == b.name and a.image_size == b.image_size
        np.testing.assert_array_equal(a.K, b.K)
        np.testing.assert_array_equal(a.R, b.R)
        np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(truth.board_t, [s.t for s in cell.sets])
    np.testing.assert_array_equal(truth.set_times_ms, [s.time_ms for s in cell.sets])
    reference = truth.data["cameras_in_reference"]
    np.testing.assert_allclose(reference[0]["R"], np.eye(3), atol=1e-12)
    for c, (cam, closeups) in enumerate(zip(cell.cameras, truth.data["closeups"].values())):
        for entry, view in zip(closeups, cell.closeups[c]):
            np.testing.assert_allclose(entry["corners"], view_truth(cam, cell.board, view.R, view.t).corners, atol=1e-6)
    seen = [v for s in truth.data["sets"] for v in s["views"].values() if v["visible"]]
    assert seen and all(v["corners"] is not None and len(v["corners"]) == 28 for v in seen)


def test_config_reads_back_with_factory_intrinsics_near_the_truth(session):
    root, _ = session
    config = tomllib.loads((root / "cellkit.toml").read_text())
    assert config["board"] == {"cols": 7, "rows": 4, "square_mm": 25.0}
    assert config["rig"] == {"cameras": ["cam1", "cam2", "cam3"], "reference": "cam1", "sync_tolerance_ms": 60}
    loaded = read_session(root)
    truth = read_synth_truth(root)
    assert loaded.cameras == ("cam1", "cam2", "cam3") and loaded.reference == "cam1"
    for cam in truth.cameras:
        K, dist = loaded.factory[cam.name]
        focal_error = abs(K[0, 0] / cam.K[0, 0] - 1)
        assert 0.004 < focal_error < 0.011
        assert abs(K[0, 2] - cam.K[0, 2]) < 5 and np.abs(dist - cam.dist).max() < 0.03
        assert len(loaded.closeups[cam.name]) == 2


def test_same_seed_writes_the_same_images(session, tmp_path):
    root, _ = session
    again = write_synth_session(tmp_path / "again", jobs=1, **{**SIZE, "n_sets": 1})
    for path in sorted(again.rglob("*.png")):
        assert path.read_bytes() == (root / path.relative_to(again)).read_bytes()


def test_refuses_a_folder_that_is_not_empty(tmp_path):
    (tmp_path / "notes.txt").write_text("keep me")
    with pytest.raises(InputError, match="new or empty"):
        write_synth_session(tmp_path, n_sets=1, n_closeups=0, n_cameras=2)
    assert (tmp_path / "notes.txt").read_text() == "keep me"


def test_no_closeups_means_no_intrinsics_folder(tmp_path):
    root = write_synth_session(tmp_path / "s", n_sets=1, n_closeups=0, n_cameras=2, jobs=1)
    assert not (root / "intrinsics").exists()
    assert read_session(root).closeups == {}


def test_read_truth_rejects_other_files(tmp_path):
    (tmp_path / "truth.json").write_text(json.dumps({"format": "something/1"}))
    with pytest.raises(InputError, match="cellkit.synth_truth/1"):
        read_synth_truth(tmp_path)
    (tmp_path / "truth.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        read_synth_truth(tmp_path / "truth.json")
    with pytest.raises(InputError, match="no such truth file"):
        read_synth_truth(tmp_path / "missing.json")


def test_compare_with_truth_reports_zero_error_for_the_truth(session):
    from cellkit.core.calib.calibration import Calibration
    from cellkit.core.synth.cell import truth_in_reference_frame

    root, _ = session
    truth = read_synth_truth(root)
    exact = Calibration(truth.board, "cam1", truth_in_reference_frame(truth.cameras, 0))
    table = compare_with_truth(exact, root)
    worst = [float(v) for v in table.splitlines()[-1].split()[1:]]
    assert worst == pytest.approx([0.0, 0.0, 0.0, 0.0], abs=1e-3)
    K = truth.cameras[1].K.copy()
    K[0, 0] *= 1.01
    cams = list(exact.cameras)
    cams[1] = type(cams[1])(cams[1].name, cams[1].image_size, K, cams[1].dist, cams[1].R, cams[1].t)
    worst = [float(v) for v in compare_with_truth(Calibration(truth.board, "cam1", tuple(cams)), root).splitlines()[-1].split()[1:]]
    assert worst[2] == pytest.approx(1.0, abs=1e-3)
