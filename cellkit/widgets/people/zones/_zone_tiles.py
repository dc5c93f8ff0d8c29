"""Tiles of one camera at one frame for the zone widgets: the image (or an empty canvas) with the
skeletons drawn on it and the zones' image polygons outlined."""

from __future__ import annotations

import cv2
import numpy as np

from cellkit.core.people.operator import select_operator
from cellkit.widgets._images import as_rgb, fit_width

CANVAS = (34, 38, 46)
OPERATOR = (255, 190, 40)
OTHERS = (150, 150, 150)
ZONE_COLORS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
               (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))


def zone_color(index: int) -> tuple[int, int, int]:
    """RGB colour of the zone at ``index`` (the same in tiles, plan and matrix)."""
    return ZONE_COLORS[index % len(ZONE_COLORS)]


def zone_hex(index: int) -> str:
    """`zone_color` as ``#rrggbb``."""
    return "#%02x%02x%02x" % zone_color(index)


def view_tile(image: np.ndarray | None, size: tuple[int, int], width: int, people: np.ndarray, bones,
              polygons: list[tuple[int, tuple]] = (), min_confidence: float = 0.1, note: str = "") -> np.ndarray:
    """One RGB tile ``width`` px wide.

    Parameters
    ----------
    image : ndarray or None
        Full-resolution RGB image; None draws on an empty canvas of the camera's ``size`` (w, h).
    people : ndarray (n, J, 3)
        Everyone detected, px; the largest skeleton (the operator) is drawn in colour, the others grey.
    bones : sequence of (int, int)
    polygons : list of (zone index, ((x, y), ...))
        Zone outlines on this camera's image, px.
    note : str
        A line written in the corner (e.g. why the image is missing).
    """
    w, h = size
    if image is None:
        scale = width / max(w, 1)
        tile = np.empty((max(1, int(round(h * scale))), int(width), 3), np.uint8)
        tile[:] = CANVAS
    else:
        tile, scale = fit_width(as_rgb(image), width)
        tile = np.ascontiguousarray(tile)
        if image.shape[1] != w:  # the image, not the calibration, says how big it is
            scale = tile.shape[1] / image.shape[1]
    for index, points in polygons:
        pts = np.round(np.asarray(points, dtype=np.float64) * scale).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(tile, [pts], True, zone_color(index), 2, cv2.LINE_AA)
    people = np.asarray(people, dtype=np.float64)
    if people.size:
        op = select_operator(people)
        for i in np.argsort([i == op for i in range(len(people))], kind="stable"):  # the operator on top
            _skeleton(tile, people[i], bones, scale, OPERATOR if i == op else OTHERS, min_confidence,
                      3 if i == op else 1)
    if note:
        cv2.putText(tile, note[:40], (6, tile.shape[0] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (230, 120, 120), 1,
                    cv2.LINE_AA)
    return tile


def _skeleton(tile, person, bones, scale, color, min_confidence, thickness) -> None:
    ok = (person[:, 2] > min_confidence) & np.isfinite(person[:, :2]).all(axis=1)
    xy = np.where(ok[:, None], person[:, :2] * scale, 0).round().astype(np.int32)
    for a, b in bones:
        if a < len(ok) and b < len(ok) and ok[a] and ok[b]:
            cv2.line(tile, tuple(int(v) for v in xy[a]), tuple(int(v) for v in xy[b]), color, thickness, cv2.LINE_AA)
    for j in np.flatnonzero(ok):
        cv2.circle(tile, tuple(int(v) for v in xy[j]), thickness + 1, color, -1, cv2.LINE_AA)
