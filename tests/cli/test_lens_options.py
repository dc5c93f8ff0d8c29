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
