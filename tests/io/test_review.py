"""ReviewSession: open a session with detection, images by (camera, set), the session-folder boundary."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import numpy as np
import pytest

from cellkit.core.errors import InputError
from cellkit.io.calib.review import ReviewSession

_spec = importlib.util.spec_from_file_location("rig_session", Path(__file__).parents[1] / "ui" / "rig_session.py")
rig_session = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rig_session)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return rig_session.write_rig_session(tmp_path_factory.mktemp("rs") / "cell", n_sets=6)


def test_open_detects_every_view_and_serves_images_by_set(root):
    rv = ReviewSession.open(root)
    assert rv.observations.cameras == ("cam1", "cam2", "cam3")
    assert rv.observations.seen.all() and rv.observations.n_sets == 6
    assert set(rv.quality) == {(c, s) for c in rv.observations.cameras for s in range(6)} and rv.flags == {}
    frame = rv.frame("cam2", 3)
    assert frame.camera == "cam2" and frame.path.parent == root / "cam2"
    image = rv.image("cam2", 3)
    assert image.shape == (480, 640, 3) and image.dtype == np.uint8
    assert rv.image("cam2", 3) is image  # shared cache
    assert rv.store.path == root / ".cellkit" / "cellkit.db"


def test_a_truncated_image_is_flagged_and_a_missing_capture_is_a_lookup_error(tmp_path, root):
    copy = shutil.copytree(root, tmp_path / "cell", ignore=shutil.ignore_patterns(".cellkit"))
    victim = sorted((copy / "cam1").glob("*.png"), key=lambda p: int(p.stem))[1]
    victim.write_bytes(victim.read_bytes()[:500])
    (sorted((copy / "cam3").glob("*.png"), key=lambda p: int(p.stem))[4]).unlink()
    rv = ReviewSession.open(copy)
    assert list(rv.flags) == [("cam1", 1)] and "truncated" in rv.flags[("cam1", 1)]
    with pytest.raises(InputError, match="truncated"):
        rv.image("cam1", 1)
    missing = [s for s in range(rv.observations.n_sets) if not rv.observations.seen[2, s]]
    assert missing
    assert rv.missing() == {("cam3", missing[0]): f"no cam3 capture within 60 ms of set {missing[0]}"}
    with pytest.raises(LookupError):
        rv.image("cam3", missing[0])


def test_images_outside_the_session_folder_are_not_read(tmp_path, root):
    copy = shutil.copytree(root, tmp_path / "cell", ignore=shutil.ignore_patterns(".cellkit"))
    outside = tmp_path / "elsewhere.png"
    first = sorted((copy / "cam2").glob("*.png"), key=lambda p: int(p.stem))[0]
    shutil.move(first, outside)
    first.symlink_to(outside)
    rv = ReviewSession.open(copy)
    assert f"{first}: not read (a link to {outside}, outside the session folder {copy})" in rv.session.warnings
    assert first not in {f.path for f in rv.session.frames["cam2"]}
    with pytest.raises(LookupError):  # skipped by the reader: set 0 has no cam2 capture
        rv.image("cam2", 0)
    second = rv.frame("cam2", 1).path  # a file swapped for a link after opening is refused as well
    shutil.move(second, tmp_path / "second.png")
    second.symlink_to(tmp_path / "second.png")
    with pytest.raises(InputError, match=rf"{second.name}: not read \(a link to .*outside the session folder"):
        rv.image("cam2", 1)


def test_a_calibration_json_linked_outside_is_not_read(tmp_path, root):
    copy = shutil.copytree(root, tmp_path / "cell", ignore=shutil.ignore_patterns(".cellkit"))
    (tmp_path / "other.json").write_text("{}")
    (copy / "calibration.json").symlink_to(tmp_path / "other.json")
    stored, note = ReviewSession.open(copy).latest_run()
    assert stored is None and note.startswith(f"{copy / 'calibration.json'}: not read (a link to")


def test_a_folder_without_a_board_is_refused(tmp_path):
    (tmp_path / "cam1").mkdir()
    shutil.copy(next((Path(__file__).parents[2] / "sample_data" / "opencv_stereo" / "left").glob("*.jpg")),
                tmp_path / "cam1" / "1000.jpg")
    with pytest.raises(InputError, match="board"):
        ReviewSession.open(tmp_path)


def test_export_file_is_one_file_or_a_zip_and_writes_nothing_in_the_session(tmp_path, root):
    import io
    import zipfile

    from cellkit.io.calibration_file import read_calibration

    copy = shutil.copytree(root, tmp_path / "cell", ignore=shutil.ignore_patterns(".cellkit"))
    rv = ReviewSession.open(copy)
    calibration = rv.calibrate().calibration
    before = sorted(p for p in copy.rglob("*"))
    name, data = rv.export_file(calibration, "cellkit")
    (tmp_path / name).write_bytes(data)
    assert name == "calibration.json" and read_calibration(tmp_path / name).names == ["cam1", "cam2", "cam3"]
    name, data = rv.export_file(calibration, "ros")
    assert name == "calibration_ros.zip"
    assert "ros/cam2.yaml" in zipfile.ZipFile(io.BytesIO(data)).namelist()
    assert sorted(p for p in copy.rglob("*")) == before
