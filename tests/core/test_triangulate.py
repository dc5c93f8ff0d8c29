import numpy as np

from cellkit.core.calib.calibration import CameraModel
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.core.triangulate import distance_error, triangulate_cameras, triangulate_weighted, undistort_pixels

K = np.array([[640.0, 0, 640], [0, 640, 360], [0, 0, 1]])
DIST = np.array([-0.05, 0.02, 0.001, -0.001, 0.0])


def _rig():
    cams = []
    for i, angle in enumerate([-0.4, 0.0, 0.5]):
        R = rotvec_to_matrix(np.array([0.0, angle, 0.0]))
        center = np.array([2000 * np.sin(-angle), 0.0, -2000 * np.cos(angle) + 2000])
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
