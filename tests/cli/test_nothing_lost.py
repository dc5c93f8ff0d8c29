"""Files a user or another command wrote are never silently replaced: `calibrate` carries the hand-eye result
forward (stale when its camera changed), replaced files go to .cellkit/history, and folders that must be new
are refused before any work. Real images: OpenCV's stereo chessboards and caliscope's four-webcam session."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest

from cellkit.cli import main
from cellkit.core.calib.calibration import HandEye
from cellkit.io.calibration_file import read_calibration, write_calibration
from cellkit.io.history import history_of

SAMPLES = Path(__file__).resolve().parents[2] / "sample_data"


@pytest.fixture()
def stereo(tmp_path) -> Path:
    root = tmp_path / "stereo"
    shutil.copytree(SAMPLES / "opencv_stereo", root, ignore=shutil.ignore_patterns("calibration.json", ".cellkit"))
    return root


def _with_hand_eye(path: Path) -> HandEye:
    calibration = read_calibration(path)
    hand_eye = HandEye("left", "eye-to-hand", np.eye(3), np.array([10.0, 20.0, 30.0]), n_views=9)
    write_calibration(dataclasses.replace(calibration, hand_eye=hand_eye), path)
    return hand_eye


def test_calibrate_carries_the_hand_eye_result_and_keeps_the_file_it_replaces(stereo, capsys):
    assert main(["calibrate", str(stereo)]) == 0
    err = capsys.readouterr().err  # progress on a pipe: plain lines, one per quarter and per stage
    assert "detecting corners: 26 / 26 img" in err and "calibrating (ba): pair graph" in err
    out = stereo / "calibration.json"
    hand_eye = _with_hand_eye(out)
    with_hand_eye = out.read_bytes()
    assert main(["calibrate", str(stereo)]) == 0  # the same captures: the camera is unchanged
    text = capsys.readouterr().out
    assert "hand-eye (eye-to-hand) of left: carried forward from the previous calibration.json" in text
    again = read_calibration(out)
    np.testing.assert_array_equal(again.hand_eye.t, hand_eye.t)
    assert "stale_sensors" not in again.metrics
    (kept,) = history_of(out)
    assert kept.read_bytes() == with_hand_eye and f"kept as {kept}" in text

    assert main(["calibrate", str(stereo), "--lens", "rational"]) == 0  # another lens model: it no longer holds
    text = capsys.readouterr().out
    assert "carried forward, STALE" in text and "lens model changed (radtan -> rational)" in text
    assert f"--calibration {out}` on this calibration" in text
    stale = read_calibration(out)
    assert stale.hand_eye is not None and "hand_eye" in stale.metrics["stale_sensors"]
    assert main(["report", str(out)]) == 0
    assert "STALE hand-eye: from the previous calibration.json" in capsys.readouterr().out


def test_handeye_and_evaluate_keep_what_they_replace(stereo, capsys):
    assert main(["calibrate", str(stereo)]) == 0
    target = stereo / "other.json"
    target.write_text("{not a calibration, but the user's}")
    assert main(["evaluate", str(stereo), "--out", str(target)]) == 0
    (kept,) = history_of(target)
    assert kept.read_text() == "{not a calibration, but the user's}"
    assert f"the previous other.json is kept as {kept}" in capsys.readouterr().out


def test_synth_people_refuses_a_folder_that_holds_files(tmp_path, capsys):
    out = tmp_path / "people"
    out.mkdir()
    (out / "labels.csv").write_text("frame,user,zone\n0,alice,1\n")
    assert main(["synth", str(out), "--kind", "people", "--users", "2", "--quiet"]) == 2
    assert "must be new or empty" in capsys.readouterr().err
    assert (out / "labels.csv").read_text() == "frame,user,zone\n0,alice,1\n" and len(list(out.iterdir())) == 1


def test_import_caliscope_into_a_session_needs_force_and_keeps_its_config(tmp_path, capsys):
    out = tmp_path / "session"
    out.mkdir()
    config = '[board]\ncols = 7\nrows = 4\nsquare_mm = 30\n\n[depth]\ncam_0 = "d455"\n'
    (out / "cellkit.toml").write_text(config)
    assert main(["import", "caliscope", str(SAMPLES / "caliscope_4cam"), str(out)]) == 2
    err = capsys.readouterr().err
    assert "must be new or empty" in err and "--force" in err
    assert (out / "cellkit.toml").read_text() == config and len(list(out.iterdir())) == 1

    assert main(["import", "caliscope", str(SAMPLES / "caliscope_4cam"), str(out), "--force"]) == 0
    (kept,) = history_of(out / "cellkit.toml")
    assert kept.read_text() == config and str(kept) in capsys.readouterr().out
    assert "[factory.cam_0]" in (out / "cellkit.toml").read_text()


def test_zero_workers_is_refused_by_the_parser(stereo, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["calibrate", str(stereo), "--jobs", "0"])
    assert exit_.value.code == 2 and "at least 1" in capsys.readouterr().err


def test_an_unreachable_scheduler_is_one_line_before_any_work(stereo, capsys):
    import socket

    with socket.socket() as free:  # a port nobody listens on
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    assert main(["calibrate", str(stereo), "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no dask scheduler answers there" in err
    assert not (stereo / ".cellkit").exists()  # not even the detection ran


@pytest.mark.parametrize("command", [["serve", "calibrate", "SESSION"], ["serve", "zones", "SESSION"],
                                     ["demo", "--sample", "opencv", "--root", "SESSION"]])
def test_a_busy_port_is_one_line_before_any_work(stereo, capsys, command):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        argv = [str(stereo) if a == "SESSION" else a for a in command] + ["--port", str(port)]
        assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"127.0.0.1:{port}: the port is in use" in err
    assert not (stereo / "calibration.json").exists() and not (stereo / ".cellkit").exists()
