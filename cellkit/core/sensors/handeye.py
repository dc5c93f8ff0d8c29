"""Hand-eye calibration: the camera relative to a robot's flange (eye-in-hand) or base (eye-to-hand).

Conventions (mm, x_a = R x_b + t names the transform "b -> a"):

- robot poses: flange -> base, x_base = R_i x_flange + t_i, as the controller reports them;
- views: board -> camera from the corners, x_cam = A_i x_board + a_i;
- eye-in-hand (camera on the flange, board fixed in the cell): the result X is camera -> flange,
  x_flange = R x_cam + t, and the board's pose is board -> base;
- eye-to-hand (camera fixed, board on the flange): X is camera -> base, x_base = R x_cam + t, and the
  board's pose is board -> flange.

Both modes are one chain: x_cam = X^-1 G_i B x_board with G_i = F_i^-1 (eye-in-hand) or F_i (eye-to-hand).
This module checks the motions, matches robot poses to captures and runs OpenCV's closed-form methods
(the starts of the joint fit in `cellkit.core.sensors.handeye_fit`).
"""

from __future__ import annotations

import cv2
import numpy as np

from cellkit.core.errors import DegenerateMotionError, HandEyeError
from cellkit.core.geometry import compose, invert, matrix_to_rotvec, rotation_angle_deg

