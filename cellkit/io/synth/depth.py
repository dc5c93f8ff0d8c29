"""Write a synthetic RGB-D session (colour and depth frames, cellkit.toml, a colour calibration, the truth)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import tomli_w

from cellkit.core.calib.calibration import Calibration
from cellkit.core.geometry import invert
from cellkit.core.synth.depth import RGBDScene, render_depth
from cellkit.core.synth.render import render_view
from cellkit.io.calibration_file import write_calibration
from cellkit.io.history import require_new_folder

DEPTH_TRUTH_NAME = "depth_truth.json"
FIRST_MS, SPACING_MS, DEPTH_LAG_MS = 1000, 500, 7


def device_entry(nominal) -> dict:
    """``[depth.<cam>]`` of cellkit.toml for a depth camera as the device reports it (x_depth = R x_colour + t, mm):
    its size, K, dist and its depth -> colour extrinsics, as rs2 gives them."""
    R_dc, t_dc = invert(nominal.R, nominal.t)
    return {"size": list(nominal.image_size), "K": nominal.K.tolist(), "dist": nominal.dist.tolist(),
            "R": R_dc.tolist(), "t": t_dc.tolist()}


def write_rgbd_session(out_dir: str | Path, scene: RGBDScene, *, aligned: bool = False) -> Path:
    """Render ``scene`` to a session folder.

    Parameters
    ----------
    out_dir : str or Path
        Created if missing; must be empty.
    scene : RGBDScene
    aligned : bool
        Write depth registered to the colour image (rendered through the colour camera) and ``aligned = true``.

    Returns
    -------
    Path
        The session: ``cellkit.toml`` ([board], [depth], [depth.<cam>] with the device's nominal extrinsics),
        ``<cam>/<t_ms>.png`` colour (grey), ``<cam>/depth/<t_ms>.png`` 16-bit mm (7 ms after the colour frame),
        ``calibration.json`` (the colour camera's true intrinsics: the colour calibration this stage starts
        from) and ``depth_truth.json`` (the true x_depth = R x_colour + t, mm, and depth scale).
    """
    root = Path(out_dir)
    require_new_folder(root, "an RGB-D session")
    name = scene.colour.name
    (root / name / "depth").mkdir(parents=True)
    b = scene.board
    entry = {"aligned": True} if aligned else device_entry(scene.nominal)
    config = {"rig": {"cameras": [name]}, "board": {"cols": b.cols, "rows": b.rows, "square_mm": b.square_mm},
              "depth": {"board_margin_mm": scene.margin_mm, "sigma_at_1m_mm": scene.errors.noise.sigma_at_1m_mm,
                        name: entry}}
    (root / "cellkit.toml").write_text(tomli_w.dumps(config))
    depth_camera = scene.colour if aligned else None
    for view in range(len(scene.board_R)):
        time_ms = FIRST_MS + SPACING_MS * view
        rng = np.random.default_rng([scene.seed, 9, view])
        image = render_view(scene.colour, b, scene.board_R[view], scene.board_t[view], rng=rng,
                            margin_mm=scene.margin_mm, background=np.full(scene.colour.image_size[::-1], 90.0, np.float32))
        depth = render_depth(scene, view, camera=depth_camera)
        for path, pixels in ((root / name / f"{time_ms}.png", image),
                             (root / name / "depth" / f"{time_ms + DEPTH_LAG_MS}.png", depth)):
            if not cv2.imwrite(str(path), pixels):
                raise OSError(f"{path}: could not write the image")
    write_calibration(Calibration(b, name, (scene.colour,), metrics={"rms_px": 0.0, "method": "synthetic truth",
                                                                     "per_camera_rms_px": {name: 0.0}}),
                      root / "calibration.json")
    truth_R, truth_t = (np.eye(3), np.zeros(3)) if aligned else (scene.depth.R, scene.depth.t)
    (root / DEPTH_TRUTH_NAME).write_text(json.dumps({
        "camera": name, "aligned": aligned, "R": truth_R.tolist(), "t": truth_t.tolist(),
        "scale": scene.errors.scale, "units": "mm", "convention": "x_depth = R x_colour + t"}, indent=1))
    return root


def depth_size_for(colour_size: tuple[int, int]) -> tuple[int, int]:
    """The D455's depth image size beside a colour image: 848 x 480 beside 1280 x 720, in proportion otherwise."""
    return round(colour_size[0] * 848 / 1280), round(colour_size[1] * 480 / 720)


def write_cell_depth(root: Path, cell, cameras, config: dict) -> list[dict]:
    """Give cameras of a written synthetic cell a D455-like depth channel (`cellkit.core.synth.depth.cell_rgbd_scene`).

    Parameters
    ----------
    root : Path
        The session folder, its colour frames ``<cam>/<t_ms>.png`` being written.
    cell : SynthCell
    cameras : sequence of str
        The RGB-D cameras.
    config : dict
        The session's cellkit.toml contents: ``[depth]`` and ``[depth.<cam>]`` (the device's nominal
        extrinsics) are added.

    Returns
    -------
    list of dict
        Per camera, its truth for ``truth.json``: camera, image_size, K, R, t (x_depth = R x_colour + t, mm),
        scale (measured = scale x true), nominal {R, t}.

    Notes
    -----
    Writes ``<cam>/depth/<t_ms>.png`` (16-bit mm, 7 ms after the colour frame) for every set the camera captured.
    """
    from cellkit.core.synth.depth import cell_rgbd_scene

    names = [c.name for c in cell.cameras]
    depth_config = {"board_margin_mm": cell.margin_mm, "sigma_at_1m_mm": 1.0}
    truth = []
    for name in cameras:
        c = names.index(name)
        scene = cell_rgbd_scene(cell, c, depth_size_for(cell.cameras[c].image_size))
        depth_config[name] = device_entry(scene.nominal)
        (root / name / "depth").mkdir(parents=True, exist_ok=True)
        for s, cell_set in enumerate(cell.sets):
            capture = cell_set.capture_ms[c]
            if capture is None:
                continue
            path = root / name / "depth" / f"{capture + DEPTH_LAG_MS}.png"
            if not cv2.imwrite(str(path), render_depth(scene, s, rng=np.random.default_rng([cell.seed, 11, c, s]))):
                raise OSError(f"{path}: could not write the image")
        d = scene.depth
        truth.append({"camera": name, "image_size": list(d.image_size), "K": d.K.tolist(), "R": d.R.tolist(),
                      "t": d.t.tolist(), "scale": scene.errors.scale,
                      "nominal": {"R": scene.nominal.R.tolist(), "t": scene.nominal.t.tolist()}})
    config["depth"] = depth_config
    return truth
