"""The lens model of each camera of a session: ``[lens]`` in ``cellkit.toml``, then command-line choices."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cellkit.core.errors import InputError
from cellkit.core.lens import COEFFICIENT_NAMES, DEFAULT_MODEL, LENS_MODELS, n_coefficients
from cellkit.io.calib.session import CONFIG_NAME, Session, read_config


@dataclass(frozen=True)
class LensChoice:
    """The lens model of each camera, what the command line changed, and the factory values to start from.

    Parameters
    ----------
    models : dict of str -> str
        Every camera of the session; radtan where nothing chose.
    factory : dict of str -> (K (3, 3), dist (n,))
        The session's factory values, each in its camera's chosen model: where an option gave a camera
        another model than its factory dist's, the K is kept and the dist starts at zero.
    notes : tuple of str
        One line for each choice the command line made over cellkit.toml, and each factory dist dropped.
    dropped : tuple of str
        The cameras whose factory dist was dropped (their intrinsics cannot be held at factory values).
    """

    models: dict
    factory: dict
    notes: tuple = ()
    dropped: tuple = ()


def choose_lens_models(session: Session, specs: Sequence[str] | None = None) -> LensChoice:
    """Lens model per camera of ``session``: ``[lens]`` of cellkit.toml, then the command line over it.

    Parameters
    ----------
    session : Session
    specs : sequence of str, optional
        Command-line choices, in order: ``MODEL`` for every camera, ``CAM=MODEL`` for one camera; both
        win over cellkit.toml's ``[lens]`` (and say so in the notes).

    Returns
    -------
    LensChoice

    Raises
    ------
    InputError
        An unknown model or camera, naming cellkit.toml or the option; factory values in cellkit.toml
        that are not in the model ``[lens]`` of cellkit.toml gives the camera.
    """
    path = session.root / CONFIG_NAME
    table = read_config(session.root, []).get("lens") or {}
    if not isinstance(table, dict):
        raise InputError(f"{path}: [lens] must be a table of camera = \"{'|'.join(LENS_MODELS)}\"")
    for cam, model in table.items():
        _check(model, cam, session, f"{path}: [lens] {cam}")
    configured = {cam: table.get(cam, DEFAULT_MODEL) for cam in session.cameras}
    models, chooser = dict(configured), {}
    for spec in specs or []:
        cam, _, model = spec.rpartition("=")
        _check(model, cam or None, session, f"--lens {spec}")
        for name in [cam] if cam else session.cameras:
            models[name], chooser[name] = model, spec
    notes = [f"--lens {chooser[cam]}: camera {cam} is a {models[cam]} lens (cellkit.toml's [lens] says {table[cam]})"
             for cam in session.cameras if cam in chooser and cam in table and table[cam] != models[cam]]
    factory, dropped = {}, []
    for cam, (K, dist) in session.factory.items():  # read in cellkit.toml's model; an option may change it
        model = models.get(cam, DEFAULT_MODEL)
        if np.size(dist) == n_coefficients(model):
            factory[cam] = (K, dist)
        elif cam in chooser:
            factory[cam] = (K, np.zeros(n_coefficients(model)))
            dropped.append(cam)
            notes.append(f"--lens {chooser[cam]}: camera {cam}'s factory dist in {CONFIG_NAME} has {np.size(dist)} "
                         f"coefficients, not the {n_coefficients(model)} of a {model} lens "
                         f"({', '.join(COEFFICIENT_NAMES[model])}): its factory K is kept, its dist starts at zero")
        else:
            raise InputError(f"{path}: [factory.{cam}] dist has {np.size(dist)} coefficients, but camera {cam} is a "
                             f"{model} lens, which takes {n_coefficients(model)} ({', '.join(COEFFICIENT_NAMES[model])}); "
                             f"give its factory dist in that model or set [lens] {cam} to the model of the dist")
    return LensChoice(models, factory, tuple(notes), tuple(dropped))


def lens_models(session: Session, specs: Sequence[str] | None = None) -> dict[str, str]:
    """The lens model of every camera of ``session`` (`choose_lens_models`, without its notes)."""
    return choose_lens_models(session, specs).models


def _check(model: object, cam: str | None, session: Session, where: str) -> None:
    if model not in LENS_MODELS:
        raise InputError(f"{where}: unknown lens model {model!r}; choose one of {', '.join(LENS_MODELS)}")
    if cam is not None and cam not in session.cameras:
        raise InputError(f"{where}: no camera {cam!r} in {session.root} (cameras: {', '.join(session.cameras)})")
