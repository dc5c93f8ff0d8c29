"""The lens model of each camera of a session: ``[lens]`` in ``cellkit.toml``, then command-line choices."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cellkit.core.errors import InputError
from cellkit.core.lens import COEFFICIENT_NAMES, DEFAULT_MODEL, LENS_MODELS, n_coefficients
from cellkit.io.calib.session import CONFIG_NAME, Session, read_config


def lens_models(session: Session, specs: Sequence[str] | None = None) -> dict[str, str]:
    """Lens model per camera of ``session``.

    Parameters
    ----------
    session : Session
    specs : sequence of str, optional
        Command-line choices, in order: ``MODEL`` for every camera that ``[lens]`` of cellkit.toml does
        not name, ``CAM=MODEL`` for one camera (over cellkit.toml).

    Returns
    -------
    dict of str -> str
        Every camera of the session; radtan where nothing chose.

    Raises
    ------
    InputError
        An unknown model or camera, naming cellkit.toml or the option; a camera whose factory values
        in cellkit.toml are not in the model an option gives it.
    """
    path = session.root / CONFIG_NAME
    table = read_config(session.root, []).get("lens") or {}
    if not isinstance(table, dict):
        raise InputError(f"{path}: [lens] must be a table of camera = \"{'|'.join(LENS_MODELS)}\"")
    choices, default, chooser = {}, None, {}
    for cam, model in table.items():
        _check(model, cam, session, f"{path}: [lens] {cam}")
        choices[cam] = model
    for spec in specs or []:
        cam, _, model = spec.rpartition("=")
        _check(model, cam or None, session, f"--lens {spec}")
        if cam:
            choices[cam], chooser[cam] = model, spec
        else:
            default, chooser[None] = model, spec
    models = {cam: choices.get(cam, default or DEFAULT_MODEL) for cam in session.cameras}
    for cam, (_, dist) in session.factory.items():  # read in cellkit.toml's model; an option may change it
        model = models.get(cam, DEFAULT_MODEL)
        if cam in models and np.size(dist) != n_coefficients(model):
            spec = chooser.get(cam, chooser.get(None))
            raise InputError(f"{path}: [factory.{cam}] dist has {np.size(dist)} coefficients, but --lens {spec} "
                             f"makes camera {cam} a {model} lens, which takes {n_coefficients(model)} "
                             f"({', '.join(COEFFICIENT_NAMES[model])}); set [lens] {cam} = \"{model}\" in "
                             f"{CONFIG_NAME} and give its factory dist in that model")
    return models


def _check(model: object, cam: str | None, session: Session, where: str) -> None:
    if model not in LENS_MODELS:
        raise InputError(f"{where}: unknown lens model {model!r}; choose one of {', '.join(LENS_MODELS)}")
    if cam is not None and cam not in session.cameras:
        raise InputError(f"{where}: no camera {cam!r} in {session.root} (cameras: {', '.join(session.cameras)})")
