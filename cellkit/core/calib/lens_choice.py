"""Does another lens model fit a camera's views much better? The check that needs no corners at the edges.

`cellkit.core.calib.lens_fit.lens_warnings` looks for residuals that grow towards the image edges, which
needs corners there. A wide lens calibrated as radtan with its views in the centre and middle of the
image misfits them too, only less visibly: ros_fisheye_mono (a real ~190 deg fisheye, 24 views) as
radtan gave fx 315.5 against the fisheye model's 289.0 and OpenCV's 290.1, at 0.90 px RMS against
0.41 px, with no corner in the outer zone. So each camera's views are fitted once more in every other
model, all with the same views and no outlier rejection (a wrong model rejects the views it misfits and
looks better for it), and a model whose RMS is well below the camera's own is named in a warning.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.intrinsics import calibrate_intrinsics
from cellkit.core.errors import CalibrationError
from cellkit.core.lens import LENS_MODELS

#: another model must fit with at most this fraction of the camera's own RMS to be named
BETTER_RATIO = 0.75
#: views each comparison fits at most (three fits per camera on every calibration: 4.3 s of 8 s on the
#: six-camera synthetic cell with every view, 2.0 s with 20)
MAX_VIEWS = 20


def compare_lens_models(views: np.ndarray, board: Board, image_size: tuple[int, int], model: str) -> dict[str, float]:
    """Intrinsics RMS of one camera's views in every lens model, without outlier rejection.

    Parameters
    ----------
    views : ndarray, shape (V, P, 2), px; NaN = unseen
    board : Board
    image_size : (int, int)
        (width, height), px.
    model : str
        The camera's own model (fitted too, on the same footing).

    Returns
    -------
    dict of str -> float
        RMS px per model; NaN where that model's fit failed. At most `MAX_VIEWS` views, evenly spread
        over the capture, are fitted.
    """
    views = np.asarray(views, dtype=np.float64)
    usable = np.flatnonzero(np.isfinite(views).all(axis=-1).sum(axis=-1) >= 6)
    if usable.size > MAX_VIEWS:  # evenly over the capture: the comparison needs evidence, not every view
        views = views[usable[np.linspace(0, usable.size - 1, MAX_VIEWS).round().astype(int)]]
    out = {}
    for name in LENS_MODELS:
        try:
            out[name] = float(calibrate_intrinsics(views, board, image_size, outlier_sigma=np.inf, model=name).rms_px)
        except CalibrationError:
            out[name] = float("nan")
    return out


def lens_choice_warnings(names: Sequence[str], models: Sequence[str], comparisons: Sequence[dict],
                         final_rms: Sequence[float] | None = None) -> list[dict]:
    """A ``lens_misfit`` warning for each camera that another model fits with < `BETTER_RATIO` of its RMS.

    Parameters
    ----------
    names, models : sequence of str
        Camera names and their lens models.
    comparisons : sequence of dict
        `compare_lens_models` per camera (an empty dict: not compared, e.g. intrinsics held).
    final_rms : sequence of float, optional
        Each camera's RMS in the calibration itself: where it is below its model's fit in the comparison,
        that fit stopped short (a rational lens fitted without a start can), and the lower one is the
        camera's own.
    """
    out = []
    final_rms = list(final_rms) if final_rms is not None else [float("nan")] * len(names)
    for name, model, rms, final in zip(names, models, comparisons, final_rms):
        own = float(np.nanmin([rms.get(model, float("nan")), final])) if np.isfinite(final) else rms.get(model, float("nan"))
        others = {m: v for m, v in rms.items() if m != model and np.isfinite(v)}
        if not others or not np.isfinite(own) or own <= 0:
            continue
        best = min(others, key=others.get)
        close = [m for m in others if m != best and others[m] < 1.1 * others[best]]
        also = "".join(f"; {m} fits nearly as well ({others[m]:.3f} px)" for m in close)
        if others[best] < BETTER_RATIO * own:
            out.append({"camera": name, "kind": "lens_misfit", "message": (
                f"camera {name}: the {best} lens model fits its views with RMS {others[best]:.3f} px against "
                f"{own:.3f} px for {model} (same views): the {model} model does not follow this lens, "
                f"and its intrinsics and poses are biased even where the RMS looks low; try --lens {best} "
                f"(or lens = \"{best}\" for this camera in cellkit.toml){also}")})
    return out
