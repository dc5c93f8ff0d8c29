"""The outlier gates under heterogeneous noise: each camera (and its close-ups apart from its synchronised
views) is gated with its own noise level, at the number of standard deviations it says."""

import numpy as np
import pytest

from cellkit.core.calib.adjustment.bundle import bundle_adjust
from cellkit.core.calib.adjustment.problem import BundleOptions, BundleProblem
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.pipeline import calibrate_rig
from cellkit.core.synth.cell import synthesize_cell, true_observations

NOISY, NOISE = 1, np.array([0.15, 1.0, 0.15, 0.15, 0.15, 0.15])  # camera cam2 at 1 px, the others 0.15 px
WIDE = np.array([0.4, 1.0, 0.4, 0.4, 0.4, 0.4])  # all above the gate's 0.5 px floor at 2 sigma


@pytest.fixture(scope="module")
def cell():
    return synthesize_cell(seed=1, n_sets=40, n_closeups=8, n_cameras=6)


def _noisy(obs: Observations, noise: np.ndarray, seed: int = 0) -> Observations:
    rng = np.random.default_rng(seed)
    corners = obs.corners + rng.normal(size=obs.corners.shape) * noise[:, None, None, None]
    closeups = {n: v + rng.normal(size=v.shape) * noise[obs.index(n)] for n, v in obs.closeups.items()}
    return Observations(obs.cameras, obs.image_sizes, corners, obs.set_times_ms, closeups)


def test_gate_sits_at_the_stated_number_of_sigmas(cell):
    # From the truth, with a 2-sigma gate on the residual length of a 2-D Gaussian, exp(-2) = 13.5 % of
    # the corners must go in every camera (the old gate's extra 1.4826 made it 2.97 sigma: 1.2 %).
    obs = _noisy(true_observations(cell), WIDE)
    cams = cell.cameras
    closeups = {c: (obs.closeups[cam.name], np.array([v.R for v in cell.closeups[c]]),
                    np.array([v.t for v in cell.closeups[c]])) for c, cam in enumerate(cams)}
    result = bundle_adjust(BundleProblem(
        obs.corners, cell.board, np.stack([c.K for c in cams]), np.stack([c.dist for c in cams]),
        np.stack([c.R for c in cams]), np.stack([c.t for c in cams]), np.stack([s.R for s in cell.sets]),
        np.stack([s.t for s in cell.sets]), closeups=closeups), BundleOptions(outlier_sigma=2.0, max_iterations=30))
    seen = np.isfinite(obs.corners).all(axis=-1)
    dropped = np.array([result.outliers[c][seen[c]].mean() for c in range(len(cams))])
    # A fit's residuals are a little heavier-tailed than the noise at the same median (corners differ in
    # leverage): measured 15.5 % pooled; a few hundred corners per camera give +-2.5 % each.
    assert np.all((dropped > 0.08) & (dropped < 0.22)), dropped
    assert result.outliers[seen].mean() == pytest.approx(np.exp(-2.0), abs=0.03)
    # the per-camera noise levels the gate used are the true ones, less what the fitted poses absorb
    # (each close-up has its own: 6 of 56 coordinates, and 8 close-ups give the median +-5 %)
    np.testing.assert_allclose(result.noise_px[:, 0], WIDE, rtol=0.15)
    np.testing.assert_allclose(result.noise_px[:, 1], WIDE, rtol=0.2)


@pytest.fixture(scope="module")
def heterogeneous(cell):
    obs = _noisy(true_observations(cell), NOISE)
    corners = obs.corners.copy()
    rng = np.random.default_rng(5)
    # gross detection errors in the noisy camera (10 px) and one biased view (1.2 px) in a precise one
    seen = np.argwhere(np.isfinite(corners[NOISY]).all(axis=-1))
    gross = seen[rng.choice(len(seen), 6, replace=False)]
    corners[NOISY, gross[:, 0], gross[:, 1]] += [10.0, -10.0]
    biased = int(np.flatnonzero(np.isfinite(corners[2]).all(axis=(-1, -2)))[3])
    corners[2, biased, ::2] += [1.2, 0.0]  # every other corner: no board pose can take it up
    corners[2, biased, 1::2] -= [1.2, 0.0]
    obs = Observations(obs.cameras, obs.image_sizes, corners, obs.set_times_ms, obs.closeups)
    return obs, gross, biased, calibrate_rig(obs, cell.board)


def test_noisy_camera_keeps_its_good_corners_and_views(heterogeneous):
    obs, gross, _, run = heterogeneous
    seen = np.isfinite(obs.corners[NOISY]).all(axis=-1)
    flagged = run.outliers[NOISY] & seen
    # every gross error caught, and hardly anything else: 5 sigma drops 4e-6 of Gaussian corners
    assert flagged[gross[:, 0], gross[:, 1]].all()
    assert flagged.sum() <= len(gross) + 2
    rejected = run.calibration.metrics["rejected_views"]
    assert [v for v in rejected if v["camera"] == "cam2"] == []
    assert run.calibration.metrics["noise_px"]["cam2"]["sets"] == pytest.approx(1.0, rel=0.15)
    assert not [w for w in run.calibration.metrics["warnings"] if w["kind"] == "not_converged"]


def test_biased_view_of_a_precise_camera_is_still_rejected(heterogeneous):
    _, _, biased, run = heterogeneous
    rejected = run.calibration.metrics["rejected_views"]
    assert {"camera": "cam3", "set": biased} in [{k: v[k] for k in ("camera", "set")} for v in rejected]
    assert len(rejected) <= 2
