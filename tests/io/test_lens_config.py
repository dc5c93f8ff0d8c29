"""Lens models per camera from cellkit.toml and the command line."""

from types import SimpleNamespace

import numpy as np
import pytest

from cellkit.core.errors import InputError
from cellkit.io.calib.lens_config import choose_lens_models, lens_models


def session(tmp_path, toml: str = "", factory: dict | None = None):
    tmp_path.mkdir(exist_ok=True)
    if toml:
        (tmp_path / "cellkit.toml").write_text(toml)
    return SimpleNamespace(root=tmp_path, cameras=("cam1", "cam2", "cam3"), factory=factory or {})


def test_toml_per_camera_then_command_line(tmp_path):
    s = session(tmp_path, '[lens]\ncam2 = "fisheye"\n')
    assert lens_models(s) == {"cam1": "radtan", "cam2": "fisheye", "cam3": "radtan"}
    # the command line wins over cellkit.toml, for every camera, and says so
    choice = choose_lens_models(s, ["rational"])
    assert choice.models == {"cam1": "rational", "cam2": "rational", "cam3": "rational"}
    assert choice.notes == ("--lens rational: camera cam2 is a rational lens (cellkit.toml's [lens] says fisheye)",)
    assert lens_models(s, ["rational", "cam2=radtan"]) == {"cam1": "rational", "cam2": "radtan", "cam3": "rational"}
    assert choose_lens_models(s, ["cam2=fisheye"]).notes == ()  # what cellkit.toml says already


def test_unknown_models_and_cameras_name_where_they_come_from(tmp_path):
    with pytest.raises(InputError, match=r"cellkit.toml: \[lens\] cam2: unknown lens model 'kb8'"):
        lens_models(session(tmp_path, '[lens]\ncam2 = "kb8"\n'))
    with pytest.raises(InputError, match=r"--lens cam9=fisheye: no camera 'cam9'"):
        lens_models(session(tmp_path / "no_toml_here"), ["cam9=fisheye"])


def test_an_option_that_changes_a_camera_with_factory_values_keeps_their_K(tmp_path):
    """The factory coefficients are read in cellkit.toml's model; --lens never reinterprets them: a
    camera the option gives another model keeps its factory K and starts its dist at zero, with a note."""
    K = np.diag([900.0, 900.0, 1.0])
    radtan = {"cam1": (K, np.full(5, 0.01))}
    assert lens_models(session(tmp_path, factory=radtan), ["cam2=fisheye"])["cam2"] == "fisheye"
    choice = choose_lens_models(session(tmp_path, factory=radtan), ["fisheye"])
    assert choice.models["cam1"] == "fisheye"
    np.testing.assert_array_equal(choice.factory["cam1"][0], K)
    np.testing.assert_array_equal(choice.factory["cam1"][1], np.zeros(4))
    assert any("factory dist" in n and "K is kept" in n for n in choice.notes)
    unchanged = choose_lens_models(session(tmp_path, factory=radtan), ["cam2=fisheye"])
    np.testing.assert_array_equal(unchanged.factory["cam1"][1], np.full(5, 0.01))


def test_factory_values_not_in_the_tomls_own_model_are_an_error(tmp_path):
    fisheye = session(tmp_path, '[lens]\ncam1 = "fisheye"\n', {"cam1": (np.eye(3), np.zeros(5))})
    with pytest.raises(InputError, match=r"cellkit.toml: \[factory.cam1\] dist has 5 coefficients, but camera cam1 "
                       r"is a fisheye lens, which takes 4 \(k1, k2, k3, k4\)"):
        lens_models(fisheye)
