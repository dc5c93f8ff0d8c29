"""Zones of a cell: names, keys, and the top-down plan they are drawn on.

The plan is the world seen from above: the "up" direction is taken from the cameras (their image-down
axes point roughly at the floor), snapped to a world axis when one is within 30 degrees, so a z-up lab
frame (Qualisys, the synthetic cell) gives the plan (x, y) and a y-down camera frame (x, -z).
"""

from __future__ import annotations

import unicodedata
from dataclasses import dataclass, field, replace

import numpy as np

from cellkit.core.errors import InputError

MAX_NAME = 40
KEYS = tuple("123456789")  # key n labels the n-th zone


@dataclass(frozen=True)
class Zone:
    """One zone: its name, the cameras that see an operator standing in it, and where it is drawn.

    Parameters
    ----------
    name : str
        The label written in the labels CSV and the key of the zone map.
    cameras : tuple of str
        The zone -> cameras map entry (the views worth using for an operator in this zone).
    plan : tuple of (float, float)
        Polygon on the top-down plan, mm (see `plan_basis`); empty when not drawn.
    images : dict of str -> tuple of (float, float)
        Polygons on camera images, px (x right, y down), by camera; empty when none.
    """

    name: str
    cameras: tuple[str, ...] = ()
    plan: tuple[tuple[float, float], ...] = ()
    images: dict = field(default_factory=dict)

    def with_cameras(self, cameras) -> "Zone":
        """The zone with another camera set (kept in the given order, duplicates dropped)."""
        return replace(self, cameras=tuple(dict.fromkeys(str(c) for c in cameras)))

    def with_polygon(self, surface: str, points) -> "Zone":
        """The zone with its polygon on ``surface`` ("plan" or a camera name) replaced; fewer than three
        points remove it."""
        pts = tuple((float(x), float(y)) for x, y in points) if len(points) >= 3 else ()
        if surface == PLAN:
            return replace(self, plan=pts)
        images = {k: v for k, v in self.images.items() if k != surface}
        if pts:
            images[surface] = pts
        return replace(self, images=images)

    def polygon(self, surface: str) -> tuple:
        """The polygon on ``surface`` ("plan" or a camera name), () when none."""
        return self.plan if surface == PLAN else self.images.get(surface, ())


PLAN = "plan"


def clean_name(text: object, what: str = "zone name") -> str:
    """A zone or annotator name as typed, with runs of white space made one space.

    Refused: empty, longer than 40 characters, control characters, a ``|`` (it joins annotators in an
    export), or a first character ``= + - @`` (spreadsheets run such cells as formulas).

    Raises
    ------
    InputError
        The message says what is wrong with the name.
    """
    name = " ".join(str(text).split())
    if not name:
        raise InputError(f"the {what} is empty")
    if len(name) > MAX_NAME:
        raise InputError(f"the {what} is longer than {MAX_NAME} characters")
    if any(unicodedata.category(ch).startswith("C") for ch in name):
        raise InputError(f"the {what} holds control characters")
    if "|" in name:
        raise InputError(f"the {what} holds a '|'")
    if name[0] in "=+-@":
        raise InputError(f"the {what} starts with {name[0]!r} (spreadsheets would run it as a formula)")
    return name


def zone_order(names) -> list[str]:
    """Zone names in key order: numeric names by value first ("2" before "10"), then the rest as given."""
    names = list(dict.fromkeys(str(n) for n in names))
    numeric = sorted((n for n in names if n.isdigit()), key=int)
    return numeric + [n for n in names if not n.isdigit()]


def zone_for_key(key: str, zones: list[str]) -> str | None:
    """The zone key ``key`` ("1".."9") labels: the ``key``-th of ``zones`` (in `zone_order`, zones named
    "1".."9" get their own key); None for other keys or too few zones."""
    if key not in KEYS:
        return None
    i = int(key) - 1
    return zones[i] if i < len(zones) else None


def key_for_zone(zone: str, zones: list[str]) -> str | None:
    """The key that labels ``zone`` (inverse of `zone_for_key`)."""
    for key in KEYS:
        if zone_for_key(key, zones) == zone:
            return key
    return None


def next_zone_name(existing) -> str:
    """The smallest positive integer not yet a zone name, as text."""
    taken = {str(n) for n in existing}
    i = 1
    while str(i) in taken:
        i += 1
    return str(i)


