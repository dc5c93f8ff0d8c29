"""`cellkit import caliscope` and `cellkit export --format caliscope` from the command line."""

from pathlib import Path

from cellkit.cli import main

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "caliscope_4cam"


def test_import_then_export_caliscope(tmp_path, capsys):
    out = tmp_path / "session"
    assert main(["import", "caliscope", str(SAMPLE), str(out)]) == 0
    text = capsys.readouterr().out
    assert "cam_1 48 frames" in text and "ChArUco 4 x 5 squares" in text
    assert (out / "cellkit.toml").read_text().count("[factory.cam_") == 4
    assert main(["export", str(out / "caliscope_calibration.json"), "--format", "caliscope",
                 "--out", str(tmp_path / "camera_array.toml")]) == 0
    assert "[cameras.3]" in (tmp_path / "camera_array.toml").read_text()


def test_import_of_a_missing_folder_is_an_error(tmp_path, capsys):
    assert main(["import", "caliscope", str(tmp_path / "nowhere"), str(tmp_path / "out")]) == 2
    assert "nowhere: the caliscope session folder does not exist" in capsys.readouterr().err
