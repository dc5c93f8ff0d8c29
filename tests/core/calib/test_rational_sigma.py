"""A rational lens's 1 sigma is widened by the shift its held denominator hides (`bundle._shift_when_freed`)."""

import numpy as np

import cellkit.core.calib.adjustment.bundle as bundle
from cellkit.core.calib.adjustment.uncertainty import widened_by_step
from cellkit.core.calib.calibration import CameraStd
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.pipeline import calibrate_rig
from cellkit.core.geometry import camera_center, matrix_to_rotvec, rotvec_to_matrix
from cellkit.core.synth.cell import true_observations
from cellkit.core.synth.wide_angle import wide_angle_cell


def test_a_parameter_shift_widens_each_reported_quantity_by_its_own_shift():
    # Ground truth by finite differences: the pose shift as the left rotation about the camera's axes and as the
    # camera centre's move; intrinsics one to one; held entries (-1 column) stay NaN, the reference pose 0.
    pose = np.array([[0.0] * 6, [0.3, -0.5, 0.2, 120.0, -40.0, 900.0]])
    step = np.array([0.8, -0.4, 1.5, -2.0, 1e-3, -2e-3, 0.01, 3.0, -1.0, 2.0])  # cam1: fx fy cx cy k1; pose
    intr_col = np.array([[-1] * 5, [0, 1, 2, 3, 4]])
    pose_col = np.array([[-1] * 6, [4, 5, 6, 7, 8, 9]])
    std = CameraStd(0.5, 0.5, 1.0, 1.0, dist=(2e-3,), rotation_deg=(0.05,) * 3, translation_mm=(1.0,) * 3,
                    center_mm=(2.0,) * 3)
    held = CameraStd(np.nan, np.nan, np.nan, np.nan, dist=(np.nan,), rotation_deg=(0.0,) * 3,
                     translation_mm=(0.0,) * 3, center_mm=(0.0,) * 3)
    ref, cam = widened_by_step([held, std], step, intr_col, pose_col, pose)
    assert np.isnan([ref.fx, ref.cx, *ref.dist]).all() and ref.rotation_deg == (0.0,) * 3
    np.testing.assert_allclose([cam.fx, cam.fy, cam.cx, cam.cy, *cam.dist],
                               np.hypot([0.5, 0.5, 1.0, 1.0, 2e-3], step[:5]), rtol=1e-12)
    eps = 1e-6  # the widening is linear in the shift: compare with a small multiple of it
    moved = pose[1] + eps * step[4:]
    R0, R1 = rotvec_to_matrix(pose[1, :3]), rotvec_to_matrix(moved[:3])
    rot = np.degrees(matrix_to_rotvec(R1 @ R0.T)) / eps
    centre = (camera_center(R1, moved[3:]) - camera_center(R0, pose[1, 3:])) / eps
    np.testing.assert_allclose(cam.rotation_deg, np.hypot(0.05, rot), rtol=1e-5)
    np.testing.assert_allclose(cam.translation_mm, np.hypot(1.0, step[7:]), rtol=1e-12)
    np.testing.assert_allclose(cam.center_mm, np.hypot(2.0, centre), rtol=1e-5)


def test_the_held_denominator_widens_the_sigma_and_it_stays_honest(monkeypatch):
    # The solver holds k4..k6 at the per-camera fit: its estimate is not the full model's optimum. With the shift
    # towards that optimum left out the sigma is the covariance's alone; with it, every sigma is at least that.
    cell = wide_angle_cell("rational", 1, n_sets=8, n_closeups=6, n_cameras=2)
    obs = true_observations(cell)
    rng = np.random.default_rng(0)
    obs = Observations(obs.cameras, obs.image_sizes, obs.corners + rng.normal(0, 0.3, obs.corners.shape),
                       obs.set_times_ms, {k: v + rng.normal(0, 0.3, v.shape) for k, v in obs.closeups.items()})
    shifts = []
    original = bundle._shift_when_freed
    monkeypatch.setattr(bundle, "_shift_when_freed", lambda p, x: shifts.append(original(p, x)) or shifts[-1])
    widened = calibrate_rig(obs, cell.board, lens="rational").calibration
    assert shifts and all(np.abs(s).max() > 0 for s in shifts)  # the freed walk moved
    monkeypatch.setattr(bundle, "_shift_when_freed", lambda p, x: np.zeros(p.n_global))
    plain = calibrate_rig(obs, cell.board, lens="rational").calibration
    for w, p in zip(widened.cameras, plain.cameras):
        np.testing.assert_allclose(w.K, p.K)  # the estimate is the solver's either way
        assert (np.array([w.std.fx, w.std.cx, *w.std.dist]) >= np.array([p.std.fx, p.std.cx, *p.std.dist]) - 1e-12).all()
