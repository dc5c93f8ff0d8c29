import numpy as np
import pytest

from cellkit.core.geometry import fit_rigid, rotvec_to_matrix


def test_fit_rigid_recovers_a_known_transform_and_skips_nan_pairs():
    rng = np.random.default_rng(0)
    source = rng.normal(0.0, 500.0, (20, 4, 3))                     # e.g. (F, J, 3) joints, mm
    R = rotvec_to_matrix(np.array([0.3, -1.2, 2.0]))
    t = np.array([100.0, -250.0, 40.0])
    target = source @ R.T + t
    target[3, 1] = np.nan
    source[5, 2, 0] = np.nan
    R_fit, t_fit = fit_rigid(source, target)
    np.testing.assert_allclose(R_fit, R, atol=1e-12)
    np.testing.assert_allclose(t_fit, t, atol=1e-9)
    mirrored = source * [1.0, 1.0, -1.0]                            # a reflection is not a rotation
    R_m, _ = fit_rigid(mirrored, source)
    assert np.linalg.det(R_m) == pytest.approx(1.0)


def test_fit_rigid_needs_three_pairs():
    with pytest.raises(ValueError, match="at least 3 point pairs"):
        fit_rigid(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="same shape"):
        fit_rigid(np.zeros((4, 3)), np.zeros((5, 3)))
