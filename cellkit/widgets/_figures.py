"""Bokeh figures shared by the image widgets: an image in pixel coordinates (y down) sent as a JPEG URL,
and `on_document`, which every change to raw bokeh models of a served page goes through."""

from __future__ import annotations

import functools

import numpy as np
from bokeh.models import BoxZoomTool, ColumnDataSource, PanTool, ResetTool, TapTool, WheelZoomTool
from bokeh.plotting import figure

from cellkit.widgets._images import as_rgb, fit_width, jpeg_data_url, placeholder


def on_document(draw):
    """Decorate a Viewer method that changes raw bokeh models (those of ``self._fig``) so that it runs where
    bokeh allows it.

    Outside a served page (a notebook, a test) it runs at once. On a served page it runs in the document's
    next-tick callback, which holds the document lock, whether a worker thread or a Panel callback that runs
    unlocked asked for it (a click that arrives while a text box's change is still pending is one): changing
    a bokeh model there directly raises ``RuntimeError: _pending_writes should be non-None ...``. Asked again
    before that tick, it runs once.
    """
    name = draw.__name__

    @functools.wraps(draw)
    def wrapper(self):
        doc = self._fig.document
        if doc is None or doc.session_context is None:
            return draw(self)
        pending = self.__dict__.setdefault("_next_tick_draws", set())
        if name in pending:
            return None
        pending.add(name)

        def run() -> None:
            pending.discard(name)
            draw(self)

        doc.add_next_tick_callback(run)  # the one Document method bokeh allows from any thread
        return None

    return wrapper


def image_figure(width_px: int, height_px: int, display_width: int = 800, title: str = ""):
    """A zoomable figure whose data coordinates are image pixels (x right, y down).

    The plot frame (the area inside the axes) is ``display_width`` wide and as high as the image's aspect
    ratio asks, so the image is never stretched; box zoom keeps that aspect too.

    Returns the figure and the ColumnDataSource of its single ``image_url`` glyph.
    """
    display_height = int(round(display_width * height_px / max(width_px, 1)))
    tools = [PanTool(), WheelZoomTool(), BoxZoomTool(match_aspect=True), ResetTool(), TapTool()]
    fig = figure(frame_width=display_width, frame_height=max(display_height, 1), title=title, match_aspect=True,
                 tools=tools, x_range=(-0.5, width_px - 0.5), y_range=(height_px - 0.5, -0.5))
    fig.toolbar.active_scroll = tools[1]
    fig.toolbar.logo = None
    fig.grid.visible = False
    source = ColumnDataSource(dict(url=[""], x=[-0.5], y=[-0.5], w=[width_px], h=[height_px]))
    fig.image_url(url="url", x="x", y="y", w="w", h="h", anchor="top_left", source=source)
    return fig, source


def fit_frame(fig, size: tuple[int, int]) -> None:
    """Make ``fig``'s frame keep its width and take the aspect ratio of an image of ``size`` (w, h)."""
    w, h = size
    height = max(int(round(fig.frame_width * h / max(w, 1))), 1)
    if fig.frame_height != height:
        fig.frame_height = height


def show_image(fig, source, image: np.ndarray | None, size: tuple[int, int], max_width: int, error: str = "",
               note: str = "") -> None:
    """Put ``image`` (full resolution, size (w, h)) into ``fig`` at most ``max_width`` px wide as a JPEG; without
    an image, a placeholder saying ``note`` (default: that the image cannot be read, or that there is none)."""
    w, h = size
    if image is None:
        text = note or ("cannot read this image" if error else "no image")
        tile = placeholder(min(w, 640), int(min(w, 640) * h / w), text)
    else:
        tile, _ = fit_width(as_rgb(image), max_width)
    source.data = dict(url=[jpeg_data_url(tile, 85)], x=[-0.5], y=[-0.5], w=[w], h=[h])
    if (fig.x_range.end, fig.y_range.start) != (w - 0.5, h - 0.5):
        fig.x_range.update(start=-0.5, end=w - 0.5)
        fig.y_range.update(start=h - 0.5, end=-0.5)
    fit_frame(fig, size)
