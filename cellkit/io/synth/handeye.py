"""Write a synthetic hand-eye session to disk: rendered captures, cellkit.toml, the robot pose CSV, truth."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import tomli_w
from scipy.spatial.transform import Rotation

from cellkit.core.calib.calibration import CameraModel
from cellkit.core.errors import InputError
from cellkit.core.synth.handeye import HandEyeSession
from cellkit.core.synth.render import render_view

FIRST_MS = 1000
SPACING_MS = 500
ROBOT_CLOCK_OFFSET_MS = 7  # the controller's stamp differs a little from the camera's


def write_hand_eye_session(root: str | Path, session: HandEyeSession, *, camera: str = "cam1", seed: int = 0,
                           rig: CameraModel | None = None, base_in_world: tuple | None = None,
                           rig_frames: int = 2) -> Path:
    """Render ``session`` into a session folder ``cellkit handeye`` reads.

    Writes ``<camera>/<t_ms>.png`` per pose, ``cellkit.toml`` ([board], [rig], [factory.<camera>] with the
    true intrinsics), ``robot_poses.csv`` (time_ms, x y z mm, qx qy qz qw: the noisy reported poses) and
    ``truth.json`` (mode, X R/t, board R/t). With ``rig`` (eye-in-hand), a fixed camera of the rig's
    world also films the fixed board: ``<rig.name>/<t_ms>.png`` for the first ``rig_frames`` captures,
    and ``truth.json`` gets ``base_in_world``.

    Parameters
    ----------
    root : str or path-like
    session : HandEyeSession
    camera : str
    seed : int
        Image noise.
    rig : CameraModel, optional
        A rig camera with its world pose (x_cam = R x_world + t).
    base_in_world : (R (3, 3), t (3,)), optional
        The robot base in that world (x_world = R x_base + t, mm); required with ``rig``.
    rig_frames : int

    Returns
    -------
    root : Path
    """
    root = Path(root)
    folder = root / camera
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng([seed, 9])
    times = FIRST_MS + SPACING_MS * np.arange(len(session.cam_R))
    for t_ms, R, t in zip(times, session.cam_R, session.cam_t):
        image = render_view(session.camera, session.board, R, t, rng=rng, blur_sigma_px=0.8, noise_sigma=2.0)
        if not cv2.imwrite(str(folder / f"{t_ms}.png"), image):
            raise InputError(f"{folder / f'{t_ms}.png'}: cannot write the image")
    cameras, factory = [camera], {camera: {"K": session.camera.K.tolist(), "dist": session.camera.dist.tolist()}}
    truth = {}
    if rig is not None:
        if session.mode != "eye-in-hand" or base_in_world is None:
            raise InputError("a rig camera films the fixed board of an eye-in-hand session: give base_in_world")
        R_bw, t_bw = base_in_world
        R_board = rig.R @ R_bw @ session.board_R                         # board -> rig camera
        t_board = rig.R @ (R_bw @ session.board_t + t_bw) + rig.t
        (root / rig.name).mkdir(exist_ok=True)
        for t_ms in times[:rig_frames]:
            image = render_view(rig, session.board, R_board, t_board, rng=rng, blur_sigma_px=0.8, noise_sigma=2.0)
            cv2.imwrite(str(root / rig.name / f"{t_ms}.png"), image)
        cameras.append(rig.name)
        factory[rig.name] = {"K": rig.K.tolist(), "dist": rig.dist.tolist()}
        truth["base_in_world"] = {"R": np.asarray(R_bw).tolist(), "t": np.asarray(t_bw).tolist()}
    b = session.board
    config = {"board": {"cols": b.cols, "rows": b.rows, "square_mm": b.square_mm}, "rig": {"cameras": cameras},
              "factory": factory}
    (root / "cellkit.toml").write_text(tomli_w.dumps(config))
    quats = Rotation.from_matrix(session.robot_R).as_quat()
    with (root / "robot_poses.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["time_ms", "x", "y", "z", "qx", "qy", "qz", "qw"])
        for t_ms, p, q in zip(times, session.robot_t, quats):
            writer.writerow([int(t_ms + ROBOT_CLOCK_OFFSET_MS), *(f"{v:.4f}" for v in p), *(f"{v:.9f}" for v in q)])
    truth |= {"mode": session.mode, "camera": camera, "R": session.X_R.tolist(), "t": session.X_t.tolist(),
              "board_R": session.board_R.tolist(), "board_t": session.board_t.tolist()}
    (root / "truth.json").write_text(json.dumps(truth, indent=1))
    return root
