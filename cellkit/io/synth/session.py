"""Write a synthetic calibration session (images, cellkit.toml, truth.json) and read its truth back."""

from __future__ import annotations

import json
import os
from concurrent.futures import Executor, ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import tomli_w

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import CameraModel
from cellkit.core.errors import InputError
from cellkit.core.synth.render import DEFAULT_LEVELS, render_background, render_view
from cellkit.core.synth.cell import (
    JITTER_MS,
    SET_SPACING_MS,
    SynthCell,
    board_to_camera,
    synthesize_cell,
    truth_in_reference_frame,
    view_truth,
)
from cellkit.core.synth.wide_angle import wide_angle_cell
from cellkit.io.history import require_new_folder
from cellkit.io.synth.depth import write_cell_depth

TRUTH_FORMAT = "cellkit.synth_truth/1"
TRUTH_NAME = "truth.json"


@lru_cache(maxsize=16)
def _background(seed: int, camera_index: int, image_size: tuple[int, int]) -> np.ndarray:
    image = render_background(image_size, np.random.default_rng([seed, 4, camera_index]))
    image.setflags(write=False)
    return image


def _render_and_write(cell: SynthCell, camera_index: int, R: np.ndarray, t: np.ndarray, rng_key: list[int], path: Path) -> None:
    """Render one view with its own photometry (lighting gain, occasional motion blur) and save it."""
    camera = cell.cameras[camera_index]
    rng = np.random.default_rng(rng_key)
    gain = rng.uniform(0.85, 1.1)
    levels = tuple(level * gain for level in DEFAULT_LEVELS)
    motion = rng.uniform(0.5, 2.0) if rng.random() < 0.2 else 0.0
    image = render_view(
        camera, cell.board, R, t,
        rng=rng,
        blur_sigma_px=cell.blur_sigma_px,
        noise_sigma=cell.noise_sigma,
        background=_background(cell.seed, camera_index, camera.image_size),
        margin_mm=cell.margin_mm,
        levels=levels,
        motion_blur_px=motion,
        motion_angle_deg=rng.uniform(0.0, 180.0),
    )
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: could not write the image")


def _factory_intrinsics(cell: SynthCell) -> dict:
    """Truth perturbed the way factory values differ from a good calibration (~0.5-1 % focal)."""
    factory = {}
    for i, cam in enumerate(cell.cameras):
        rng = np.random.default_rng([cell.seed, 6, i])
        K = cam.K.copy()
        scale = 1.0 + rng.choice([-1.0, 1.0]) * rng.uniform(0.005, 0.01)
        K[0, 0] *= scale
        K[1, 1] *= scale * (1.0 + rng.uniform(-0.001, 0.001))
        K[0, 2] += rng.uniform(-4.0, 4.0)
        K[1, 2] += rng.uniform(-3.0, 3.0)
        dist = cam.dist * rng.uniform(0.7, 1.3, size=cam.dist.size)
        factory[cam.name] = {"K": K.round(4).tolist(), "dist": dist.round(6).tolist()}
    return factory


def _config(cell: SynthCell) -> dict:
    config = {
        "board": {"cols": cell.board.cols, "rows": cell.board.rows, "square_mm": cell.board.square_mm},
        "rig": {"cameras": [c.name for c in cell.cameras], "reference": cell.cameras[0].name, "sync_tolerance_ms": 60},
    }
    lens = {c.name: c.model for c in cell.cameras if c.model != "radtan"}
    if lens:  # the factory coefficients below are in these models
        config["lens"] = lens
    config["factory"] = _factory_intrinsics(cell)
    return config


def _corners_or_none(truth, camera: CameraModel) -> list | None:
    """True corners when the printed side faces the camera and every corner falls inside the image."""
    w, h = camera.image_size
    c = truth.corners
    inside = np.isfinite(c).all() and (c[:, 0] >= 0).all() and (c[:, 0] <= w - 1).all() and (c[:, 1] >= 0).all() and (c[:, 1] <= h - 1).all()
    return c.round(6).tolist() if truth.facing and inside else None


def _pose(R: np.ndarray, t: np.ndarray) -> dict:
    return {"R": np.asarray(R).tolist(), "t": np.asarray(t).tolist()}


