"""Small image helpers for the widgets: resize to display size, draw corners, encode JPEG data URLs."""

from __future__ import annotations

import base64

import cv2
import numpy as np

GREEN = (40, 200, 60)
RED = (230, 40, 40)
AMBER = (250, 170, 0)
BLUE = (40, 120, 250)


def as_rgb(image: np.ndarray) -> np.ndarray:
    """8-bit RGB (H, W, 3) from grey (H, W), RGB or RGBA."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(float(np.nanmax(image)), 1.0))
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_RGBA2RGB)
    return image


def fit_width(image: np.ndarray, width: int) -> tuple[np.ndarray, float]:
    """Resize so the width is at most ``width`` px; returns the image and the scale applied."""
    h, w = image.shape[:2]
    if w <= width:
        return image, 1.0
    scale = width / w
    size = (int(width), max(1, int(round(h * scale))))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA), scale


def draw_corners(image: np.ndarray, corners: np.ndarray, scale: float, color=GREEN, radius: int = 2) -> np.ndarray:
    """A copy of ``image`` with finite corners (n, 2, full-resolution px) drawn as dots joined in order."""
    out = image.copy()
    pts = np.asarray(corners, dtype=np.float64) * scale
    ok = np.isfinite(pts).all(axis=1)
    if ok.sum() >= 2:
        poly = np.round(pts[ok]).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [poly], False, color, 1, cv2.LINE_AA)
    for x, y in pts[ok]:
        cv2.circle(out, (int(round(x)), int(round(y))), radius, color, -1, cv2.LINE_AA)
    return out


def frame_border(image: np.ndarray, color, width: int = 4) -> np.ndarray:
    """A copy with a coloured border (status at a glance)."""
    out = image.copy()
    out[:width], out[-width:], out[:, :width], out[:, -width:] = color, color, color, color
    return out


def placeholder(width: int, height: int, text: str, color=RED) -> np.ndarray:
    """A dark RGB tile saying ``text`` (for views that could not be loaded)."""
    tile = np.full((max(height, 20), max(width, 20), 3), 40, np.uint8)
    cv2.putText(tile, text[:28], (6, tile.shape[0] // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, 1, cv2.LINE_AA)
    return frame_border(tile, color)


def jpeg_bytes(image: np.ndarray, quality: int = 80) -> bytes:
    """JPEG encoding of an RGB image."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(as_rgb(image), cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def data_url(data: bytes, mime: str = "image/jpeg") -> str:
    """``data:<mime>;base64,...`` of encoded bytes, for <img src> and bokeh ``image_url``."""
    return f"data:{mime};base64," + base64.b64encode(data).decode("ascii")


def jpeg_data_url(image: np.ndarray, quality: int = 80) -> str:
    """``data:image/jpeg;base64,...`` of an RGB image."""
    return data_url(jpeg_bytes(image, quality))


def png_data_url(image: np.ndarray) -> str:
    """``data:image/png;base64,...`` of an RGB or RGBA image (lossless: for cells of flat colour)."""
    image = np.ascontiguousarray(image)
    code = cv2.COLOR_RGBA2BGRA if image.ndim == 3 and image.shape[2] == 4 else cv2.COLOR_RGB2BGR
    ok, buf = cv2.imencode(".png", cv2.cvtColor(image, code))
    if not ok:
        raise ValueError("PNG encoding failed")
    return data_url(buf.tobytes(), "image/png")
