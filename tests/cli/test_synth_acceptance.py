"""Acceptance on the synthetic cell: rendered images -> detection -> bundle adjustment vs truth.json.

Issue 2's bar: every camera recovered; focal error < 0.2 %, rotation < 0.1 deg, translation < 3 mm;
reprojection RMS within 10 % of the noise floor (the detector's own corner error against the truth).
"""

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from cellkit.core.calib.evaluation.accuracy import compare_to_truth
from cellkit.core.calib.pipeline import calibrate_rig
from cellkit.io.calib.detection import build_observations, detect_session
from cellkit.io.calib.session import read_session
from cellkit.io.synth.session import read_synth_truth, write_synth_session

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    root = tmp_path_factory.mktemp("cell") / "session"
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        write_synth_session(root, seed=3, n_sets=100, n_closeups=20, executor=pool)
        session = read_session(root)
        detections = detect_session(session, session.board, executor=pool)
    run = calibrate_rig(build_observations(detections), session.board, factory=session.factory)
    return root, session, detections, run


def _detection_errors(root, detections, dropped=None):
    """Detected minus true corners of the synchronised views found, (n, 2) px, from truth.json.

    ``dropped`` (C, S, P) bool marks corners the calibration left out (outliers, rejected views).
    """
    truth = read_synth_truth(root).data
    true_by_file = {}
    for s in truth["sets"]:
        for view in s["views"].values():
            if view.get("corners") is not None:
                true_by_file[view["file"]] = np.asarray(view["corners"])
    corners = build_observations(detections).corners
    true = np.full_like(corners, np.nan)
    for c, cam in enumerate(detections.cameras):
        for k, index in enumerate(detections.sets[:, c]):
            if index >= 0 and np.isfinite(corners[c, k]).all():
                true[c, k] = true_by_file[detections.frames[cam][index].path.relative_to(root).as_posix()]
    error = corners - true
    keep = np.isfinite(error).all(axis=-1) & (True if dropped is None else ~dropped)
    return error[keep]


def test_every_camera_recovered_within_tolerance(calibrated):
    root, session, _, run = calibrated
    errors = compare_to_truth(run.calibration, list(read_synth_truth(root).cameras))
    assert [e.name for e in errors] == list(session.cameras)
    assert max(e.focal_pct for e in errors) < 0.2
    assert max(e.rotation_deg for e in errors) < 0.1
    assert max(e.translation_mm for e in errors) < 3.0


def test_rms_sits_at_the_detection_noise_floor(calibrated):
    root, _, detections, run = calibrated
    error = _detection_errors(root, detections, run.outliers)
    floor = np.sqrt(np.mean(np.sum(error**2, axis=1)))
    # residuals of a correct model are the detection error less what the fitted board poses absorb
    assert run.calibration.metrics["rms_px"] == pytest.approx(floor, rel=0.10)


def test_rejected_views_are_the_badly_detected_ones(calibrated):
    root, _, detections, run = calibrated
    rejected = run.calibration.metrics["rejected_views"]
    assert len(rejected) < 0.15 * run.calibration.metrics["n_sets"] * len(detections.cameras)
    kept = _detection_errors(root, detections, run.outliers)
    everything = _detection_errors(root, detections)
    assert np.sqrt(np.mean(np.sum(kept**2, 1))) < np.sqrt(np.mean(np.sum(everything**2, 1)))
