"""One test per bad-input case of issue 2: a clear error (names the file or camera and what is wrong,
exit code 2, no traceback) and nothing already computed is lost (detection cache, calibration.json)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from cellkit.io.calibration_file import read_calibration


def _blank_keeping_stat(paths) -> None:
    """Overwrite files with zeros of the same size, keeping their mtime: the detection cache (keyed by
    path, size and mtime) still answers for them, while any real read would fail. A run that succeeds
    afterwards therefore did not detect these images again."""
    for path in paths:
        st = os.stat(path)
        Path(path).write_bytes(bytes(st.st_size))
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))


def _clear_error(rc: int, err: str, *needles: str) -> None:
    """Exit code 2, no traceback, an ``error:`` line mentioning every needle."""
    assert rc == 2, err
    assert "Traceback" not in err, err
    assert "error:" in err, err
    for needle in needles:
        assert needle in err, f"{needle!r} not in {err!r}"


def _all_images(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*.png") if ".cellkit" not in p.parts)


@pytest.fixture
def previous(cell, reference_calibration) -> bytes:
    """An earlier run's calibration.json in the session; a failing run must leave it byte for byte."""
    data = reference_calibration.read_bytes()
    (cell / "calibration.json").write_bytes(data)
    return data


def _assert_untouched(cell: Path, previous: bytes) -> None:
    assert (cell / "calibration.json").read_bytes() == previous
    assert not [p.name for p in cell.iterdir() if ".tmp" in p.name]  # no half-written sibling left


def _visible_captures(cell: Path, camera: str) -> list[Path]:
    truth = json.loads((cell / "truth.json").read_text())
    return [cell / s["views"][camera]["file"] for s in truth["sets"] if s["views"][camera]["visible"]]


