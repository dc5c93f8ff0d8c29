"""Lens models per camera from cellkit.toml and the command line."""

from types import SimpleNamespace

import numpy as np
import pytest

from cellkit.core.errors import InputError
from cellkit.io.calib.lens_config import lens_models


def session(tmp_path, toml: str = "", factory: dict | None = None):
    tmp_path.mkdir(exist_ok=True)
    if toml:
        (tmp_path / "cellkit.toml").write_text(toml)
    return SimpleNamespace(root=tmp_path, cameras=("cam1", "cam2", "cam3"), factory=factory or {})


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


def test_an_option_that_changes_a_camera_with_factory_values_names_them(tmp_path):
    """The factory coefficients are read in cellkit.toml's model; --lens must not reinterpret them."""
    radtan = {"cam1": (np.eye(3), np.zeros(5))}
    assert lens_models(session(tmp_path, factory=radtan), ["cam2=fisheye"])["cam2"] == "fisheye"
    with pytest.raises(InputError, match=r"cellkit.toml: \[factory.cam1\] dist has 5 coefficients, but --lens "
                       r"fisheye makes camera cam1 a fisheye lens, which takes 4 \(k1, k2, k3, k4\)"):
        lens_models(session(tmp_path, factory=radtan), ["fisheye"])
    fisheye = session(tmp_path, '[lens]\ncam1 = "fisheye"\n', {"cam1": (np.eye(3), np.zeros(4))})
    assert lens_models(fisheye, ["rational"]) == {"cam1": "fisheye", "cam2": "rational", "cam3": "rational"}
