"""Where a board may be: saddle points (X-junctions; `saddle_peaks` feeds cellkit's grid detector), clusters of
them on an image pyramid, and crops around them.

The ROI passes of `cellkit.core.calib.detection.detect` run the classic or SB detector on these crops instead of the
whole frame, resampled so squares are about 11 px wide: small distant boards survive (a plain downscale
loses them) and the detectors see a few thousand pixels instead of a megapixel.
"""

from __future__ import annotations

import cv2
import numpy as np

TARGET_SPACING_PX = 11.0  # square size a crop is resampled to
CORE_BOX_MAX_SCALE = 1
# SB (~15-40 ms a crop) is tried only on clusters at least this even: on rendered cells every board SB found
# (and only classic missed) scored <= 0.36, while half of all best clusters, texture, score more
SB_MAX_UNEVENNESS = 0.4
_PEAK_KERNEL = np.ones((5, 5), np.uint8)
_FINE_PEAK_KERNEL = np.ones((3, 3), np.uint8)  # `saddle_peaks`, for the grid detector


def saddle_response(gray: np.ndarray) -> np.ndarray:
    """Saddle strength (H, W) float32: minus the Hessian determinant of the lightly blurred image (> 0 at an
    X-junction)."""
    blurred = cv2.GaussianBlur(gray, (0, 0), 1.2)
    ixx = cv2.Sobel(blurred, cv2.CV_16S, 2, 0, ksize=3)
    iyy = cv2.Sobel(blurred, cv2.CV_16S, 0, 2, ksize=3)
    ixy = cv2.Sobel(blurred, cv2.CV_16S, 1, 1, ksize=3)
    return cv2.subtract(cv2.multiply(ixy, ixy, dtype=cv2.CV_32F), cv2.multiply(ixx, iyy, dtype=cv2.CV_32F))


