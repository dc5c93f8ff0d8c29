"""Skeletons drawn on a view's tile with OpenCV: the operator's joints coloured by confidence, others grey."""

from __future__ import annotations

import cv2
import numpy as np

from cellkit.widgets._images import as_rgb

OTHERS = (150, 150, 150)
CANVAS = 34  # grey level of the empty canvas of a camera without pictures
_STOPS = np.array([[230.0, 40.0, 40.0], [250.0, 200.0, 0.0], [40.0, 210.0, 70.0]])  # confidence 0, 0.5, 1


def _ramp(confidence: float) -> tuple[int, int, int]:
    c = float(np.clip(confidence, 0.0, 1.0)) * 2.0
    i = min(int(c), 1)
    rgb = _STOPS[i] + (c - i) * (_STOPS[i + 1] - _STOPS[i])
    return tuple(int(round(v)) for v in rgb)


_LUT = [_ramp(i / 100.0) for i in range(101)]


def confidence_color(confidence: float) -> tuple[int, int, int]:
    """RGB of a joint confidence: red (0) -> yellow (0.5) -> green (1), in steps of 0.01."""
    c = confidence if confidence == confidence else 0.0  # NaN counts as 0
    return _LUT[int(round(min(max(c, 0.0), 1.0) * 100))]


def canvas(size: tuple[int, int], width: int) -> np.ndarray:
    """An empty dark tile ``width`` px wide with the aspect of an image of ``size`` (w, h)."""
    w, h = size
    height = max(1, int(round(width * h / max(w, 1))))
    tile = np.full((height, int(width), 3), CANVAS, np.uint8)
    tile[[0, -1]] = tile[:, [0, -1]] = 70
    return tile


def base_tile(image: np.ndarray | None, size: tuple[int, int], width: int) -> tuple[np.ndarray, float]:
    """The tile to draw on and the scale from image px: the picture resized to ``width``, or an empty canvas."""
    if image is None:
        return canvas(size, width), width / max(size[0], 1)
    rgb = as_rgb(image)
    h, w = rgb.shape[:2]
    width = int(width)
    height = max(1, int(round(h * width / w)))
    if w > 2 * width:  # bilinear to twice the size, then 2 x 2 area averaging: close to INTER_AREA, far faster
        rgb = cv2.resize(rgb, (2 * width, 2 * height), interpolation=cv2.INTER_LINEAR)
    tile = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA if w > width else cv2.INTER_LINEAR)
    return tile, width / w


def _pixels(skeleton: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    pts = np.asarray(skeleton, dtype=float)[:, :2] * scale
    ok = np.isfinite(pts).all(axis=1) & (np.asarray(skeleton, dtype=float)[:, 2] > 0)
    return np.round(np.where(ok[:, None], pts, 0.0)).astype(np.int32), ok


def joint_radius(tile_width: int) -> int:
    """Joint dot radius for a tile of this width (px)."""
    return max(2, int(round(tile_width / 110)))


def draw_people(tile: np.ndarray, operator: np.ndarray | None, others, bones, scale: float) -> np.ndarray:
    """Draw the other people grey and thin, then the operator: bones in the colour of the weaker joint's
    confidence, joints as dots in their own confidence colour. Missing joints are not drawn.

    Parameters
    ----------
    tile : ndarray (h, w, 3) uint8, drawn on in place and returned
    operator : ndarray (J, 3) or None
        Image px and confidence; (NaN, NaN, 0) = missing.
    others : iterable of ndarray (J', 3)
    bones : sequence of (int, int)
    scale : float
        Tile px per image px.
    """
    radius = joint_radius(tile.shape[1])
    for person in others:
        pts, ok = _pixels(person, scale)
        for a, b in bones:
            if a < len(ok) and b < len(ok) and ok[a] and ok[b]:
                cv2.line(tile, tuple(pts[a]), tuple(pts[b]), OTHERS, 1, cv2.LINE_AA)
        for p in pts[ok]:
            cv2.circle(tile, tuple(p), max(1, radius - 1), OTHERS, -1, cv2.LINE_AA)
    if operator is None:
        return tile
    pts, ok = _pixels(operator, scale)
    conf = np.asarray(operator, dtype=float)[:, 2]
    for a, b in bones:
        if ok[a] and ok[b]:
            cv2.line(tile, tuple(pts[a]), tuple(pts[b]), confidence_color(min(conf[a], conf[b])), 2, cv2.LINE_AA)
    for j in np.flatnonzero(ok):
        cv2.circle(tile, tuple(pts[j]), radius, confidence_color(conf[j]), -1, cv2.LINE_AA)
    return tile
