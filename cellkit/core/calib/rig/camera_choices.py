"""What each camera of a rig gets: its lens model, whether its intrinsics are held, its factory values."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from cellkit.core.errors import CalibrationError
from cellkit.core.lens import DEFAULT_MODEL, require_coefficients, require_model


def camera_models(names: Sequence[str], lens: str | Mapping[str, str] = DEFAULT_MODEL) -> tuple[str, ...]:
    """The lens model of each camera: ``lens`` is one model for all, or {camera: model} (radtan elsewhere).

    A `CalibrationError` names an unknown model or a camera that is not in ``names``.
    """
    if isinstance(lens, str):
        return tuple(require_model(lens, "--lens") for _ in names)
    unknown = sorted(set(lens) - set(names))
    if unknown:
        raise CalibrationError(f"lens models given for unknown camera(s) {', '.join(unknown)} (cameras: {', '.join(names)})")
    return tuple(require_model(lens.get(n, DEFAULT_MODEL), f"camera '{n}'") for n in names)


def held_cameras(names: Sequence[str], factory: dict, fix_intrinsics) -> np.ndarray:
    """Which cameras keep their factory intrinsics: never one without factory values (it is calibrated)."""
    if isinstance(fix_intrinsics, (bool, np.bool_)):
        return np.array([bool(fix_intrinsics) and n in factory for n in names])
    wanted = set(fix_intrinsics)
    missing = sorted(n for n in wanted if n not in factory)
    if missing:
        raise CalibrationError(f"fix_intrinsics names camera(s) without factory values: {', '.join(missing)}")
    return np.array([n in wanted for n in names])


def factory_in_models(factory: dict, names, models) -> dict:
    """Factory (K, dist) of each camera, checked against its model: a `CalibrationError` names a camera
    whose coefficients are not its model's count (padding or cutting them would change the lens)."""
    out = {}
    for name, model in zip(names, models):
        if name in factory:
            K, dist = factory[name]
            out[name] = (K, require_coefficients(dist, model, f"factory values of camera '{name}'"))
    return out
