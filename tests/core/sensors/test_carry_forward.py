"""When a recalibration still holds the other sensors' results: lens shift in pixels, the world's shift."""

from __future__ import annotations

import dataclasses

import numpy as np

from cellkit.core.calib.calibration import Calibration, CameraModel, HandEye
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.core.calib.report import stale_lines
from cellkit.core.sensors.carry_forward import hand_eye_change, lens_change, lens_shift_px, world_shift

K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])


def _rig(dist=(-0.2, 0.05, 0, 0, 0), fx=600.0, moved_mm=0.0, model="radtan") -> Calibration:
    K2 = K.copy()
    K2[0, 0] = fx
    cams = (CameraModel("a", (640, 480), K, np.zeros(5)),
            CameraModel("b", (640, 480), K2, np.asarray(dist, float), rotvec_to_matrix(np.array([0, 0.3, 0])),
                        np.array([-200.0 + moved_mm, 0, 0]), model=model))
    return Calibration(None, "a", cams)


def test_the_same_lens_does_not_shift_and_a_focal_change_shifts_by_its_pixels():
    assert lens_shift_px(_rig().cameras[1], _rig().cameras[1]) < 1e-9
    # fx 1 % longer moves the grid's outermost column (288 px off centre) by 1 % of that
    shift = lens_shift_px(_rig().cameras[1], _rig(fx=606.0).cameras[1])
    assert abs(shift - 2.88) < 1e-6
    assert lens_shift_px(_rig().cameras[1], dataclasses.replace(_rig().cameras[1], image_size=(1280, 960))) == np.inf
    assert "intrinsics changed" in lens_change(_rig(), _rig(fx=606.0), "b")
    assert lens_change(_rig(), _rig(dist=(-0.2, 0.0501, 0, 0, 0)), "b") is None  # a tiny refit is the same lens
    assert "not in the new calibration" in lens_change(_rig(), dataclasses.replace(_rig(), cameras=_rig().cameras[:1]), "b")


def test_a_placed_robot_base_needs_the_world_unchanged():
    placed = HandEye("b", "eye-in-hand", np.eye(3), np.zeros(3), base_in_world=(np.eye(3), np.zeros(3)))
    previous = dataclasses.replace(_rig(), hand_eye=placed)
    assert world_shift(previous, _rig(moved_mm=3.0))[1] > 2.9
    assert hand_eye_change(previous, _rig(moved_mm=0.5)) is None
    assert "moved up to 0.00 deg / 3.0 mm" in hand_eye_change(previous, _rig(moved_mm=3.0))
    unplaced = dataclasses.replace(previous, hand_eye=dataclasses.replace(placed, base_in_world=None))
    assert hand_eye_change(unplaced, _rig(moved_mm=3.0)) is None  # camera -> flange does not depend on the world
    other_reference = dataclasses.replace(_rig(), reference="b")
    assert "reference camera changed" in hand_eye_change(previous, other_reference)


def test_stale_notes_read_as_lines():
    calibration = dataclasses.replace(_rig(), metrics={"stale_sensors": {"hand_eye": "run it", "depth": {"b": "too"}}})
    assert stale_lines(calibration) == ["STALE hand-eye: run it", "STALE depth of b: too"]
    assert stale_lines(_rig()) == []
