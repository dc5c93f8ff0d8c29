"""``cellkit synth`` writes a session and reports bad output folders."""

import json

import numpy as np
import pytest

from cellkit.cli import main
from cellkit.core.calib.detection.detect import detect_corners
from cellkit.io.calib.lens_config import lens_models
from cellkit.io.calib.session import read_session
from cellkit.io.images import load_gray
from cellkit.io.synth.session import read_synth_truth


def test_synth_writes_a_small_session(tmp_path, capsys):
    out = tmp_path / "cell"
    assert main(["synth", str(out), "--seed", "2", "--sets", "2", "--closeups", "1", "--cameras", "2", "--jobs", "1"]) == 0
    truth = json.loads((out / "truth.json").read_text())
    assert truth["seed"] == 2 and len(truth["sets"]) == 2 and [c["name"] for c in truth["cameras"]] == ["cam1", "cam2"]
    assert (out / "intrinsics" / "cam2" / "000.png").is_file()
    assert "wrote a synthetic calibration session" in capsys.readouterr().out


def test_synth_refuses_a_used_folder(tmp_path, capsys):
    (tmp_path / "x.txt").write_text("")
    assert main(["synth", str(tmp_path), "--sets", "1", "--quiet"]) == 2
    assert "new or empty" in capsys.readouterr().err


def test_synth_kind_defaults_to_calibration():
    from cellkit.cli import build_parser

    args = build_parser("synth").parse_args(["synth", "out"])
    assert args.kind == "calibration" and args.sets == 60 and args.cameras == 6


def test_synth_fisheye_session_is_written_in_its_lens_model(tmp_path):
    """``--lens``: cellkit.toml names the model and gives the factory coefficients in it; a rendered view
    shows the board where the fisheye truth projects it."""
    out = tmp_path / "fish"
    assert main(["synth", str(out), "--lens", "fisheye", "--seed", "1", "--sets", "1", "--closeups", "0",
                 "--cameras", "2", "--jobs", "1", "--quiet"]) == 0  # seed 1: cam2 sees the whole board
    session = read_session(out)
    assert lens_models(session) == {"cam1": "fisheye", "cam2": "fisheye"}
    truth = read_synth_truth(out)
    for cam in truth.cameras:
        assert cam.model == "fisheye" and cam.dist.shape == (4,)
        np.testing.assert_allclose(session.factory[cam.name][1], cam.dist, rtol=0.31)  # truth x U(0.7, 1.3)
    entry = truth.data["sets"][0]["views"]["cam2"]
    found = detect_corners(load_gray(out / entry["file"]), truth.board)
    assert found.found
    error = np.linalg.norm(found.corners - np.asarray(entry["corners"]), axis=1)
    assert np.sqrt(np.mean(error**2)) < 0.3


def test_synth_lens_option_defaults_to_radtan_and_refuses_unknown_models(capsys):
    from cellkit.cli import build_parser

    assert build_parser("synth").parse_args(["synth", "out"]).lens == "radtan"
    with pytest.raises(SystemExit) as exited:
        build_parser("synth").parse_args(["synth", "out", "--lens", "kb8"])
    assert exited.value.code == 2 and "invalid choice: 'kb8'" in capsys.readouterr().err
