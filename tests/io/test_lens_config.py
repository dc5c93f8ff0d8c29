"""Lens models per camera from cellkit.toml and the command line."""

from types import SimpleNamespace

import pytest

from cellkit.core.errors import InputError
from cellkit.io.calib.lens_config import lens_models


def session(tmp_path, toml: str = ""):
    tmp_path.mkdir(exist_ok=True)
    if toml:
        (tmp_path / "cellkit.toml").write_text(toml)
    return SimpleNamespace(root=tmp_path, cameras=("cam1", "cam2", "cam3"))


def test_toml_per_camera_then_command_line(tmp_path):
    s = session(tmp_path, '[lens]\ncam2 = "fisheye"\n')
    assert lens_models(s) == {"cam1": "radtan", "cam2": "fisheye", "cam3": "radtan"}
    assert lens_models(s, ["rational"]) == {"cam1": "rational", "cam2": "fisheye", "cam3": "rational"}
    assert lens_models(s, ["rational", "cam2=radtan"]) == {"cam1": "rational", "cam2": "radtan", "cam3": "rational"}


def test_unknown_models_and_cameras_name_where_they_come_from(tmp_path):
    with pytest.raises(InputError, match=r"cellkit.toml: \[lens\] cam2: unknown lens model 'kb8'"):
        lens_models(session(tmp_path, '[lens]\ncam2 = "kb8"\n'))
    with pytest.raises(InputError, match=r"--lens cam9=fisheye: no camera 'cam9'"):
        lens_models(session(tmp_path / "no_toml_here"), ["cam9=fisheye"])
