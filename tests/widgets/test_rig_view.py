"""RigView3D: frustums where the cameras are and scaled to their spacing, named cameras, board poses, the
floor under them, highlight (off-screen VTK, no browser)."""

from __future__ import annotations

import numpy as np
import pytest

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import Calibration, CameraModel
from cellkit.core.geometry import rotvec_to_matrix
from cellkit.core.synth.rig import look_at
from cellkit.widgets._rig_geometry import (convex_footprint, floor_rectangle, frustum_depth, nice_step, rig_up,
                                           view_axes)
from cellkit.widgets.calib.rig_view import RigView3D, _rgb, board_outline, frustum_points

UP = np.array([0.0, -1.0, 0.0])  # the widget rig's world: cameras' y points down




def ring_rig(n: int = 5, radius: float = 2000.0, n_sets: int = 8, seed: int = 1):
    """``n`` cameras on a ring (alternating 1 m / 2 m high, looking at the middle) and boards near it."""
    rng = np.random.default_rng(seed)
    K = np.array([[640.0, 0, 639.5], [0, 640.0, 359.5], [0, 0, 1]])
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        center = np.array([radius * np.cos(a), -(2000.0 if i % 2 else 1000.0), radius * np.sin(a)])
        R = look_at(center, (0.0, -300.0, 0.0), up=tuple(UP))
        cams.append(CameraModel(f"cam{i + 1}", (1280, 720), K, np.zeros(5), R, -R @ center))
    board = Board(7, 4, 30.0)
    board_R = rotvec_to_matrix(np.c_[np.full(n_sets, np.pi / 2), rng.normal(0, 0.4, (n_sets, 2))])
    board_t = rng.uniform(-400, 400, (n_sets, 3)) + [0.0, -300.0, 0.0]
    return Calibration(board, "cam1", tuple(cams)), board_R, board_t


