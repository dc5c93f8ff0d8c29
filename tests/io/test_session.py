import cv2
import numpy as np
import pytest

from cellkit.core.errors import InputError
from cellkit.io.images import load_color, load_gray
from cellkit.io.calib.session import read_session


def _write(path, value=128, size=(32, 24)):
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((size[1], size[0]), value, np.uint8))


def test_reads_layout_config_and_closeups(tmp_path):
    for cam in ("a", "b"):
        for t in (1000, 1500):
            _write(tmp_path / cam / f"{t}.png")
        _write(tmp_path / "intrinsics" / cam / "0.png")
    (tmp_path / "cellkit.toml").write_text(
        '[board]\ncols = 7\nrows = 4\nsquare_mm = 25\n[rig]\ncameras = ["b", "a"]\nreference = "a"\n'
        '[factory.a]\nK = [[640, 0, 640], [0, 640, 360], [0, 0, 1]]\ndist = [0.01, 0, 0, 0]\n'
    )
    s = read_session(tmp_path)
    assert s.cameras == ("b", "a") and s.reference == "a"
    assert [f.time_ms for f in s.frames["a"]] == [1000.0, 1500.0]
    assert s.board.cols == 7 and s.board.square_mm == 25.0
    assert len(s.closeups["b"]) == 1
    assert s.factory["a"][1].tolist() == [0.01, 0, 0, 0, 0]


def test_timestamps_csv_and_ignored_files(tmp_path):
    _write(tmp_path / "cam" / "frame_a.png")
    (tmp_path / "cam" / "timestamps.csv").write_text("file,time_ms\nframe_a.png,123.5\n")
    (tmp_path / "cam" / "notes.txt").write_text("x")
    s = read_session(tmp_path)
    assert s.frames["cam"][0].time_ms == 123.5
    assert any("notes.txt" in w for w in s.warnings)


def test_stem_that_is_not_a_time_names_the_file(tmp_path):
    _write(tmp_path / "cam" / "img_01.png")
    with pytest.raises(InputError, match=r"img_01\.png.*integer milliseconds"):
        read_session(tmp_path)


def test_empty_camera_folder_named(tmp_path):
    _write(tmp_path / "a" / "0.png")
    (tmp_path / "b").mkdir()
    (tmp_path / "cellkit.toml").write_text('[rig]\ncameras = ["a", "b"]\n')
    with pytest.raises(InputError, match="camera folder 'b' holds no images"):
        read_session(tmp_path)


def test_missing_session_and_bad_toml(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_session(tmp_path / "nope")
    _write(tmp_path / "a" / "0.png")
    (tmp_path / "cellkit.toml").write_text("[board\n")
    with pytest.raises(InputError, match="cellkit.toml: not valid TOML"):
        read_session(tmp_path)


@pytest.mark.parametrize("content,reason", [
    (b"", "empty"),
    (b"hello, not an image", "wrong file signature"),
])
def test_bad_image_files_named(tmp_path, content, reason):
    path = tmp_path / "0.png"
    path.write_bytes(content)
    with pytest.raises(InputError, match=rf"0\.png.*{reason}"):
        load_gray(path)


def test_truncated_png_and_jpeg(tmp_path):
    img = np.random.default_rng(0).integers(0, 255, (64, 64, 3), np.uint8)
    for suffix in (".png", ".jpg"):
        path = tmp_path / f"x{suffix}"
        cv2.imwrite(str(path), img)
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
        with pytest.raises(InputError, match=rf"x\{suffix}: truncated"):
            load_gray(path)


def test_color_and_gray_agree(tmp_path):
    img = np.zeros((10, 12, 3), np.uint8)
    img[..., 2] = 200  # red in BGR
    cv2.imwrite(str(tmp_path / "c.png"), img)
    assert load_color(tmp_path / "c.png")[0, 0].tolist() == [200, 0, 0]
    assert load_gray(tmp_path / "c.png").shape == (10, 12)


def test_video_session(tmp_path):
    writer = cv2.VideoWriter(str(tmp_path / "cam1.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for i in range(5):
        writer.write(np.full((48, 64, 3), 40 * i, np.uint8))
    writer.release()
    s = read_session(tmp_path)
    frames = s.frames["cam1"]
    assert len(frames) == 5 and frames[2].time_ms == pytest.approx(200.0)
    assert abs(int(load_gray(frames[3]).mean()) - 120) < 6


def test_undecodable_video_named(tmp_path):
    (tmp_path / "cam1.mp4").write_bytes(b"not a video")
    with pytest.raises(InputError, match=r"cam1\.mp4.*cannot be opened"):
        read_session(tmp_path)
