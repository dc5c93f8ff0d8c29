import numpy as np
import pytest

from cellkit.core.calib.calibration import CameraModel
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.core.triangulate import (REJECT_THRESHOLD_PX, distance_error, reprojection_errors_px, triangulate_cameras,
                                      triangulate_rejecting, triangulate_weighted, undistort_pixels)

K = np.array([[640.0, 0, 640], [0, 640, 360], [0, 0, 1]])
DIST = np.array([-0.05, 0.02, 0.001, -0.001, 0.0])


def _rig():
    cams = []
    for i, angle in enumerate([-0.4, 0.0, 0.5]):
        R = rotvec_to_matrix(np.array([0.0, angle, 0.0]))
        center = np.array([2000 * np.sin(angle), 0.0, -2000 * np.cos(angle) + 2000])   # looking at (0, 0, 2000)
        cams.append(CameraModel(f"c{i}", (1280, 720), K, DIST, R, -R @ center))
    return cams


def test_undistort_inverts_projection_distortion():
    cam = _rig()[0]
    pts = np.random.default_rng(0).uniform([-300, -200, 1500], [300, 200, 2500], (50, 3))
    distorted = cam.project(pts)
    ideal = CameraModel("p", (1280, 720), K, np.zeros(5), cam.R, cam.t).project(pts)
    np.testing.assert_allclose(undistort_pixels(distorted, K, DIST), ideal, atol=1e-6)


def _points_in_view(cams, n):
    pts = np.random.default_rng(2).uniform([-300, -200, 1500], [300, 200, 2500], (20 * n, 3))
    px = np.stack([c.project(pts) for c in cams])
    inside = ((px >= 0) & (px < [1280, 720])).all(axis=(0, 2))
    assert inside.sum() >= n, "the test rig must see the points"
    return pts[inside][:n]


def test_triangulation_recovers_points_and_ignores_missing_views():
    cams = _rig()
    pts = _points_in_view(cams, 40)
    obs = np.stack([c.project(pts) for c in cams])
    obs[0, :10] = np.nan  # seen by two cameras only
    out = triangulate_cameras(cams, obs)
    np.testing.assert_allclose(out, pts, atol=1e-6)
    obs[1, :5] = np.nan  # now seen by one camera: NaN, not a guess
    out = triangulate_cameras(cams, obs)
    assert np.isnan(out[:5]).all() and np.isfinite(out[5:]).all()


def test_weights_shift_influence_towards_confident_views():
    cams = _rig()
    X = np.array([[50.0, -20.0, 2000.0]])
    obs = np.stack([c.project(X) for c in cams])
    obs[2] += 8.0  # one bad view
    P = np.stack([c.projection_matrix for c in cams])
    und = np.stack([undistort_pixels(obs[v], c.K, c.dist) for v, c in enumerate(cams)])
    even = triangulate_weighted(P, und, np.ones((3, 1)))
    trusted = triangulate_weighted(P, und, np.array([[1.0], [1.0], [0.05]]))
    assert np.linalg.norm(trusted - X) < 0.2 * np.linalg.norm(even - X)


def test_known_distance():
    measured, error = distance_error(np.zeros(3), np.array([0.0, 50.0, 0.0]), 50.8)
    assert measured == 50.0 and abs(error + 0.8) < 1e-12


def _rig4():
    cams = []
    for i, angle in enumerate([-0.6, -0.2, 0.25, 0.6]):
        R = rotvec_to_matrix(np.array([0.0, angle, 0.0]))
        center = np.array([2000 * np.sin(angle), 100.0 * i, -2000 * np.cos(angle) + 2000])
        cams.append(CameraModel(f"c{i}", (1280, 720), K, DIST, R, -R @ center))
    return cams


def _dlt_inputs(cams, pts, noise_px=0.0, seed=0):
    obs = np.stack([c.project(pts) for c in cams])
    obs += np.random.default_rng(seed).normal(0.0, noise_px, obs.shape)
    P = np.stack([c.projection_matrix for c in cams])
    und = np.stack([undistort_pixels(obs[v], c.K, c.dist) for v, c in enumerate(cams)])
    return P, und


def test_rejection_recovers_points_despite_one_grossly_wrong_view():
    cams = _rig4()
    pts = _points_in_view(cams, 30)
    P, und = _dlt_inputs(cams, pts)
    und[1, :15] += [80.0, -40.0]                    # camera 1 is 90 px off for half the points
    w = np.random.default_rng(1).uniform(0.4, 1.0, und.shape[:2])
    plain = triangulate_weighted(P, und, w)
    assert (np.linalg.norm(plain[:15] - pts[:15], axis=1) > 10.0).all()        # the wrong view pulls every point
    rejecting, used = triangulate_rejecting(P, und, w)
    np.testing.assert_allclose(rejecting, pts, atol=1e-6)                       # mm: the other three views are exact
    assert not used[1, :15].any() and used[:, 15:].all() and used[[0, 2, 3]].all()
    np.testing.assert_array_equal(rejecting[15:], plain[15:])                   # untouched points stay plain DLT
    off, used_off = triangulate_rejecting(P, und, w, threshold_px=0)
    np.testing.assert_array_equal(off, plain)
    assert used_off.all()


def test_nothing_over_the_threshold_is_plain_dlt():
    cams = _rig4()
    pts = _points_in_view(cams, 40)
    P, und = _dlt_inputs(cams, pts, noise_px=1.0)
    und[2, :5] = np.nan                             # missing views and zero weights are not "rejected"
    w = np.ones(und.shape[:2])
    w[3, 5:8] = 0.0
    rejecting, used = triangulate_rejecting(P, und, w, threshold_px=REJECT_THRESHOLD_PX)
    np.testing.assert_array_equal(rejecting, triangulate_weighted(P, und, w))
    expected = np.ones_like(used)
    expected[2, :5] = expected[3, 5:8] = False
    np.testing.assert_array_equal(used, expected)
    assert np.nanmax(reprojection_errors_px(P, und, rejecting)) < 5.0


def test_two_views_that_disagree_cannot_be_resolved():
    cams = _rig4()[:2]
    pts = _points_in_view(cams, 6)
    P, und = _dlt_inputs(cams, pts)
    und[0, :3] += 60.0
    plain = triangulate_weighted(P, und)
    dropped, used = triangulate_rejecting(P, und)
    assert np.isnan(dropped[:3]).all() and not used[:, :3].any()                 # no third view to tell which is wrong
    np.testing.assert_allclose(dropped[3:], pts[3:], atol=1e-6)
    kept, used_kept = triangulate_rejecting(P, und, drop_unresolved=False)
    np.testing.assert_array_equal(kept, plain)
    assert used_kept.all()


def test_reprojection_errors_px():
    cams = _rig4()[:2]
    P = np.stack([c.projection_matrix for c in cams])
    X = np.array([[0.0, 0.0, 2000.0], [0.0, 0.0, -5000.0], [np.nan] * 3])    # in front, behind both, unknown
    uv = np.einsum("vij,j->vi", P, [0.0, 0.0, 2000.0, 1.0])
    uv = uv[:, :2] / uv[:, 2:]
    pts = np.stack([np.stack([uv[v] + [3.0, 4.0], uv[v], uv[v]]) for v in range(2)])
    pts[1, 0] = np.nan
    err = reprojection_errors_px(P, pts, X)
    assert err[0, 0] == pytest.approx(5.0) and np.isnan(err[1, 0])
    assert np.isinf(err[:, 1]).all() and np.isnan(err[:, 2]).all()
