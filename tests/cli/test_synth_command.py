"""``cellkit synth`` writes a session and reports bad output folders."""

import json

from cellkit.cli import main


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
