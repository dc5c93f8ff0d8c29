"""`cellkit demo`, the README's first command, on the real OpenCV stereo pairs (fast) without serving."""

from cellkit.cli import main


def test_demo_calibrates_a_sample_and_prints_the_report(tmp_path, capsys):
    root = tmp_path / "stereo"
    assert main(["demo", "--sample", "opencv", "--root", str(root), "--no-serve", "--jobs", "1"]) == 0
    out = capsys.readouterr().out
    assert "cellkit calibration: 2 cameras, board 9 x 6 inner corners" in out
    assert "left-right" in out and (root / "calibration.json").exists()