MODES = ("eye-in-hand", "eye-to-hand")
HAND_EYE_METHODS = {
    "Tsai": cv2.CALIB_HAND_EYE_TSAI,
    "Park": cv2.CALIB_HAND_EYE_PARK,
    "Horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "Andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "Daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
ROBOT_WORLD_METHODS = {"Shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "Li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}
MIN_POSES = 3
MIN_ROTATION_DEG = 2.0       # relative motions smaller than this carry no axis worth the name
MIN_AXIS_SPREAD_DEG = 2.0    # the rotation axes must spread at least this much


def require_mode(mode: str) -> None:
    """Raise `HandEyeError` unless ``mode`` is ``eye-in-hand`` or ``eye-to-hand``."""
    if mode not in MODES:
        raise HandEyeError(f"hand-eye mode must be one of {', '.join(MODES)}, got {mode!r}")


def quaternions_to_matrices(quaternions: np.ndarray, tolerance: float = 1e-3) -> np.ndarray:
    """Rotation matrices of unit quaternions (x, y, z, w), refusing non-unit ones.

    Parameters
    ----------
    quaternions : ndarray, shape (n, 4)
        (x, y, z, w), scalar last (ROS order).
    tolerance : float
        Largest accepted | |q| - 1 |; controllers print 6+ digits, so a larger gap is a wrong column.

    Returns
    -------
    R : ndarray, shape (n, 3, 3)

    Raises
    ------
    ValueError
        Naming the first offending row (0-based) and its norm; io turns it into a `RobotPoseError`.
    """
    from scipy.spatial.transform import Rotation

    q = np.asarray(quaternions, dtype=np.float64).reshape(-1, 4)
    norms = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(~(np.abs(norms - 1.0) <= tolerance))
    if bad.size:
        raise ValueError(f"quaternion of row {bad[0]} has norm {norms[bad[0]]:.6g}, not 1 (within {tolerance:g})")
    return Rotation.from_quat(q).as_matrix().reshape(-1, 3, 3)


def match_robot_poses(capture_ms: np.ndarray, pose_ms: np.ndarray, tolerance_ms: float = 60.0) -> np.ndarray:
    """The robot pose taken with each capture: the nearest in time, strictly within the tolerance.

    Parameters
    ----------
    capture_ms : ndarray, shape (n_captures,)
    pose_ms : ndarray, shape (n_poses,)
    tolerance_ms : float
        As between cameras (`cellkit.core.calib.sync.synchronise`): |t_capture - t_pose| < tolerance.

    Returns
    -------
    index : ndarray, shape (n_captures,), int
        Row of ``pose_ms`` per capture, -1 where none is close enough.

    Raises
    ------
    HandEyeError
        No capture has a robot pose within the tolerance (the clocks or the file do not match).
    """
    capture_ms = np.asarray(capture_ms, dtype=np.float64)
    pose_ms = np.asarray(pose_ms, dtype=np.float64)
    if pose_ms.size == 0 or capture_ms.size == 0:
        raise HandEyeError(f"nothing to match: {capture_ms.size} captures, {pose_ms.size} robot poses")
    gap = np.abs(capture_ms[:, None] - pose_ms[None, :])
    index = np.argmin(gap, axis=1)
    index = np.where(gap[np.arange(len(index)), index] < tolerance_ms, index, -1)
    if (index < 0).all():
        raise HandEyeError(
            f"no robot pose lies within {tolerance_ms:g} ms of a capture (captures {capture_ms.min():.0f}.."
            f"{capture_ms.max():.0f} ms, robot poses {pose_ms.min():.0f}..{pose_ms.max():.0f} ms); "
            "check that both use the same clock, or name the images in the pose file's 'file' column"
        )
    return index


def require_motions(robot_R: np.ndarray) -> None:
    """Raise when the robot's rotations cannot determine a hand-eye transform.

    The rotation of X is fixed by relative motions about at least two different axes (Tsai and Lenz):
    fewer than `MIN_POSES` poses, all relative rotations below `MIN_ROTATION_DEG`, or all their axes
    within `MIN_AXIS_SPREAD_DEG` of one line (e.g. only the last joint turned) is refused.

    Parameters
    ----------
    robot_R : ndarray, shape (n, 3, 3)
        Flange -> base rotations.

    Raises
    ------
    HandEyeError
        Fewer than three poses.
    DegenerateMotionError
        Rotations too small or all about one axis.
    """
    robot_R = np.asarray(robot_R, dtype=np.float64)
    n = len(robot_R)
    if n < MIN_POSES:
        raise HandEyeError(f"hand-eye calibration needs at least {MIN_POSES} robot poses with a board view, got {n}")
    i, j = np.triu_indices(n, 1)
    relative = np.einsum("nji,njk->nik", robot_R[i], robot_R[j])  # R_i^T R_j, in the flange frame
    rotvec = matrix_to_rotvec(relative)
    angle = np.degrees(np.linalg.norm(rotvec, axis=1))
    moving = angle >= MIN_ROTATION_DEG
    if moving.sum() < 2:
        raise DegenerateMotionError(
            f"the robot barely rotates between poses (largest relative rotation {angle.max():.2f} deg, "
            f"{MIN_ROTATION_DEG:g} deg needed about two axes); tilt the flange between captures"
        )
    axes = rotvec[moving] / np.linalg.norm(rotvec[moving], axis=1, keepdims=True)
    spread = np.linalg.svd(axes, compute_uv=False)  # axes and their opposites on one line: s[1] ~ 0
    spread_deg = np.degrees(np.arcsin(min(1.0, spread[1] / spread[0])))
    if spread_deg < MIN_AXIS_SPREAD_DEG:
        raise DegenerateMotionError(
            f"all robot rotations are about one axis (spread {spread_deg:.2f} deg, "
            f"{MIN_AXIS_SPREAD_DEG:g} deg needed): the rotation about that axis is not determined; "
            "rotate the flange about at least two different axes"
        )


#: the robot's motions and the camera's (or board's) motions seen by the camera may differ by a lever arm,
#: not by this factor: metres for millimetres is 1000
MAX_UNIT_RATIO = 50.0


def require_robot_units(robot_t: np.ndarray, cam_R: np.ndarray, cam_t: np.ndarray, mode: str) -> float:
    """Refuse robot translations in another unit than the board's (metres where the board is in mm).

    Between two captures the flange moves about as far as the camera moves relative to the board
    (eye-in-hand: camera centres in the board frame; eye-to-hand: the board in the camera frame); a lever
    arm changes that by tens of percent, a unit by a factor of 1000. Without this check the robot-pose
    corrections soak up the wrong unit and the fit reports a tiny RMS and a confident, wrong result
    (measured: 652 mm off, 0.029 px RMS, 1 sigma 7 mm).

    Parameters
    ----------
    robot_t : ndarray, shape (n, 3)
        Flange -> base translations, in the unit of the robot pose file.
    cam_R : ndarray, shape (n, 3, 3)
        Board -> camera rotations (NaN rows skipped).
    cam_t : ndarray, shape (n, 3), board units (mm)
    mode : {"eye-in-hand", "eye-to-hand"}

    Returns
    -------
    float
        The median ratio of the robot's motion to the camera-seen motion.

    Raises
    ------
    HandEyeError
        The ratio is beyond `MAX_UNIT_RATIO` either way.
    """
    ok = np.isfinite(cam_t).all(axis=1) & np.isfinite(robot_t).all(axis=1)
    if ok.sum() < 2:
        return float("nan")
    seen = cam_t[ok] if mode == "eye-to-hand" else -np.einsum("nji,nj->ni", cam_R[ok], cam_t[ok])
    i, j = np.triu_indices(int(ok.sum()), 1)
    robot = np.median(np.linalg.norm(robot_t[ok][i] - robot_t[ok][j], axis=1))
    camera = np.median(np.linalg.norm(seen[i] - seen[j], axis=1))
    if not (robot > 0 and camera > 0):
        return float("nan")
    ratio = float(robot / camera)
    if not 1 / MAX_UNIT_RATIO <= ratio <= MAX_UNIT_RATIO:
        guess = (" (robot poses in metres? multiply them by 1000, or give the board's square size in metres)"
                 if 1 / 3000 < ratio < 1 / 300 else " (robot poses in millimetres while the board is in metres?)"
                 if 300 < ratio < 3000 else "")
        raise HandEyeError(
            f"the robot's translations between captures (median {robot:.4g}) are {ratio:.3g} times the camera's "
            f"motion relative to the board (median {camera:.4g} board units): the robot poses and the board's "
            f"square size are not in one unit{guess}")
    return ratio


def chain_motions(robot_R: np.ndarray, robot_t: np.ndarray, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """G_i of x_cam = X^-1 G_i B x_board: base -> flange (eye-in-hand) or flange -> base (eye-to-hand).

    Returns ``(R (n, 3, 3), t (n, 3))``.
    """
    require_mode(mode)
    robot_R = np.asarray(robot_R, dtype=np.float64)
    robot_t = np.asarray(robot_t, dtype=np.float64)
    if mode == "eye-to-hand":
        return robot_R, robot_t
    R_inv = np.transpose(robot_R, (0, 2, 1))
    return R_inv, -np.einsum("nij,nj->ni", R_inv, robot_t)


def _valid_rotation(R: np.ndarray, t: np.ndarray) -> bool:
    return (np.all(np.isfinite(R)) and np.all(np.isfinite(t)) and abs(np.linalg.det(R) - 1.0) < 1e-3
            and np.abs(R @ R.T - np.eye(3)).max() < 1e-3)


def opencv_hand_eye(robot_R: np.ndarray, robot_t: np.ndarray, cam_R: np.ndarray, cam_t: np.ndarray,
                    mode: str) -> dict[str, tuple[np.ndarray, np.ndarray] | None]:
    """OpenCV's closed-form estimates of X: the five AX = XB methods and the two AX = ZB ones.

    Eye-to-hand passes the inverted robot poses to ``cv2.calibrateHandEye`` (its documented trick).

    Parameters
    ----------
    robot_R : ndarray, shape (n, 3, 3)
    robot_t : ndarray, shape (n, 3), mm
        Flange -> base.
    cam_R : ndarray, shape (n, 3, 3)
    cam_t : ndarray, shape (n, 3), mm
        Board -> camera (e.g. `cellkit.core.calib.intrinsics.estimate_board_poses`).
    mode : {"eye-in-hand", "eye-to-hand"}

    Returns
    -------
    estimates : dict
        Method name (Tsai, Park, Horaud, Andreff, Daniilidis, Shah, Li) -> (R (3, 3), t (3,)) of X, or
        None where OpenCV failed (raised, or returned NaN or a non-rotation, as Andreff does on
        near-parallel axes).
    """
    G_R, G_t = chain_motions(robot_R, robot_t, mode)
    gripper_R = np.transpose(G_R, (0, 2, 1))  # G^-1: what calibrateHandEye calls gripper -> base
    gripper_t = -np.einsum("nij,nj->ni", gripper_R, G_t)
    out: dict[str, tuple[np.ndarray, np.ndarray] | None] = {}
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # Tsai logs "failed" and answers anyway
    try:
        _opencv_methods(gripper_R, gripper_t, G_R, G_t, cam_R, np.asarray(cam_t), out)
    finally:
        cv2.utils.logging.setLogLevel(level)
    return out


def _opencv_methods(gripper_R, gripper_t, G_R, G_t, cam_R, cam_t, out: dict) -> None:
    for name, flag in HAND_EYE_METHODS.items():
        try:
            R, t = cv2.calibrateHandEye(list(gripper_R), list(gripper_t[:, :, None]), list(cam_R),
                                        list(cam_t[:, :, None]), method=flag)
            R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64).ravel()
            out[name] = (R, t) if _valid_rotation(R, t) else None
        except cv2.error:
            out[name] = None
    for name, flag in ROBOT_WORLD_METHODS.items():
        try:  # A_i = Y G_i Z: Y = X^-1 (what OpenCV calls gripper -> cam), Z = B
            _, _, R_y, t_y = cv2.calibrateRobotWorldHandEye(list(cam_R), list(cam_t[:, :, None]),
                                                            list(G_R), list(G_t[:, :, None]), method=flag)
            R_y, t_y = np.asarray(R_y, dtype=np.float64), np.asarray(t_y, dtype=np.float64).ravel()
            out[name] = (R_y.T, -R_y.T @ t_y) if _valid_rotation(R_y, t_y) else None
        except cv2.error:
            out[name] = None


def board_poses_implied(X_R: np.ndarray, X_t: np.ndarray, G_R: np.ndarray, G_t: np.ndarray,
                        cam_R: np.ndarray, cam_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """B_i = G_i^-1 X A_i: the board's pose each view implies for hand-eye ``X``; (n, 3, 3), (n, 3)."""
    GiR = np.transpose(G_R, (0, 2, 1))
    R = GiR @ X_R @ cam_R
    t = np.einsum("nij,nj->ni", GiR, np.einsum("ij,nj->ni", X_R, cam_t) + X_t - G_t)
    return R, t


def mean_pose(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Chordal mean rotation (projected onto SO(3)) and mean translation of (n, 3, 3), (n, 3) poses."""
    U, _, Vt = np.linalg.svd(R.sum(axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt, t.mean(axis=0)


def pose_errors(R: np.ndarray, t: np.ndarray, R_true: np.ndarray, t_true: np.ndarray) -> tuple[float, float]:
    """(rotation error deg, translation error mm) of an estimate against the truth."""
    return float(rotation_angle_deg(R, R_true)), float(np.linalg.norm(np.asarray(t) - np.asarray(t_true)))


def robot_frames_in_world(calibration) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The robot frames a calibration's hand-eye result places in its world frame.

    Eye-to-hand: the robot base (fixed), from the camera's world pose. Eye-in-hand: the flange where it
    was when the camera stood at its calibrated world pose (for a single-camera hand-eye calibration, the
    camera frame itself is the world), and the robot base too when the result holds ``base_in_world``
    (the board seen by the rig, `cellkit.core.sensors.robot_world`).

    Parameters
    ----------
    calibration : cellkit.core.calib.calibration.Calibration

    Returns
    -------
    dict
        ``"base"`` and / or ``"flange"`` -> (R (3, 3), t (3,)), the pose x_world = R x_frame + t (mm);
        empty without a hand-eye result.
    """
    h = calibration.hand_eye
    if h is None:
        return {}
    cam = calibration.camera(h.camera)
    R, t = compose(*invert(cam.R, cam.t), *invert(h.R, h.t))  # camera -> world after frame -> camera
    if h.mode == "eye-to-hand":
        return {"base": (R, t)}
    frames = {"flange": (R, t)}
    if h.base_in_world is not None:
        frames["base"] = (np.asarray(h.base_in_world[0], dtype=np.float64),
                          np.asarray(h.base_in_world[1], dtype=np.float64).ravel())
    return frames


def robot_frame_in_world(calibration) -> tuple[str, np.ndarray, np.ndarray] | None:
    """The robot frame that roots the robot in a calibration's world: the base where it is placed
    (eye-to-hand, or eye-in-hand with ``base_in_world``), else the flange (`robot_frames_in_world`).

    Returns
    -------
    (name, R, t) or None
        ``"base"`` or ``"flange"``, and its pose x_world = R x_frame + t (mm); None without a hand-eye result.
    """
    frames = robot_frames_in_world(calibration)
    for name in ("base", "flange"):
        if name in frames:
            return (name, *frames[name])
    return None


def flange_poses_in_world(calibration) -> tuple[np.ndarray, np.ndarray] | None:
    """The flange at each capture of a hand-eye result, in the calibration's world frame.

    Parameters
    ----------
    calibration : cellkit.core.calib.calibration.Calibration

    Returns
    -------
    (R (n, 3, 3), t (n, 3)) or None
        Flange -> world, x_world = R_i x_flange + t_i (mm): the recorded flange -> base poses after the
        base's world pose (`robot_frames_in_world`); None without recorded poses or a placed base.
    """
    h = calibration.hand_eye
    base = robot_frames_in_world(calibration).get("base")
    if h is None or h.flange_poses is None or base is None:
        return None
    R_bw, t_bw = base
    F_R, F_t = (np.asarray(a, dtype=np.float64) for a in h.flange_poses)
    return R_bw @ F_R, F_t @ R_bw.T + t_bw