def plan_basis(R: np.ndarray) -> np.ndarray:
    """Orthonormal axes of the top-down plan from the cameras' rotations.

    Parameters
    ----------
    R : ndarray, shape (C, 3, 3)
        World -> camera rotations (x_cam = R x_world + t).

    Returns
    -------
    ndarray, shape (3, 3)
        Rows: plan x, plan y and up, in world coordinates (right-handed). Up is minus the mean
        image-down axis of the cameras (row 1 of each R), snapped to the nearest world axis when within
        30 degrees.
    """
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    down = R[:, 1, :].mean(axis=0) if len(R) else np.array([0.0, 0.0, -1.0])
    up = -down / (np.linalg.norm(down) or 1.0)
    axis = int(np.argmax(np.abs(up)))
    if abs(up[axis]) >= np.cos(np.radians(30.0)):
        up = np.sign(up[axis]) * np.eye(3)[axis]
    ref = np.eye(3)[0] if abs(up[0]) < 0.9 else np.eye(3)[1]  # plan x: world x, unless x is up
    x = ref - (ref @ up) * up
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(up, x), up])


def to_plan(points: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """World points (..., 3) mm -> plan coordinates (..., 2) mm."""
    return np.asarray(points, dtype=np.float64) @ np.asarray(basis)[:2].T


def camera_wedges(R: np.ndarray, t: np.ndarray, K: np.ndarray, image_size: np.ndarray, basis: np.ndarray,
                  length_mm: float = 1500.0) -> np.ndarray:
    """Each camera's position and horizontal field of view on the plan.

    Parameters
    ----------
    R : ndarray (C, 3, 3)
    t : ndarray (C, 3), mm
    K : ndarray (C, 3, 3)
    image_size : ndarray (C, 2)
        (width, height) px.
    basis : ndarray (3, 3)
        From `plan_basis`.
    length_mm : float
        Length of the wedge's sides on the plan.

    Returns
    -------
    ndarray, shape (C, 4, 2), mm
        Camera centre, end of the left edge ray, end of the optical axis, end of the right edge ray
        (rays through the image's left, centre and right at mid height, lens distortion ignored).
    """
    R, t, K = (np.asarray(a, dtype=np.float64) for a in (R, t, K))
    size = np.asarray(image_size, dtype=np.float64).reshape(-1, 2)
    out = np.zeros((len(R), 4, 2))
    for c in range(len(R)):
        center = -R[c].T @ t[c]
        w, h = size[c]
        pix = np.array([[0.0, (h - 1) / 2, 1.0], [K[c, 0, 2], K[c, 1, 2], 1.0], [w - 1.0, (h - 1) / 2, 1.0]])
        rays = (R[c].T @ np.linalg.solve(K[c], pix.T)).T
        flat = rays @ basis[:2].T
        norm = np.linalg.norm(flat, axis=1, keepdims=True)
        flat = np.where(norm > 1e-9, flat / np.where(norm > 1e-9, norm, 1.0), 0.0)
        p0 = to_plan(center, basis)
        out[c, 0] = p0
        out[c, 1:] = p0 + length_mm * flat
    return out


def polygon_centroid(polygon: np.ndarray) -> np.ndarray:
    """Area centroid of a simple polygon (n, 2); the vertex mean when its area is ~0."""
    p = np.asarray(polygon, dtype=np.float64).reshape(-1, 2)
    if len(p) == 0:
        return np.array([np.nan, np.nan])
    x, y = p[:, 0], p[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = cross.sum() / 2
    if abs(area) < 1e-9 * max(1.0, float(np.ptp(p, axis=0).prod())):
        return p.mean(axis=0)
    return np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6 * area)


def contains(polygon: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Which points (M, 2) lie inside polygon (n, 2) (even-odd rule; points on an edge may go either way)."""
    poly = np.asarray(polygon, dtype=np.float64).reshape(-1, 2)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    inside = np.zeros(len(pts), dtype=bool)
    if len(poly) < 3:
        return inside
    x, y = pts[:, 0], pts[:, 1]
    for (xa, ya), (xb, yb) in zip(poly, np.roll(poly, -1, axis=0)):
        crosses = (ya > y) != (yb > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xi = xa + (y - ya) * (xb - xa) / (yb - ya)
        inside ^= crosses & (x < xi)
    return inside
