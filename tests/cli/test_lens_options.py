"""`cellkit calibrate --lens` and `--fix-intrinsics CAM,...` as parsed (the pipeline tests cover their effect)."""

from types import SimpleNamespace

import numpy as np
import pytest

from cellkit.cli import build_parser
from cellkit.cli.calibrate import _held_cameras
from cellkit.core.errors import InputError


def test_lens_and_fix_intrinsics_options_parse():
    args = build_parser("calibrate").parse_args(["calibrate", "S", "--lens", "fisheye", "--lens", "cam2=rational",
                                                 "--fix-intrinsics", "cam1"])
    assert args.lens == ["fisheye", "cam2=rational"] and args.fix_intrinsics == "cam1"
    plain = build_parser("calibrate").parse_args(["calibrate", "S", "--fix-intrinsics"])
    assert plain.fix_intrinsics is True and plain.lens is None


def test_fix_intrinsics_names_only_cameras_with_factory_values(tmp_path):
    session = SimpleNamespace(root=tmp_path, factory={"cam1": (np.eye(3), np.zeros(5))})
    assert _held_cameras("cam1", session) == ["cam1"] and _held_cameras(True, session) is True
    with pytest.raises(InputError, match="--fix-intrinsics cam1,cam2: no factory values for cam2"):
        _held_cameras("cam1,cam2", session)


def test_held_factory_values_a_lens_option_cannot_keep_are_refused(cli, tmp_path):
    """--lens fisheye drops a radtan factory dist: holding that camera at factory values would hold a wrong lens."""
    from cellkit.io.synth.session import write_synth_session

    session = tmp_path / "s"
    write_synth_session(session, seed=5, n_sets=4, n_closeups=0, n_cameras=2)  # radtan [factory.cam1] and cam2
    rc, out, err = cli("calibrate", session, "--lens", "fisheye", "--fix-intrinsics", "--jobs", "1")
    assert rc == 2 and "--fix-intrinsics holds cam1" in err and "but --lens gives them another model" in err
    assert not (session / "calibration.json").exists()
