"""One RGB-D camera of a session calibrated against its colour camera: what `cellkit depth` and the review app run."""

from __future__ import annotations

import dataclasses

import numpy as np

from cellkit.core.errors import CalibrationError, InputError


def _board_poses(colour, board, detections, camera: str):
    """(frame index, R, t, corners) of every colour frame whose board pose PnP fixes with the calibrated intrinsics."""
    from cellkit.core.calib.board import usable_corners
    from cellkit.core.calib.pose import solve_board_pose
    from cellkit.core.geometry import rotvec_to_matrix

    poses = []
    objects = board.object_points()
    for i, det in enumerate(detections.detections[camera]):
        if det is None or not det.found or not usable_corners(det.corners, board, 6):
            continue
        seen = np.isfinite(det.corners).all(axis=1)
        pose = solve_board_pose(objects[seen], det.corners[seen], colour.K, colour.dist, colour.model)
        if pose is not None:
            poses.append((i, rotvec_to_matrix(pose[0].ravel()), pose[1].ravel(), det.corners))
    return poses


def calibrate_depth_camera(session, board, base, depth_camera, detections, *, source: str = "the calibration",
                           fit_scale: bool = True, depth_pass: str = "joint"):
    """One RGB-D camera against its colour camera in ``base``: label every paired depth frame, fit, label the frames
    missed again from the fit, fit (``depth_pass``: jointly with the board poses, or with the PnP poses held), score.

    Parameters
    ----------
    session : Session
    board : Board
    base : Calibration
        The colour calibration (the colour camera's intrinsics).
    depth_camera : DepthCamera
        From `cellkit.io.sensors.depth.read_depth_cameras`.
    detections : SessionDetections
        The colour detections of (at least) this camera.
    source : str
        Names ``base`` in messages.
    fit_scale : bool
    depth_pass : {"joint", "second_stage"}

    Returns
    -------
    result : DepthResult
    failures : list of str
        The depth frames where the board was not found, each with why.

    Raises
    ------
    InputError
        The camera is not in ``base``.
    CalibrationError
        The board was found in fewer than three depth frames.
    """
    from cellkit.core.sensors.depth_fit import DepthResult, depth_errors
    from cellkit.core.sensors.depth_joint import fit_depth_joint
    from cellkit.io.sensors.depth import match_depth_frames

    name = depth_camera.camera
    if name not in base.names:
        raise InputError(f"{source}: camera '{name}' has depth frames but is not in this calibration "
                         f"(cameras: {', '.join(base.names)})")
    colour = base.camera(name)
    nominal = depth_camera.intrinsics or dataclasses.replace(colour, R=np.eye(3), t=np.zeros(3))
    poses = _board_poses(colour, board, detections, name)
    times = np.array([detections.frames[name][i].time_ms for i, _, _, _ in poses])
    match = match_depth_frames(depth_camera, times, session.sync_tolerance_ms) if poses else np.zeros(0, int)
    frames = [(depth_camera.frames[k][1], R_b, t_b, uv) for (_, R_b, t_b, uv), k in zip(poses, match) if k >= 0]
    labels, board_R, board_t, failures, used, fitted = label_and_fit(frames, depth_camera, nominal, board, fit_scale)
    views, corners = tuple(path.name for path, *_ in used), np.array([uv for *_, uv in used])
    if fitted is None:
        raise CalibrationError(
            f"camera '{name}': the board was found in {len(labels)} depth frames of {len(depth_camera.frames)} "
            f"({len(poses)} colour frames with a board pose, {int((match >= 0).sum())} with a depth frame within "
            f"{session.sync_tolerance_ms:g} ms); 3 are needed" + "".join(f"\n  {line}" for line in failures[:5]))
    R, t, scale, std = fitted
    if depth_pass == "joint":  # the board poses free, against the colour corners too
        joint = fit_depth_joint(labels, corners, board_R, board_t, board, depth_camera.margin_mm, colour,
                                dataclasses.replace(nominal, R=R, t=t), scale, depth_camera.noise,
                                fit_scale=fit_scale)
        R, t, scale, std = joint.R, joint.t, joint.scale, joint.std
    score = lambda R_, t_, s_: depth_errors(labels, board_R, board_t, board, depth_camera.margin_mm, colour, R_, t_, s_)  # noqa: E731
    return DepthResult(name, dataclasses.replace(nominal, R=R, t=t), nominal.R, nominal.t, scale, depth_camera.aligned,
                       score(nominal.R, nominal.t, 1.0), score(R, t, scale), len(labels), tuple(std[:3]),
                       tuple(std[3:6]), float(std[6]), views), failures


def label_and_fit(frames, depth_camera, nominal, board, fit_scale: bool = True):
    """Label the board in depth frames and fit the depth camera with the colour board poses held (the second stage).

    Each frame is labelled with the board predicted through the device's extrinsics; when some are missed and
    three or more were found, all are labelled again through the fitted extrinsics (the device's may be too far
    off), and the fit is repeated if that found more.

    Parameters
    ----------
    frames : sequence of (path, R_b (3, 3), t_b (3,), payload)
        Each depth frame with the board -> colour pose of its colour frame and anything to carry along.
    depth_camera : DepthCamera
    nominal : CameraModel
        The depth camera with the device's extrinsics.
    board : Board
    fit_scale : bool

    Returns
    -------
    labels : list of DepthLabel
    board_R, board_t : ndarray, shapes (n, 3, 3), (n, 3)
        The poses of the labelled frames.
    failures : list of str
        The frames where the board was not found, with why.
    used : list
        The labelled frames' entries of ``frames``.
    fit : (R, t, scale, std (7,)) or None
        None when fewer than three frames were labelled.
    """
    from cellkit.core.geometry import compose
    from cellkit.core.sensors.depth_fit import fit_depth_extrinsics
    from cellkit.core.sensors.depth_label import DepthLabelError, label_board
    from cellkit.io.sensors.depth import read_depth_png

    images = [read_depth_png(path) for path, *_ in frames]

    def label_all(R_d, t_d):
        labels, used, failures = [], [], []
        for frame, image in zip(frames, images):
            path, R_b, t_b, _ = frame
            try:
                labels.append(label_board(image, nominal, board, depth_camera.margin_mm, *compose(R_d, t_d, R_b, t_b),
                                          depth_camera.noise))
                used.append(frame)
            except DepthLabelError as exc:
                failures.append(f"{path}: {exc}")
        return labels, used, failures

    def fit(labels, used):
        return fit_depth_extrinsics(labels, np.array([u[1] for u in used]), np.array([u[2] for u in used]), board,
                                    depth_camera.margin_mm, nominal, depth_camera.noise, fit_scale=fit_scale)

    labels, used, failures = label_all(nominal.R, nominal.t)
    result = None
    if len(labels) >= 3:
        result = fit(labels, used)
        if failures:  # the device's extrinsics may be too far off to find the board in some frames: try again
            again = label_all(*result[:2])
            if len(again[0]) > len(labels):
                labels, used, failures = again
                result = fit(labels, used)
    return (labels, np.array([u[1] for u in used]).reshape(-1, 3, 3), np.array([u[2] for u in used]).reshape(-1, 3),
            failures, used, result)