def nearest_distances(calib: Calibration) -> np.ndarray:
    c = np.array([cam.center for cam in calib.cameras])
    d = np.linalg.norm(c[:, None] - c[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return d.min(axis=1)


def test_frustum_apex_is_the_camera_centre_and_corners_project_to_image_corners(rig):
    cam = rig.calibration.cameras[1]
    pts = frustum_points(cam, 100.0)
    np.testing.assert_allclose(pts[0], cam.center, atol=1e-9)
    w, h = cam.image_size
    np.testing.assert_allclose(cam.project(pts[1:]), [[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]],
                               atol=1e-6)
    depth = (pts[1:] @ cam.R.T + cam.t)[:, 2]
    np.testing.assert_allclose(depth, 100.0)


def test_a_fisheye_frustum_spans_what_the_lens_sees(rig):
    """K alone gives a fisheye camera's 150 deg view as 106 deg: the corner rays go through the lens model."""
    cam = rig.calibration.cameras[1]
    fisheye = CameraModel(cam.name, cam.image_size, np.array([[545.0, 0, 640], [0, 545.0, 360], [0, 0, 1]]),
                          np.array([0.02, -0.005, 0.001, 0.0]), cam.R, cam.t, model="fisheye")
    w, h = cam.image_size
    np.testing.assert_allclose(fisheye.project(frustum_points(fisheye, 100.0)[1:]),
                               [[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]], atol=1e-6)


def test_board_outline_follows_the_pose(rig):
    out = board_outline(rig.board, rig.board_R[0], rig.board_t[0])
    s = rig.board.square_mm
    np.testing.assert_allclose(np.linalg.norm(out[1] - out[0]), (rig.board.cols + 1) * s)


def test_frustum_depth_is_a_fraction_of_the_median_nearest_neighbour_distance():
    square = np.array([[0.0, 0, 0], [1000, 0, 0], [1000, 1000, 0], [0, 1000, 0]])
    assert frustum_depth(square) == pytest.approx(0.18 * 1000)
    assert frustum_depth(square, fraction=0.2) == pytest.approx(200.0)
    # one camera far away does not blow the frusta up: the median neighbour distance decides
    assert frustum_depth(np.vstack([square, [[50_000.0, 0, 0]]])) == pytest.approx(180.0)
    assert frustum_depth(square * 10) == pytest.approx(1800.0)  # scales with the rig
    assert frustum_depth(square[:1], fallback_mm=77.0) == 77.0
    assert frustum_depth(np.zeros((3, 3)), fallback_mm=77.0) == 77.0  # coincident centres


def test_frustum_depth_on_a_five_camera_ring_is_well_under_the_camera_spacing():
    calib, _, _ = ring_rig()
    depth = frustum_depth(np.array([c.center for c in calib.cameras]))
    assert depth < 0.3 * nearest_distances(calib).min()
    extent = np.ptp(np.array([c.center for c in calib.cameras]), axis=0).max()
    assert depth < 0.15 * extent


def test_rig_up_is_the_vertical_of_cameras_pitched_down_at_the_middle():
    calib, _, _ = ring_rig()
    up = rig_up(np.array([c.R for c in calib.cameras]))
    assert np.degrees(np.arccos(np.dot(up, UP))) < 5.0  # an odd ring is not quite symmetric


def test_floor_rectangle_lies_under_every_point_and_covers_their_footprint():
    rng = np.random.default_rng(3)
    up = np.array([0.3, -0.9, 0.1])
    up /= np.linalg.norm(up)
    pts = rng.normal(0, 300, (40, 3)) * [3.0, 1.0, 0.5]
    quad = floor_rectangle(pts, up)
    heights = quad @ up
    np.testing.assert_allclose(heights, (pts @ up).min())  # flat, at the lowest point
    _assert_inside(pts, quad, up)
    flat = pts - np.outer(pts @ up, up)
    diameter = np.linalg.norm(flat[:, None] - flat[None], axis=-1).max()
    sides = np.linalg.norm(np.diff(np.vstack([quad, quad[:1]]), axis=0), axis=1)
    assert sides.max() <= (1 + 2 * 0.08) * diameter + 1e-6  # the footprint and its margin, no more


def test_convex_footprint_of_a_ring_is_the_ring():
    a = np.linspace(0, 2 * np.pi, 7)[:-1]
    ring = np.c_[np.cos(a) * 1000, -np.where(np.arange(6) % 2, 2000, 1000), np.sin(a) * 1000]
    hull = convex_footprint(np.vstack([ring, [[0.0, -1500, 0]]]), UP)  # the middle point is not on it
    assert len(hull) == 6
    np.testing.assert_allclose(hull @ UP, 1000.0)  # at the lowest camera
    np.testing.assert_allclose(np.sort(np.hypot(hull[:, 0], hull[:, 2])), 1000.0)


def test_nice_step_and_view_axes():
    assert [nice_step(x) for x in (600, 1300, 2500, 4200)] == [100, 500, 500, 1000]
    ax = view_axes(UP, np.array([0.0, -1.0, -1.0]))
    np.testing.assert_allclose(ax.T @ ax, np.eye(3), atol=1e-12)
    assert np.linalg.det(ax) == pytest.approx(1.0)  # right-handed: text is not mirrored
    assert np.dot(ax[:, 1], UP) > 0.7  # the text's up leans to the rig's up


def _assert_inside(points: np.ndarray, quad: np.ndarray, up: np.ndarray) -> None:
    a, b = quad[1] - quad[0], quad[3] - quad[0]
    rel = points - quad[0]
    assert np.dot(a, b) == pytest.approx(0.0, abs=1e-6 * np.linalg.norm(a) * np.linalg.norm(b))
    fa, fb = rel @ a / np.dot(a, a), rel @ b / np.dot(b, b)
    assert (fa > 0).all() and (fa < 1).all() and (fb > 0).all() and (fb < 1).all()


@pytest.mark.slow
def test_scene_has_every_camera_and_board_and_highlights_the_selected_one(rig):
    view = RigView3D(calibration=rig.calibration, board_R=rig.board_R, board_t=rig.board_t, camera="C2")
    names = view.actor_names
    assert {f"camera:C{i}" for i in (1, 2, 3)} <= set(names)
    assert sum(n.startswith("board:") for n in names) == 5
    for kind in ("camera", "apex", "label"):
        assert view.actor_color(f"{kind}:C2") == pytest.approx(_rgb("#e0562a"), abs=1e-3)
        assert view.actor_color(f"{kind}:C1") == pytest.approx(_rgb("#4a7bd0"), abs=1e-3)
    view.camera = "C1"
    for kind in ("camera", "apex", "label"):
        assert view.actor_color(f"{kind}:C1") == pytest.approx(_rgb("#e0562a"), abs=1e-3)
        assert view.actor_color(f"{kind}:C2") == pytest.approx(_rgb("#4a7bd0"), abs=1e-3)
    nan_R = rig.board_R.copy()
    nan_R[2] = np.nan
    view.board_R = nan_R
    assert sum(n.startswith("board:") for n in view.actor_names) == 4


@pytest.mark.slow
def test_five_camera_ring_has_small_frusta_one_name_per_camera_and_a_floor_under_the_boards():
    calib, board_R, board_t = ring_rig()
    view = RigView3D(calibration=calib, board_R=board_R, board_t=board_t, camera="cam3")
    nearest = nearest_distances(calib)
    labels = [n for n in view.actor_names if n.startswith("label:")]
    assert sorted(view.label_text(n) for n in labels) == sorted(calib.names)
    for cam, near in zip(calib.cameras, nearest):
        frustum = view.actor_points(f"camera:{cam.name}")
        np.testing.assert_allclose(frustum[0], cam.center, atol=1e-6)
        depth = ((frustum[1:] - cam.t @ cam.R) @ cam.R[2]).max()  # along the optical axis, mm
        assert depth < 0.3 * near
        assert view.label_text(f"label:{cam.name}") == cam.name
        label = view.actor_points(f"label:{cam.name}")
        middle = label.mean(axis=0)
        assert np.linalg.norm(middle - cam.center) < 0.3 * near  # by its own camera, nearer than any other
        assert ((label - cam.center) @ UP).min() > 0  # above its camera (and its frustum, in the first view)
        assert np.ptp(label @ UP) < 0.15 * near  # sized to the rig, not to the room
    floor = view.actor_points("floor")
    _assert_inside(board_t, floor, UP)
    corners = np.vstack([board_outline(calib.board, R, t) for R, t in zip(board_R, board_t)])
    _assert_inside(corners, floor, UP)
    up = rig_up(np.array([c.R for c in calib.cameras]))  # the floor is normal to the rig's estimated up
    np.testing.assert_allclose(floor @ up, (corners @ up).min(), atol=1e-6)  # flat, under every board
    assert "floor:grid" in view.actor_names


@pytest.mark.slow
def test_without_board_poses_the_floor_is_the_cameras_footprint_and_names_still_show():
    calib, _, _ = ring_rig()
    calib = Calibration(None, calib.reference, calib.cameras)  # imported: no board recorded
    view = RigView3D(calibration=calib, camera="cam1")
    assert not any(n.startswith("board:") for n in view.actor_names)
    assert len(view.actor_points("floor")) == 5
    assert sorted(view.label_text(f"label:{n}") for n in calib.names) == calib.names


def test_robot_base_of_an_eye_to_hand_result_is_drawn_where_the_transform_puts_it():
    from dataclasses import replace

    from cellkit.core.calib.calibration import HandEye

    calib, board_R, board_t = ring_rig(3, n_sets=2)
    X_R, X_t = rotvec_to_matrix(np.array([0.3, -1.2, 0.2])), np.array([100.0, -900.0, 600.0])
    view = RigView3D(calibration=replace(calib, hand_eye=HandEye("cam2", "eye-to-hand", X_R, X_t)))
    assert {"robot:base:x", "robot:base:y", "robot:base:z", "label:robot:base"} <= set(view.actor_names)
    cam = calib.camera("cam2")
    origin = view.actor_points("robot:base:x")[0]
    # x_base = X_R x_cam + X_t: the base origin in camera coordinates is -X_R^T X_t
    np.testing.assert_allclose(cam.R @ origin + cam.t, -X_R.T @ X_t, atol=1e-3)  # vtk keeps float32
    base_R, base_t = cam.R.T @ X_R.T, cam.R.T @ (-X_R.T @ X_t - cam.t)
    _assert_triad(view, "base", base_R, base_t, view._depth())
    assert not any("flange" in n or "captures" in n for n in view.actor_names)  # it moves with the board
    assert view._note.object.endswith("robot base (cam2 eye-to-hand) · highlighted **-**")
    # with the robot's recorded poses, the flange (and the board on it) at each capture
    F_R, F_t = rotvec_to_matrix(np.array([[0.0, 0.0, 0.0], [0.4, 0.0, 0.0], [0.0, -0.5, 0.2]])), np.eye(3) * 300.0
    view.calibration = replace(view.calibration, hand_eye=replace(view.calibration.hand_eye, flange_poses=(F_R, F_t)))
    _assert_captures(view, base_R @ F_R, F_t @ base_R.T + base_t, view._depth() * 0.5)
    assert "robot base (cam2 eye-to-hand), the flange at its 3 captures" in view._note.object


def eye_in_hand_rig():
    """``ring_rig(3)`` and a hand camera on a robot placed in its world: base -> world, the flange at the
    hand camera's calibrated capture (flange -> base), the camera on the flange (camera -> flange)."""
    from dataclasses import replace

    from cellkit.core.calib.calibration import HandEye

    calib, board_R, board_t = ring_rig(3, n_sets=2)
    base = rotvec_to_matrix(np.array([-np.pi / 2, 0.0, 0.0])), np.array([0.0, -200.0, 900.0])  # base z up
    flange = rotvec_to_matrix(np.array([2.6, 0.4, -0.3])), np.array([350.0, -150.0, 700.0])
    X_R, X_t = rotvec_to_matrix(np.array([0.05, -0.1, 1.5])), np.array([60.0, -15.0, 90.0])
    R_cw = base[0] @ flange[0] @ X_R                                     # camera -> world
    t_cw = base[0] @ (flange[0] @ X_t + flange[1]) + base[1]
    hand = CameraModel("hand", (1280, 720), calib.cameras[0].K, np.zeros(5), R_cw.T, -R_cw.T @ t_cw)
    # the robot's reported poses of the captures: the camera was placed at the first
    F_R = np.stack([flange[0], *(rotvec_to_matrix(np.array([2.6, 0.4 + 0.2 * i, -0.3])) for i in (1, 2, 3))])
    F_t = flange[1] + np.array([[0.0, 0, 0], [150.0, 0, 0], [0.0, 120.0, 0], [0.0, 0, -90.0]])
    hand_eye = HandEye("hand", "eye-in-hand", X_R, X_t, n_views=4, base_in_world=base, flange_poses=(F_R, F_t))
    truth = {"base": base, "flange": (base[0] @ flange[0], base[0] @ flange[1] + base[1]), "camera": t_cw,
             "captures": (base[0] @ F_R, F_t @ base[0].T + base[1])}
    return replace(calib, cameras=(*calib.cameras, hand), hand_eye=hand_eye), board_R, board_t, truth


def _assert_triad(view: RigView3D, name: str, R: np.ndarray, t: np.ndarray, depth: float) -> None:
    """``robot:<name>:<x|y|z>`` start at ``t`` and run ``depth`` along R's columns (vtk keeps float32)."""
    for letter, axis, color in zip("xyz", R.T, ("#d03030", "#30a030", "#3050d0")):
        line = view.actor_points(f"robot:{name}:{letter}")
        np.testing.assert_allclose(line[0], t, atol=1e-3)
        np.testing.assert_allclose(line[-1] - line[0], axis * depth, atol=1e-3)
        assert view.actor_color(f"robot:{name}:{letter}") == pytest.approx(_rgb(color), abs=1e-3)
    assert view.label_text(f"label:robot:{name}") == {"base": "robot base", "flange": "flange"}[name]
    label = view.actor_points(f"label:robot:{name}")
    assert np.linalg.norm(label.mean(axis=0) - t) < 1.5 * depth  # named by its own origin
    eye = np.subtract(view._plotter.camera.position, view._plotter.camera.focal_point)
    screen_up = view_axes(rig_up(np.array([c.R for c in view.calibration.cameras])), eye)[:, 1]
    triad = np.r_[[t], t + R.T * depth]
    assert (label @ screen_up).max() < (triad @ screen_up).min()  # below the triad in the first view


def _assert_captures(view: RigView3D, R: np.ndarray, t: np.ndarray, length: float) -> None:
    """``robot:captures:<x|y|z>``: one line per capture from t_i along R_i's column, ``length`` mm."""
    for k, letter in enumerate("xyz"):
        ends = view.actor_points(f"robot:captures:{letter}").reshape(-1, 2, 3)
        np.testing.assert_allclose(ends[:, 0], t, atol=1e-3)
        np.testing.assert_allclose(ends[:, 1] - ends[:, 0], R[:, :, k] * length, atol=1e-3)


def test_eye_in_hand_with_the_base_in_world_draws_the_base_the_flange_and_the_hand_camera(tmp_path):
    """The base where ``base_in_world`` puts it, the flange where the hand camera's pose and X put it (the
    capture the camera was placed at), the hand camera's frustum on it, a line linking the two frames, the
    flange at every capture (base_in_world after the robot's poses); the same after the file's round trip."""
    from cellkit.io.calibration_file import read_calibration, write_calibration

    calib, board_R, board_t, truth = eye_in_hand_rig()
    write_calibration(calib, tmp_path / "calibration.json")
    for c in (calib, read_calibration(tmp_path / "calibration.json")):
        view = RigView3D(calibration=c, board_R=board_R, board_t=board_t, frustum_mm=120.0)
        robot = {n for n in view.actor_names if "robot" in n}
        assert robot == {f"robot:{f}:{a}" for f in ("base", "flange", "captures") for a in "xyz"} | {
            "label:robot:base", "label:robot:flange", "robot:link"}
        _assert_captures(view, *truth["captures"], 60.0)
        np.testing.assert_allclose(truth["captures"][1][0], truth["flange"][1], atol=1e-9)  # the camera's capture
        _assert_triad(view, "base", *truth["base"], 120.0)
        _assert_triad(view, "flange", *truth["flange"], 120.0)
        np.testing.assert_allclose(view.actor_points("robot:link")[[0, -1]], [truth["base"][1], truth["flange"][1]],
                                   atol=1e-3)
        np.testing.assert_allclose(view.actor_points("camera:hand")[0], truth["camera"], atol=1e-3)
        assert view.label_text("label:hand") == "hand"
        assert "robot base and flange where hand stands (hand eye-in-hand), the flange at its 4 captures" in \
            view._note.object


def test_eye_in_hand_without_the_base_in_world_draws_the_flange_alone():
    from dataclasses import replace

    calib, _, _, truth = eye_in_hand_rig()
    view = RigView3D(calibration=replace(calib, hand_eye=replace(calib.hand_eye, base_in_world=None)), frustum_mm=80.0)
    # nothing places the recorded poses: no flange at the captures either
    robot = {n for n in view.actor_names if "robot" in n}
    assert robot == {f"robot:flange:{a}" for a in "xyz"} | {"label:robot:flange"}
    _assert_triad(view, "flange", *truth["flange"], 80.0)
    assert "base not placed in this world" in view._note.object