def test_truncated_image_is_flagged_and_calibration_goes_on(cli, cell):
    broken = _visible_captures(cell, "cam2")[1]
    data = broken.read_bytes()
    broken.write_bytes(data[: len(data) // 2])
    rc, out, err = cli("detect", cell)
    assert rc == 0, err
    assert f"unreadable: {broken}: truncated PNG" in out
    rc, out, err = cli("calibrate", cell)
    assert rc == 0, err
    assert f"warning: {broken}: truncated PNG" in err and "left out" in err
    assert list(read_calibration(cell / "calibration.json").names) == ["cam1", "cam2", "cam3"]


def test_non_image_files_are_warned_about_and_ignored(cli, cell, tmp_path):
    (cell / "cam1" / "notes.txt").write_text("board held by Anna")
    (cell / "cam1" / "Thumbs.db").write_bytes(b"\0" * 64)
    rc, out, err = cli("calibrate", cell, "--out", tmp_path / "c.json")
    assert rc == 0, err
    for name in ("notes.txt", "Thumbs.db"):
        assert f"warning: {cell / 'cam1' / name}: ignored (not an image file" in err
    assert read_calibration(tmp_path / "c.json").cameras[0].n_views > 10


def test_empty_camera_folder(cli, cell, previous):
    for path in (cell / "cam3").iterdir():
        path.unlink()
    rc, _, err = cli("calibrate", cell)
    _clear_error(rc, err, f"{cell / 'cam3'}: camera folder 'cam3' holds no images")
    _assert_untouched(cell, previous)
    # without [rig] cameras in cellkit.toml the folder is not a camera; the user is told so
    toml = (cell / "cellkit.toml").read_text()
    rig = toml.index("[rig]")
    (cell / "cellkit.toml").write_text(toml[:rig] + toml[toml.index("[factory", rig):])
    rc, out, err = cli("detect", cell)
    assert rc == 0, err
    assert f"warning: {cell / 'cam3'}: ignored (the folder holds no images" in err
    assert "2 cameras" in out


def test_mixed_image_sizes_in_one_camera(cli, cell, previous):
    odd = _visible_captures(cell, "cam2")[2]
    cv2.imwrite(str(odd), cv2.resize(cv2.imread(str(odd), cv2.IMREAD_GRAYSCALE), (640, 360)))
    rc, _, err = cli("calibrate", cell)
    _clear_error(rc, err, "camera cam2", "different sizes", "1280 x 720", f"640 x 360: {odd.name}")
    _assert_untouched(cell, previous)
    # the detections of every other image were kept: with the odd image gone, the rerun reads none
    odd.unlink()
    _blank_keeping_stat(_all_images(cell))
    rc, out, err = cli("calibrate", cell)
    assert rc == 0, err
    assert "unreadable" not in err and "warning" not in err
    assert f"wrote {cell / 'calibration.json'}" in out


def test_board_never_found_names_the_camera(cli, cell, previous):
    cam3 = sorted((cell / "cam3").glob("*.png")) + sorted((cell / "intrinsics" / "cam3").glob("*.png"))
    wall = np.tile(np.linspace(80, 140, 1280, dtype=np.float32), (720, 1)).astype(np.uint8)
    for path in cam3:  # the camera looked at a wall
        cv2.imwrite(str(path), wall)
    rc, _, err = cli("calibrate", cell)
    _clear_error(rc, err, f"camera cam3: the 7 x 4 board was never found in its {len(cam3)} images",
                 str(cell / "cam3"))
    assert "cam1" not in err and "cam2" not in err
    _assert_untouched(cell, previous)


def _keep_two_visible_captures(cell) -> None:
    """Two captures per camera that show the board, nothing else: keeps the wrong-board tests quick (every
    image is detected anew for another board size)."""
    keep = {p for cam in ("cam1", "cam2", "cam3") for p in _visible_captures(cell, cam)[:2]}
    for path in _all_images(cell):
        if path not in keep:
            path.unlink()
    shutil.rmtree(cell / "intrinsics")


def test_wrong_board_size_says_which_size_is_visible(cli, cell, previous):
    _keep_two_visible_captures(cell)
    rc, _, err = cli("calibrate", cell, "--board", "9x6")
    _clear_error(rc, err, "the 9 x 6 board was never found",
                 "found a 7 x 4 board (inner corners) where 9 x 6 was given")
    for cam in ("cam1", "cam2", "cam3"):
        assert f"camera {cam}:" in err
    _assert_untouched(cell, previous)


def test_detect_with_a_board_found_nowhere_is_an_error_with_the_hint(cli, cell, tmp_path):
    _keep_two_visible_captures(cell)
    out = tmp_path / "det.json"
    rc, _, err = cli("detect", cell, "--board", "9x6", "--out", out)
    _clear_error(rc, err, "the 9 x 6 board was never found", "found a 7 x 4 board (inner corners) where 9 x 6 was given")
    assert out.exists()  # what was detected is written before the error


def test_one_camera_calibrates_its_intrinsics(cli, cell):
    """Single-camera intrinsics is the most common calibration there is: no pairs, no tree, no rigidity."""
    shutil.rmtree(cell / "cam2")
    shutil.rmtree(cell / "cam3")
    toml = (cell / "cellkit.toml").read_text()
    (cell / "cellkit.toml").write_text(toml.replace('"cam2",', "").replace('"cam3",', ""))
    rc, out, err = cli("calibrate", cell)
    assert rc == 0, err
    cal = json.loads((cell / "calibration.json").read_text())
    assert [c["name"] for c in cal["cameras"]] == ["cam1"] and cal["pairs"] == []
    assert "board rigidity: not measured" in out and "Traceback" not in err


def test_disconnected_pair_graph_names_the_components_and_keeps_the_work(cli, cell, previous):
    rc, _, err = cli("calibrate", cell, "--disable", "cam2-cam3", "--disable", "cam1-cam3")
    _clear_error(rc, err, "disconnected", "{cam1, cam2}", "{cam3}")
    _assert_untouched(cell, previous)
    assert (cell / ".cellkit" / "detections.json").is_file()
    # the rerun takes every detection from the cache: no image is read (they are all zeros now)
    _blank_keeping_stat(_all_images(cell))
    rc, out, err = cli("calibrate", cell)
    assert rc == 0, err
    assert "warning" not in err
    assert list(read_calibration(cell / "calibration.json").names) == ["cam1", "cam2", "cam3"]


@pytest.mark.parametrize("args, needles", [
    (["--disable", "cam2cam3"], ["--disable cam2cam3", "expected a camera pair A-B"]),
    (["--disable", "cam2-cam9"], ["--disable cam2-cam9", "no camera cam9", "cameras: cam1, cam2, cam3"]),
    (["--reference", "cam9"], ["--reference cam9", "no such camera", "cameras: cam1, cam2, cam3"]),
    (["--jobs", "-1"], ["--jobs"]),
])
def test_bad_camera_options_are_refused_before_any_work(cli, cell, previous, args, needles):
    _blank_keeping_stat(_all_images(cell))  # nothing may be read or detected before the options are checked
    os.remove(cell / ".cellkit" / "detections.json")
    rc, _, err = cli("calibrate", cell, *args)
    _clear_error(rc, err, *needles)
    _assert_untouched(cell, previous)


def _damaged(reference: Path, tmp_path: Path, where: str, value: str) -> Path:
    """The reference calibration with one number replaced by NaN/Infinity/null (JSON text as Python's
    json writes NaN, which other tools accept as well)."""
    doc = json.loads(reference.read_text())
    cam, field, index = where.split(".")
    entry = next(c for c in doc["cameras"] if c["name"] == cam)
    flat = np.asarray(entry[field], dtype=object)
    shape = flat.shape
    flat = flat.ravel()
    flat[int(index)] = {"NaN": float("nan"), "Infinity": float("inf"), "null": None}[value]
    entry[field] = flat.reshape(shape).tolist()
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(doc))
    assert value in path.read_text()
    return path


@pytest.mark.parametrize("where, value, field", [
    ("cam2.K.0", "NaN", "cameras[1] ('cam2').K"),
    ("cam3.t.1", "Infinity", "cameras[2] ('cam3').t"),
    ("cam1.dist.0", "null", "cameras[0] ('cam1').dist"),
])
def test_nan_or_inf_in_a_calibration_file(cli, reference_calibration, tmp_path, where, value, field):
    path = _damaged(reference_calibration, tmp_path, where, value)
    rc, out, err = cli("report", path)
    _clear_error(rc, err, str(path), field, "NaN or inf")
    assert out == ""
    for fmt in ("opencv", "pose2sim", "ros", "kalibr"):
        target = tmp_path / f"export_{fmt}"
        rc, _, err = cli("export", path, "--format", fmt, "--out", target)
        _clear_error(rc, err, str(path), field, "NaN or inf")
        assert not target.exists()  # nothing half-exported
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.json"]


def test_timestamps_that_never_match(cli, cell, previous):
    captures = sorted((cell / "cam3").glob("*.png"), key=lambda p: -int(p.stem))
    for path in captures:  # cam3's clock runs 10 s ahead (latest first, so no name is taken twice)
        path.rename(path.with_name(f"{int(path.stem) + 10_000}.png"))
    shifted = [int(p.stem) + 10_000 for p in captures]
    rc, _, err = cli("calibrate", cell)
    _clear_error(rc, err, "camera cam3: its timestamps do not match the other cameras'",
                 f"its times {min(shifted)}..{max(shifted)} ms", "Check the camera clocks")
    assert "camera cam1" not in err and "camera cam2" not in err
    _assert_untouched(cell, previous)


@pytest.mark.parametrize("command", ["calibrate", "detect", "export"])
def test_output_that_cannot_be_written(cli, cell, reference_calibration, command):
    in_the_way = cell / "cam1" / sorted(p.name for p in (cell / "cam1").iterdir())[0]  # a file, not a folder
    if command == "export":  # ros writes a folder of files: an existing file is in the way
        args = ["export", reference_calibration, "--format", "ros", "--out", in_the_way]
    else:  # --out names an existing folder
        args = [command, cell, "--out", cell / "cam2"]
    before = sorted(p.name for p in (cell / "cam2").iterdir())
    rc, _, err = cli(*args)
    _clear_error(rc, err, str(args[-1]), "cannot write here")
    assert sorted(p.name for p in (cell / "cam2").iterdir()) == before
    assert in_the_way.is_file()
