"""Bokeh figures shared by the image widgets: an image in pixel coordinates (y down) sent as a JPEG URL."""

from __future__ import annotations

import numpy as np
from bokeh.models import ColumnDataSource
from bokeh.plotting import figure

from cellkit.widgets._images import as_rgb, fit_width, jpeg_data_url, placeholder


def image_figure(width_px: int, height_px: int, display_width: int = 800, title: str = ""):
    """A zoomable figure whose data coordinates are image pixels (x right, y down).

    Returns the figure and the ColumnDataSource of its single ``image_url`` glyph.
    """
    display_height = int(round(display_width * height_px / max(width_px, 1)))
    fig = figure(width=display_width, height=max(display_height, 100), title=title, match_aspect=True,
                 tools="pan,wheel_zoom,box_zoom,reset,tap", active_scroll="wheel_zoom",
                 x_range=(-0.5, width_px - 0.5), y_range=(height_px - 0.5, -0.5))
    fig.toolbar.logo = None
    fig.grid.visible = False
    source = ColumnDataSource(dict(url=[""], x=[-0.5], y=[-0.5], w=[width_px], h=[height_px]))
    fig.image_url(url="url", x="x", y="y", w="w", h="h", anchor="top_left", source=source)
    return fig, source


def show_image(fig, source, image: np.ndarray | None, size: tuple[int, int], max_width: int, error: str = "") -> None:
    """Put ``image`` (full resolution, size (w, h)) into ``fig`` at most ``max_width`` px wide as a JPEG."""
    w, h = size
    if image is None:
        tile = placeholder(min(w, 640), int(min(w, 640) * h / w), "cannot read this image" if error else "no image")
    else:
        tile, _ = fit_width(as_rgb(image), max_width)
    source.data = dict(url=[jpeg_data_url(tile, 85)], x=[-0.5], y=[-0.5], w=[w], h=[h])
    if (fig.x_range.end, fig.y_range.start) != (w - 0.5, h - 0.5):
        fig.x_range.update(start=-0.5, end=w - 0.5)
        fig.y_range.update(start=h - 0.5, end=-0.5)
