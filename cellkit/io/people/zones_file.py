"""Zones on disk: ``SESSION/zones.json`` (the zone -> cameras map, as `read_zone_map` reads it) and
``SESSION/zone_polygons.json`` beside it (where each zone is drawn: on the plan, mm, and on camera images, px).

The map stays exactly the file ``cellkit views`` and the seed's tools read; the polygons live in their own
file (``"format": "cellkit.zone_polygons/1"``) so that no reader of the map meets an unknown key::

    {"format": "cellkit.zone_polygons/1", "units": {"plan": "mm", "images": "px"},
     "plan_axes": [[x...], [y...], [up...]],                   # plan x, y, up in world coordinates
     "zones": {"1": {"plan": [[x, y], ...], "images": {"cam4": [[x, y], ...]}}, ...}}

Both are written atomically (a temporary file moved over the old one).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cellkit.core.errors import InputError
from cellkit.core.people.labeling.zones import Zone
from cellkit.io.writing import replacing
from cellkit.io.people.keypoints import read_zone_map
from cellkit.io.paths import refuse_outside

ZONE_MAP = "zones.json"
POLYGONS = "zone_polygons.json"
POLYGONS_FORMAT = "cellkit.zone_polygons/1"


def read_zones(root: str | Path) -> tuple[list[Zone], list[str]]:
    """The zones of session ``root`` from its zone map and polygon file (each optional).

    Returns
    -------
    zones : list of Zone
        In the map's order, then zones only the polygon file names.
    problems : list of str
        Files that could not be used (unreadable, malformed, a link out of the session), one line each.
    """
    root = Path(root)
    problems: list[str] = []
    zone_map: dict = {}
    map_path = root / ZONE_MAP
    refusal = refuse_outside(map_path, root)
    if refusal:
        problems.append(refusal)
    elif map_path.exists() and not _empty_object(map_path):  # {} after every zone was deleted
        try:
            zone_map = read_zone_map(map_path)
        except InputError as exc:
            problems.append(str(exc))
    shapes: dict = {}
    poly_path = root / POLYGONS
    refusal = refuse_outside(poly_path, root)
    if refusal:
        problems.append(refusal)
    elif poly_path.exists():
        try:
            shapes = _read_polygons(poly_path)
        except InputError as exc:
            problems.append(str(exc))
    names = list(zone_map) + [n for n in shapes if n not in zone_map]
    zones = []
    for name in names:
        plan, images = shapes.get(name, ((), {}))
        zones.append(Zone(name, tuple(zone_map.get(name, ())), plan, images))
    return zones, problems


def _empty_object(path: Path) -> bool:
    try:
        return json.loads(path.read_text()) == {}
    except (OSError, ValueError):
        return False


def _points(value, where: str, path: Path) -> tuple:
    arr = np.asarray(value, dtype=np.float64)
    if arr.size == 0:
        return ()
    if arr.ndim != 2 or arr.shape[1] != 2 or not np.isfinite(arr).all():
        raise InputError(f"{path}: {where} must be a list of finite [x, y] points")
    return tuple((float(x), float(y)) for x, y in arr)


def _read_polygons(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read zone polygons ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: zone polygons are not valid JSON ({exc.msg})") from None
    if not isinstance(doc, dict) or doc.get("format") != POLYGONS_FORMAT or not isinstance(doc.get("zones"), dict):
        raise InputError(f"{path}: not a {POLYGONS_FORMAT} file")
    out = {}
    try:
        for name, entry in doc["zones"].items():
            images = {str(cam): _points(pts, f"zones.{name}.images.{cam}", path)
                      for cam, pts in (entry.get("images") or {}).items()}
            out[str(name)] = (_points(entry.get("plan") or [], f"zones.{name}.plan", path),
                              {k: v for k, v in images.items() if v})
    except (AttributeError, TypeError, ValueError):
        raise InputError(f"{path}: zone entries must be objects with 'plan' and 'images'") from None
    return out


def write_zones(root: str | Path, zones: list[Zone], plan_axes: np.ndarray | None = None) -> list[Path]:
    """Write ``zones.json`` (zone -> cameras) and ``zone_polygons.json`` into session ``root``.

    Parameters
    ----------
    zones : list of Zone
    plan_axes : ndarray (3, 3), optional
        The plan's axes (`cellkit.core.people.labeling.zones.plan_basis`), recorded so the polygons can be read
        back into world coordinates.

    Returns
    -------
    list of Path
        The files written.
    """
    root = Path(root)
    for name in (ZONE_MAP, POLYGONS):
        refusal = refuse_outside(root / name, root)
        if refusal:
            raise InputError(refusal.replace("not read", "not written"))
    zone_map = {z.name: list(z.cameras) for z in zones}
    doc = {"format": POLYGONS_FORMAT, "units": {"plan": "mm", "images": "px"},
           "plan_axes": None if plan_axes is None else np.round(np.asarray(plan_axes), 9).tolist(),
           "zones": {z.name: {"plan": [[round(x, 2), round(y, 2)] for x, y in z.plan],
                              "images": {cam: [[round(x, 2), round(y, 2)] for x, y in pts]
                                         for cam, pts in z.images.items()}} for z in zones}}
    written = []
    for name, content in ((ZONE_MAP, json.dumps(zone_map, indent=1)), (POLYGONS, json.dumps(doc, indent=1))):
        with replacing(root / name) as tmp:
            tmp.write_text(content + "\n")
        written.append(root / name)
    return written
