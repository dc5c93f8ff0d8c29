"""Links in a session folder: the session reader and the detection pass read nothing outside it."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

import cellkit.io.calib.detection as detection
from cellkit.core.calib.board import Board
from cellkit.core.errors import InputError
from cellkit.io.calib.detection import detect_session
from cellkit.io.calib.session import Frame, read_session

BOARD = Board(7, 4, 30.0)


def _write(path: Path, value=128, size=(32, 24)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((size[1], size[0]), value, np.uint8))
    return path


@pytest.fixture
def layout(tmp_path):
    """``session/`` with cameras a and b (two captures each) and ``elsewhere/``, a folder outside it
    holding a file that is no PNG (reading it would say so) and a camera folder of real images."""
    root = tmp_path / "session"
    for cam in ("a", "b"):
        for t in (1000, 1500):
            _write(root / cam / f"{t}.png")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "secret.png").write_text("not an image: a system file\n")
    _write(elsewhere / "camx" / "1000.png")
    return root, elsewhere


def _listed(monkeypatch) -> list[Path]:
    """Record every folder listed through Path.iterdir."""
    seen: list[Path] = []
    original = Path.iterdir

    def iterdir(self):
        seen.append(Path(self))
        return original(self)

    monkeypatch.setattr(Path, "iterdir", iterdir)
    return seen


def _paths(session) -> set[Path]:
    return {f.path for frames in (*session.frames.values(), *session.closeups.values()) for f in frames}


def test_a_file_linked_outside_is_skipped_with_a_warning_naming_link_and_target(layout):
    root, elsewhere = layout
    link = root / "a" / "2000.png"
    link.symlink_to(elsewhere / "secret.png")
    s = read_session(root)
    assert link not in _paths(s) and [f.time_ms for f in s.frames["a"]] == [1000.0, 1500.0]
    (warning,) = [w for w in s.warnings if "2000.png" in w]
    assert warning.startswith(f"{link}: not read") and str(elsewhere / "secret.png") in warning


def test_a_link_to_a_system_file_is_never_opened(layout):
    system = Path("/etc/hostname")
    if not system.exists():
        pytest.skip("no /etc/hostname here")
    root, _ = layout
    link = root / "b" / "2000.png"
    link.symlink_to(system)
    s = read_session(root)
    assert link not in _paths(s)
    assert any(w.startswith(f"{link}: not read") and str(system.resolve()) in w for w in s.warnings)


def test_links_inside_the_session_still_work(layout):
    root, _ = layout
    (root / "a" / "2000.png").symlink_to("1000.png")
    (root / "c").symlink_to(root / "b", target_is_directory=True)
    s = read_session(root)
    assert s.cameras == ("a", "b", "c") and root / "a" / "2000.png" in _paths(s)
    assert [f.path.name for f in s.frames["c"]] == ["1000.png", "1500.png"]
    assert not [w for w in s.warnings if "not read" in w]


def test_a_camera_folder_linked_outside_is_skipped_and_never_listed(layout, monkeypatch):
    root, elsewhere = layout
    (root / "camx").symlink_to(elsewhere / "camx", target_is_directory=True)
    listed = _listed(monkeypatch)
    s = read_session(root)
    assert s.cameras == ("a", "b")
    assert any(w.startswith(f"{root / 'camx'}: not read") and str(elsewhere / "camx") in w for w in s.warnings)
    assert not [p for p in listed if p.name == "camx"]


def test_a_listed_camera_whose_folder_links_outside_is_an_error_naming_the_link(layout):
    root, elsewhere = layout
    (root / "camx").symlink_to(elsewhere / "camx", target_is_directory=True)
    (root / "cellkit.toml").write_text('[rig]\ncameras = ["a", "camx"]\n')
    with pytest.raises(InputError, match=r"camera 'camx' is listed but .*camx: not read \(a link to .*elsewhere"):
        read_session(root)


def test_a_broken_link_is_reported(layout):
    root, elsewhere = layout
    link = root / "a" / "3000.png"
    link.symlink_to(elsewhere / "gone.png")
    (root / "camz").symlink_to(elsewhere / "no-such-folder")
    s = read_session(root)
    assert link not in _paths(s)
    assert f"{link}: not read (a broken link to {elsewhere / 'gone.png'})" in s.warnings
    assert any(w.startswith(f"{root / 'camz'}: not read (a broken link") for w in s.warnings)


def test_config_timestamps_videos_and_closeups_linked_outside_are_not_read(layout):
    root, elsewhere = layout
    (elsewhere / "cellkit.toml").write_text("[board]\ncols = 7\nrows = 4\nsquare_mm = 25\n")
    (elsewhere / "timestamps.csv").write_text("file,time_ms\n1000.png,5\n")
    (elsewhere / "cam9.mp4").write_bytes(b"not a video")  # opening it would be an error
    (root / "cellkit.toml").symlink_to(elsewhere / "cellkit.toml")
    (root / "a" / "timestamps.csv").symlink_to(elsewhere / "timestamps.csv")
    (root / "cam9.mp4").symlink_to(elsewhere / "cam9.mp4")
    _write(root / "intrinsics" / "a" / "0.png")
    (root / "intrinsics" / "a" / "1.png").symlink_to(elsewhere / "secret.png")
    (root / "intrinsics" / "b").symlink_to(elsewhere / "camx", target_is_directory=True)
    s = read_session(root)
    assert s.board is None and s.cameras == ("a", "b")
    assert [f.time_ms for f in s.frames["a"]] == [1000.0, 1500.0]  # the stems, not the linked csv
    assert [f.path.name for f in s.closeups["a"]] == ["0.png"] and "b" not in s.closeups
    for name in ("cellkit.toml", "a/timestamps.csv", "cam9.mp4", "intrinsics/a/1.png", "intrinsics/b"):
        assert any(w.startswith(f"{root / name}: not read") for w in s.warnings), name


def test_a_camera_folder_of_links_outside_says_why_it_holds_no_images(layout):
    root, elsewhere = layout
    (root / "c").mkdir()
    (root / "c" / "1000.png").symlink_to(elsewhere / "secret.png")
    with pytest.raises(InputError, match=r"camera folder 'c' holds no images; .*1000\.png: not read"):
        read_session(root)


def test_detection_never_opens_a_capture_outside_the_session(layout, monkeypatch):
    root, elsewhere = layout
    session = read_session(root)
    link = root / "a" / "2000.png"
    link.symlink_to(elsewhere / "secret.png")
    # a Session made by hand (or a file swapped for a link after reading) must not reach outside either
    frames = dict(session.frames, a=session.frames["a"] + (Frame("a", 2000.0, link),))
    opened = []
    load_gray_many = detection.load_gray_many

    def recording(frames):
        opened.extend(Path(frame.path) for frame in frames)
        return load_gray_many(frames)

    monkeypatch.setattr(detection, "load_gray_many", recording)
    det = detect_session(replace(session, frames=frames), BOARD, cache=False)
    assert link not in opened and root / "a" / "1000.png" in opened
    assert det.detections["a"][2] is None
    assert det.errors[("a", 2)].startswith(f"{link}: not read") and str(elsewhere) in det.errors[("a", 2)]
    assert "not a PNG" not in det.errors[("a", 2)]
