"""``[factory.<camera>]`` of ``cellkit.toml``: factory intrinsics, read in each camera's lens model."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cellkit.core.errors import InputError
from cellkit.core.lens import COEFFICIENT_NAMES, DEFAULT_MODEL, LENS_MODELS, n_coefficients


def factory_from(config: dict, path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Factory (K, dist) per camera from a parsed ``cellkit.toml``.

    ``dist`` is read in the camera's lens model of ``[lens]`` (default radtan): radtan takes 5
    coefficients (k1, k2, p1, p2, k3) or OpenCV's 4 (k3 = 0), rational 8 (k1, k2, p1, p2, k3, k4, k5,
    k6), fisheye 4 (k1..k4). Padding or cutting another count would silently change the lens.

    Parameters
    ----------
    config : dict
        The parsed file (`cellkit.io.calib.session.read_config`).
    path : Path
        The file, for messages.

    Returns
    -------
    dict of str -> (ndarray (3, 3), ndarray (n,))
        K in px; dist in the camera's model (5 for radtan, 8 rational, 4 fisheye).

    Raises
    ------
    InputError
        Naming the file and the camera: K not 3 x 3, a coefficient count that is not the model's,
        an unknown model, NaN or inf.
    """
    lens = config.get("lens") if isinstance(config.get("lens"), dict) else {}
    factory = {}
    for cam, entry in (config.get("factory") or {}).items():
        where = f"{path}: [factory.{cam}]"
        try:
            K = np.asarray(entry["K"], dtype=np.float64).reshape(3, 3)
            dist = np.asarray(entry.get("dist", []), dtype=np.float64).ravel()
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{where} needs K (3x3) and dist ({exc})") from None
        model = lens.get(cam, DEFAULT_MODEL)
        if model not in LENS_MODELS:
            raise InputError(f"{path}: [lens] {cam}: unknown lens model {model!r}; choose one of {', '.join(LENS_MODELS)}")
        if model == "radtan" and dist.size == 4:
            dist = np.append(dist, 0.0)  # OpenCV's 4-coefficient form: k3 = 0
        n = n_coefficients(model)
        if dist.size != n:
            fits = [m for m in LENS_MODELS if n_coefficients(m) == dist.size]
            hint = f"; if it is a {fits[0]} lens, set [lens] {cam} = \"{fits[0]}\"" if fits else ""
            raise InputError(f"{where} dist has {dist.size} coefficients, but camera {cam} has the {model} lens "
                             f"model, which takes {n} ({', '.join(COEFFICIENT_NAMES[model])}){hint}")
        if not (np.isfinite(K).all() and np.isfinite(dist).all()):
            raise InputError(f"{where} contains NaN or inf")
        factory[cam] = (K, dist)
    return factory
