"""The pictures of a served view-selection page over plain HTTP, beside the websocket.

Inside the page's messages a frame step carries six JPEG data URLs (30-80 KB of base64) that the
browser must parse and decode before it can paint; over this route a step carries six short URLs, and
the browser fetches the next frames' pictures ahead and holds them decoded, so a step paints pictures it
already has. Pass `tile_patterns` to ``panel.serve(extra_patterns=...)`` (``cellkit serve views`` does) or
name this module as a Panel plugin (``panel serve apps/views.py --plugins cellkit.widgets.people.tile_route
--args SESSION --tile-route``, which reads ``ROUTES``), and ``tile_route=True`` to the inspector; without
them (a notebook) the pictures stay in the messages.

A URL names a random token of one open inspector, a camera index and a frame index, and nothing else:
the route reads no file a page could name, and answers 404 once the inspector is gone. The token is the
only key (anyone who can reach the server and knows it can fetch those pictures, as with the page).
"""

from __future__ import annotations

import secrets
import threading
import weakref
from concurrent.futures import ThreadPoolExecutor

from tornado.web import HTTPError, RequestHandler

ROUTE = "cellkit-tiles"
# token -> the TileMaker of one inspector; an entry goes with its inspector
_MAKERS: weakref.WeakValueDictionary = weakref.WeakValueDictionary()
_LOCK = threading.Lock()
# Two threads draw and encode pictures the browser asks for: the server's own thread stays free for
# key presses, and the two cores are not both taken by prefetching.
_POOL = ThreadPoolExecutor(max_workers=2, thread_name_prefix="cellkit-tiles")


def register(maker) -> str:
    """A new token under which ``maker`` (``jpeg(camera_index, frame_index) -> bytes``) is served."""
    token = secrets.token_urlsafe(18)
    with _LOCK:
        _MAKERS[token] = maker
    return token


def tile_url(token: str, camera_index: int, frame_index: int) -> str:
    """The URL of one picture, relative to the page (so a server prefix is kept)."""
    return f"{ROUTE}/{token}/{int(camera_index)}/{int(frame_index)}.jpg"


class TileHandler(RequestHandler):
    """GET ``/cellkit-tiles/<token>/<camera index>/<frame index>.jpg``: the JPEG of that view."""

    async def get(self, token: str, camera: str, frame: str) -> None:
        with _LOCK:
            maker = _MAKERS.get(token)
        if maker is None:
            raise HTTPError(404, "no such view-selection page")
        c, f = int(camera), int(frame)
        if not (0 <= c < maker.n_cameras and 0 <= f < maker.n_frames):
            raise HTTPError(404, "no such view")
        import asyncio

        data = await asyncio.get_running_loop().run_in_executor(_POOL, maker.jpeg, c, f)
        self.set_header("Content-Type", "image/jpeg")
        # a view's picture never changes for its page (the token is new for every page)
        self.set_header("Cache-Control", "private, max-age=86400, immutable")
        self.write(data)


def tile_patterns() -> list[tuple]:
    """Tornado routes to pass to ``panel.serve(extra_patterns=...)``."""
    return [(rf"/{ROUTE}/([A-Za-z0-9_-]{{16,64}})/(\d{{1,6}})/(\d{{1,9}})\.jpg", TileHandler)]


ROUTES = tile_patterns()  # what ``panel serve --plugins cellkit.widgets.people.tile_route`` adds