def write_synth_session(
    out_dir: str | Path,
    *,
    seed: int = 0,
    n_sets: int = 60,
    n_closeups: int = 12,
    n_cameras: int = 6,
    progress: Callable[[int, int], None] | None = None,
    executor: Executor | None = None,
    jobs: int | None = None,
    lens: str = "radtan",
    layout: str = "table",
    image_scale: float = 1.0,
    depth: tuple[str, ...] = (),
) -> Path:
    """Render a synthetic calibration session to disk.

    Parameters
    ----------
    out_dir : str or Path
        Created if missing; must be empty.
    seed, n_sets, n_closeups, n_cameras
        See `cellkit.core.synth.synthesize_cell`; the images depend only on these, not on ``jobs``.
    progress : callable(done, total), optional
        Called after each written image.
    executor : concurrent.futures.Executor, optional
        Where to render; by default a thread pool of ``jobs`` workers (all cores when None).
    jobs : int, optional
    lens : {"radtan", "rational", "fisheye"}
        The lens of every camera (`cellkit.core.synth.cell.default_rig`); cellkit.toml names it in
        ``[lens]`` and gives the factory coefficients in it.
    layout : {"table", "arc"}
        ``table``: the cell around a table (`synthesize_cell`, its 1280 x 720 cameras); ``arc``: cameras 35 deg
        apart on an arc, every one seeing the board (60 mm squares) in every set
        (`cellkit.core.synth.wide_angle.wide_angle_cell`): a small session that calibrates from a few sets.
    image_scale : float
        ``arc`` only: image size and focal length times this (0.5: 640 x 360).
    depth : tuple of str
        Cameras given a D455-like depth channel (`cellkit.io.synth.depth.write_cell_depth`): depth frames
        ``<cam>/depth/<t_ms>.png``, ``[depth]`` and ``[depth.<cam>]`` in cellkit.toml, and their truth in
        ``truth.json`` under ``depth``.

    Returns
    -------
    Path
        The session folder: ``cellkit.toml``, ``intrinsics/<cam>/<i>.png``, ``<cam>/<t_ms>.png``
        (grey PNG, stem = actual capture time in integer ms) and ``truth.json``.

    Raises
    ------
    InputError
        ``out_dir`` exists and is not an empty folder; an unknown layout, a depth camera that is not in the
        rig, an image scale with the table layout.
    """
    root = Path(out_dir)
    require_new_folder(root, "a synthetic session")
    names = [f"cam{i + 1}" for i in range(n_cameras)]  # as `default_rig` names them; checked before the rendering
    unknown = [name for name in depth if name not in names]
    if unknown:
        raise InputError(f"depth camera {', '.join(unknown)}: no such camera in the synthetic rig "
                         f"(cameras: {', '.join(names)})")
    cell = _layout_cell(layout, image_scale, seed=seed, n_sets=n_sets, n_closeups=n_closeups, n_cameras=n_cameras,
                        lens=lens)
    root.mkdir(parents=True, exist_ok=True)
    config = _config(cell)
    depth_truth = write_cell_depth(root, cell, tuple(dict.fromkeys(depth)), config) if depth else []
    (root / "cellkit.toml").write_text(tomli_w.dumps(config))

    tasks = []  # (camera index, R, t, rng key, path)
    closeups = {}
    for c, (cam, views) in enumerate(zip(cell.cameras, cell.closeups)):
        if views:
            (root / "intrinsics" / cam.name).mkdir(parents=True)
        entries = []
        for i, view in enumerate(views):
            name = f"intrinsics/{cam.name}/{i:03d}.png"
            truth = view_truth(cam, cell.board, view.R, view.t)
            entries.append({"file": name, **_pose(view.R, view.t), "corners": truth.corners.round(6).tolist()})
            tasks.append((c, view.R, view.t, [seed, 5, c, i], root / name))
        closeups[cam.name] = entries
    sets = []
    for cam in cell.cameras:
        (root / cam.name).mkdir(exist_ok=True)
    for s, cell_set in enumerate(cell.sets):
        views = {}
        for c, cam in enumerate(cell.cameras):
            R, t = board_to_camera(cell, s, c)
            truth = view_truth(cam, cell.board, R, t)
            capture = cell_set.capture_ms[c]
            name = None if capture is None else f"{cam.name}/{capture}.png"
            views[cam.name] = {
                "captured": capture is not None,
                "time_ms": capture,
                "file": name,
                "visible": truth.visible,
                "facing": truth.facing,
                "view_angle_deg": round(truth.view_angle_deg, 3),
                "square_px": round(truth.square_px, 3) if np.isfinite(truth.square_px) else None,
                "corners": _corners_or_none(truth, cam),
            }
            if name is not None:
                tasks.append((c, R, t, [seed, 3, s, c], root / name))
        sets.append({"index": s, "time_ms": cell_set.time_ms, **_pose(cell_set.R, cell_set.t), "views": views})

    own = executor is None
    pool = ThreadPoolExecutor(max_workers=jobs or os.cpu_count() or 1) if own else executor
    try:
        futures = [pool.submit(_render_and_write, cell, *task) for task in tasks]
        for done, future in enumerate(as_completed(futures), start=1):
            future.result()
            if progress is not None:
                progress(done, len(futures))
    finally:
        if own:
            pool.shutdown(cancel_futures=True)

    truth = {
        "format": TRUTH_FORMAT,
        "seed": seed,
        "units": "mm",
        "world": "table: origin at the centre of the table top, z up",
        "reference": cell.cameras[0].name,
        "board": {"inner_cols": cell.board.cols, "inner_rows": cell.board.rows, "square_mm": cell.board.square_mm, "margin_mm": cell.margin_mm},
        "noise_px": cell.noise_sigma,
        "blur_px": cell.blur_sigma_px,
        "set_spacing_ms": SET_SPACING_MS,
        "jitter_ms": JITTER_MS,
        "cameras": [
            {"name": c.name, "image_size": list(c.image_size), "model": c.model, "K": c.K.tolist(), "dist": c.dist.tolist(),
             **_pose(c.R, c.t)}
            for c in cell.cameras
        ],
        "cameras_in_reference": [{"name": c.name, **_pose(c.R, c.t)} for c in truth_in_reference_frame(cell.cameras, 0)],
        "sets": sets,
        "closeups": closeups,
        **({"depth": depth_truth} if depth_truth else {}),
    }
    (root / TRUTH_NAME).write_text(json.dumps(truth, indent=1))
    return root