def saddle_peak_mask(s: np.ndarray, kernel: np.ndarray, fraction: float) -> np.ndarray:
    """Local maxima of a saddle response ``s`` (H, W) over ``kernel`` that reach ``fraction`` of a strong
    response (the top 1 / 5000 of a sample): (H, W) uint8, 255 at a peak. A relative threshold, because board
    X-junctions are among the strongest saddles in most scenes."""
    sample = s[::3, ::3].ravel()
    k = max(sample.size - max(sample.size // 5000, 1), 0)
    strong = float(np.partition(sample, k)[k]) if sample.size else 0.0
    return cv2.compare(s, cv2.dilate(s, kernel), cv2.CMP_GE) & cv2.compare(s, max(fraction * strong, 1e-6), cv2.CMP_GT)


def saddle_points(gray: np.ndarray) -> np.ndarray:
    """Integer (x, y) of strong saddle points (negative Hessian determinant maxima), shape (n, 2)."""
    pts = cv2.findNonZero(saddle_peak_mask(saddle_response(gray), _PEAK_KERNEL, 0.05))
    return np.zeros((0, 2), np.int64) if pts is None else pts.reshape(-1, 2).astype(np.int64)


def saddle_peaks(gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Saddle maxima of an image, strongest first.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8

    Returns
    -------
    points : ndarray, shape (n, 2), float64
        Sub-pixel (x, y) of each peak, pixels (a parabola through it and its 4 neighbours); none on the
        outermost pixel rows and columns.
    strength : ndarray, shape (n,), float32
        The saddle response there (`saddle_response`, grey levels^2 per pixel^4).
    """
    s = saddle_response(gray)
    # 3 x 3 maxima (`saddle_points`' 5 x 5 merges the corners of squares a few pixels wide)
    peak = saddle_peak_mask(s, _FINE_PEAK_KERNEL, 0.08)
    peak[0, :] = peak[-1, :] = peak[:, 0] = peak[:, -1] = 0
    found = cv2.findNonZero(peak)
    if found is None:
        return np.zeros((0, 2)), np.zeros(0)
    xy = found.reshape(-1, 2)
    x, y = xy[:, 0], xy[:, 1]
    c, l, r, u, d = s[y, x], s[y, x - 1], s[y, x + 1], s[y - 1, x], s[y + 1, x]
    # a parabola through each peak and its neighbours gives the sub-pixel offset
    with np.errstate(divide="ignore", invalid="ignore"):
        dx = np.nan_to_num(0.5 * (l - r) / (l - 2 * c + r))
        dy = np.nan_to_num(0.5 * (u - d) / (u - 2 * c + d))
    pts = np.column_stack([x + np.clip(dx, -0.5, 0.5), y + np.clip(dy, -0.5, 0.5)])
    order = np.argsort(-c)
    return pts[order], c[order]


def candidate_boxes(gray: np.ndarray, n_points: int, max_boxes: int = 5) -> list[tuple[float, ...]]:
    """Regions dense in regularly spaced saddle points, most board-like first.

    Returns (x0, y0, x1, y1, spacing_estimate, unevenness): pixels at full resolution, and the relative
    spread of the nearest-neighbour distances (0 = a perfect grid). Each pyramid level contributes its
    densest clusters; they are ranked by how even the nearest-neighbour distances are (a grid is even,
    text and texture are not).
    """
    scored = []
    level_img, scale, cell = gray, 1.0, 32
    while min(level_img.shape) >= 3 * cell:
        pts = saddle_points(level_img)
        if len(pts) >= n_points // 2:
            h, w = level_img.shape
            counts = np.zeros((h // cell + 1, w // cell + 1), np.float32)
            np.add.at(counts, (pts[:, 1] // cell, pts[:, 0] // cell), 1)
            density = cv2.boxFilter(counts, -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
            for _ in range(3):
                r, c = np.unravel_index(np.argmax(density), density.shape)
                if density[r, c] < 0.5 * n_points:
                    break
                density[max(r - 3, 0):r + 4, max(c - 3, 0):c + 4] = 0
                near = (np.abs(pts[:, 0] // cell - c) <= 2) & (np.abs(pts[:, 1] // cell - r) <= 2)
                if near.sum() > 6 * n_points:  # far too many saddles for one board: texture
                    continue
                if scale <= CORE_BOX_MAX_SCALE:
                    # at full resolution the box is the 3 x 3 cells that peaked: texture around a small board
                    # would otherwise triple the crop, and the detector's time on it (big boards are boxed
                    # whole on the coarser levels)
                    near = (np.abs(pts[:, 0] // cell - c) <= 1) & (np.abs(pts[:, 1] // cell - r) <= 1)
                (x0, y0), (x1, y1) = pts[near].min(axis=0), pts[near].max(axis=0)
                spacing, unevenness = _nearest_neighbour_spacing(pts[near])
                # pyrDown centres level pixel x on full-resolution pixel x * scale
                box = (x0 * scale, y0 * scale, x1 * scale, y1 * scale, max(spacing * scale, 2.0), unevenness)
                scored.append((unevenness, scale, box))
        level_img, scale = cv2.pyrDown(level_img), scale * 2
    # each level's most even cluster first: a big board shows only on the coarse levels, where small texture
    # clusters of the finer levels can be more even than it
    scored.sort(key=lambda item: item[0])
    level_best = [item for k, item in enumerate(scored) if all(other[1] != item[1] for other in scored[:k])]
    boxes: list[tuple[float, ...]] = []
    for _, _, box in level_best + [item for item in scored if item not in level_best]:
        if not any(_inside(box, b) for b in boxes):
            boxes.append(box)
    return boxes[:max_boxes]


def looks_like_board(box: tuple[float, ...]) -> bool:
    """Whether a candidate box's saddles are even enough to be worth SB's time (see `SB_MAX_UNEVENNESS`)."""
    return box[5] <= SB_MAX_UNEVENNESS


def _nearest_neighbour_spacing(pts: np.ndarray) -> tuple[float, float]:
    """Median nearest-neighbour distance (the board's smaller corner spacing) and its relative spread."""
    d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1).astype(np.float64)
    np.fill_diagonal(d, np.inf)
    nn = d.min(axis=1)
    median = float(np.median(nn))
    q25, q75 = np.percentile(nn, [25, 75])
    return median, float((q75 - q25) / max(median, 1e-9))


def _inside(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    """Whether box a is box b again (another level found the same cluster): centre inside, similar size."""
    cx, cy = (a[0] + a[2]) / 2, (a[1] + a[3]) / 2
    area_a = max((a[2] - a[0]) * (a[3] - a[1]), 1.0)
    area_b = max((b[2] - b[0]) * (b[3] - b[1]), 1.0)
    return b[0] <= cx <= b[2] and b[1] <= cy <= b[3] and 0.4 < area_a / area_b < 2.5


def crop_for(gray: np.ndarray, box: tuple[float, ...],
              target: float = TARGET_SPACING_PX) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """The box plus a margin for the outer squares, resampled so squares are about ``target`` px wide."""
    h, w = gray.shape
    x0, y0, x1, y1, spacing = box[:5]
    margin = 2.5 * spacing + 8
    cx0, cy0 = int(max(x0 - margin, 0)), int(max(y0 - margin, 0))
    cx1, cy1 = int(min(x1 + margin + 1, w)), int(min(y1 + margin + 1, h))
    crop = gray[cy0:cy1, cx0:cx1]
    s = float(np.clip(target / spacing, 0.25, 3.0))
    if abs(s - 1.0) > 0.15:
        crop = cv2.resize(crop, None, fx=s, fy=s, interpolation=cv2.INTER_CUBIC if s > 1 else cv2.INTER_AREA)
    return crop, (cx0, cy0, cx1, cy1)


def uncrop(found: np.ndarray, crop: np.ndarray, window: tuple[int, int, int, int]) -> np.ndarray:
    """Map (n, 2) pixel positions in a (resampled) crop back to the full image; ``window`` = (x0, y0, x1, y1)."""
    cx0, cy0, cx1, cy1 = window
    sx, sy = crop.shape[1] / (cx1 - cx0), crop.shape[0] / (cy1 - cy0)
    return np.column_stack([(found[:, 0] + 0.5) / sx - 0.5 + cx0, (found[:, 1] + 0.5) / sy - 0.5 + cy0])
