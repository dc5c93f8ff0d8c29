"""Factory intrinsics of cellkit.toml, read in each camera's lens model."""

from pathlib import Path

import numpy as np
import pytest

from cellkit.core.calib.rig.camera_choices import factory_in_models
from cellkit.core.errors import CalibrationError, InputError
from cellkit.io.calib.factory_config import factory_from

PATH = Path("/cell/cellkit.toml")
K = [[545.0, 0.0, 640.0], [0.0, 544.0, 360.0], [0.0, 0.0, 1.0]]
FISHEYE = [0.021, -0.0043, 0.0011, -0.00021]
RATIONAL = [0.52, 0.081, -2e-4, 1e-4, 0.0013, 0.87, 0.19, 0.012]


def test_each_camera_keeps_the_coefficients_of_its_model():
    """Issue 12: a fisheye camera's k1..k4 were read as radtan's five, a rational one lost k4..k6."""
    config = {"lens": {"fish": "fisheye", "wide": "rational"},
              "factory": {"fish": {"K": K, "dist": FISHEYE}, "wide": {"K": K, "dist": RATIONAL},
                          "plain": {"K": K, "dist": [-0.1, 0.02, 0.0, 0.0]}}}
    factory = factory_from(config, PATH)
    assert factory["fish"][1].tolist() == FISHEYE
    assert factory["wide"][1].tolist() == RATIONAL
    assert factory["plain"][1].tolist() == [-0.1, 0.02, 0.0, 0.0, 0.0]  # OpenCV's 4-coefficient radtan: k3 = 0
    np.testing.assert_array_equal(factory["fish"][0], K)


@pytest.mark.parametrize("model, dist, message", [
    ("fisheye", [0.0] * 5, r"dist has 5 coefficients, but camera cam has the fisheye lens model, which takes 4 "
                           r"\(k1, k2, k3, k4\); if it is a radtan lens, set \[lens\] cam = \"radtan\""),
    ("rational", [0.0] * 5, r"dist has 5 coefficients, but camera cam has the rational lens model, which takes 8 \(k1, k2, p1, p2, k3, k4, k5, k6\)"),
    ("radtan", RATIONAL, r"dist has 8 coefficients, but camera cam has the radtan lens model.*"
                         r"if it is a rational lens, set \[lens\] cam = \"rational\""),
])
def test_a_count_that_is_not_the_model_s_names_the_file_and_camera(model, dist, message):
    config = {"lens": {"cam": model}, "factory": {"cam": {"K": K, "dist": dist}}}
    with pytest.raises(InputError, match=r"/cell/cellkit.toml: \[factory.cam\] " + message):
        factory_from(config, PATH)


def test_the_calibration_core_refuses_coefficients_of_another_model():
    factory = {"cam1": (np.array(K), np.zeros(5))}
    assert factory_in_models(factory, ["cam1"], ["radtan"])["cam1"][1].shape == (5,)
    with pytest.raises(CalibrationError, match="factory values of camera 'cam1': the fisheye lens model has 4"):
        factory_in_models(factory, ["cam1"], ["fisheye"])