def _layout_cell(layout: str, image_scale: float, **kwargs) -> SynthCell:
    if layout == "arc":
        return wide_angle_cell(kwargs.pop("lens"), image_scale=image_scale, **kwargs)
    if layout != "table":
        raise InputError(f"layout {layout!r}: expected table or arc")
    if image_scale != 1.0:
        raise InputError(f"image scale {image_scale:g}: only the arc layout's images can be scaled (the table's "
                         "far boards would be too small to detect)")
    return synthesize_cell(**kwargs)


@dataclass(frozen=True)
class SynthTruth:
    """The ground truth of a written synthetic session.

    Attributes
    ----------
    board : Board
    cameras : tuple of CameraModel
        True intrinsics and table -> camera poses (mm).
    reference : str
    noise_sigma : float
        Added image noise, grey levels.
    blur_sigma_px : float
    set_times_ms : ndarray, shape (n_sets,)
    board_R : ndarray, shape (n_sets, 3, 3)
    board_t : ndarray, shape (n_sets, 3), mm
        Board -> table pose of each set.
    data : dict
        The whole parsed ``truth.json`` (per-view files, visibility and true corners).
    """

    board: Board
    cameras: tuple[CameraModel, ...]
    reference: str
    noise_sigma: float
    blur_sigma_px: float
    set_times_ms: np.ndarray
    board_R: np.ndarray
    board_t: np.ndarray
    data: dict


def read_synth_truth(path: str | Path) -> SynthTruth:
    """Read ``truth.json`` of a synthetic session (give the file or the session folder).

    Raises
    ------
    InputError
        Missing file, not JSON, or not ``cellkit.synth_truth/1``.
    """
    path = Path(path)
    if path.is_dir():
        path = path / TRUTH_NAME
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such truth file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != TRUTH_FORMAT:
        raise InputError(f"{path}: not a {TRUTH_FORMAT} file")
    try:
        b = data["board"]
        cameras = tuple(
            CameraModel(c["name"], tuple(c["image_size"]), np.array(c["K"], float), np.array(c["dist"], float), np.array(c["R"], float), np.array(c["t"], float),
                        model=c.get("model", "radtan"))
            for c in data["cameras"]
        )
        sets = data["sets"]
        return SynthTruth(
            board=Board(int(b["inner_cols"]), int(b["inner_rows"]), float(b["square_mm"])),
            cameras=cameras,
            reference=data["reference"],
            noise_sigma=float(data["noise_px"]),
            blur_sigma_px=float(data["blur_px"]),
            set_times_ms=np.array([s["time_ms"] for s in sets], float),
            board_R=np.array([s["R"] for s in sets], float).reshape(-1, 3, 3),
            board_t=np.array([s["t"] for s in sets], float).reshape(-1, 3),
            data=data,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: malformed {TRUTH_FORMAT} file ({exc!r})") from None


def compare_with_truth(calibration, path: str | Path) -> str:
    """Per-camera errors of ``calibration`` against a synthetic session's truth, as a text table.

    Parameters
    ----------
    calibration : cellkit.core.calib.calibration.Calibration
    path : str or Path
        The session folder or its ``truth.json``.

    Returns
    -------
    str
        Rotation (deg), camera-centre (mm), focal (%) and principal-point (px) errors per camera, worst last.
    """
    from cellkit.core.calib.evaluation.accuracy import compare_to_truth, format_truth_table

    truth = read_synth_truth(path)
    return format_truth_table(compare_to_truth(calibration, list(truth.cameras)))
