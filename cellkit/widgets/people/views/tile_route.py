"""The pictures of a served view-selection page over plain HTTP, beside the websocket.

Inside the page's messages a frame step carries six JPEG data URLs (30-80 KB of base64) that the
browser must parse and decode before it can paint; over this route a step carries six short URLs, and
the browser fetches the next frames' pictures ahead and holds them decoded, so a step paints pictures it
already has. Pass `tile_patterns` to ``panel.serve(extra_patterns=...)`` (``cellkit serve views`` does) or
name this module as a Panel plugin (``panel serve apps/views.py --plugins cellkit.widgets.people.views.tile_route
--args SESSION --tile-route``, which reads ``ROUTES``), and ``tile_route=True`` to the inspector; without
them (a notebook) the pictures stay in the messages.

A URL names a random token of one open inspector, a camera index and a frame index, and nothing else:
the route reads no file a page could name, and answers 404 once the inspector is gone (collected after
its session ends). It asks for the same login as the pages (Panel's ``--basic-auth`` / OAuth, through
Bokeh's auth provider). Pages live in one process: behind several processes (``--num-procs``, a load
balancer without sticky sessions) a picture request can reach another process and get a 404.

Pictures are drawn by two threads, the server's own thread stays free for key presses; they take the
request nearest its page's current frame first, so the pictures of a frame jumped to are not queued
behind the prefetches of frames left behind.
"""

from __future__ import annotations

import asyncio
import secrets
import threading
import weakref
from concurrent.futures import Future

from bokeh.server.views.auth_request_handler import AuthRequestHandler
from tornado.web import HTTPError, authenticated

ROUTE = "cellkit-tiles"
N_THREADS = 2  # the two cores are not both taken by drawing pictures
# token -> the TileMaker of one inspector; an entry goes with its inspector
_MAKERS: weakref.WeakValueDictionary = weakref.WeakValueDictionary()
_LOCK = threading.Lock()


class _NearestFirst:
    """A few threads taking the queued picture nearest its page's current frame first."""

    def __init__(self, n_threads: int):
        self._jobs: list = []  # (sequence, maker ref, camera, frame, future)
        self._more = threading.Condition()
        self._seq = 0
        self._n, self._threads = n_threads, []

    def submit(self, maker, camera: int, frame: int) -> Future:
        future: Future = Future()
        with self._more:
            self._seq += 1
            self._jobs.append((self._seq, weakref.ref(maker), camera, frame, future))
            if len(self._threads) < self._n:
                thread = threading.Thread(target=self._work, daemon=True, name="cellkit-tiles")
                self._threads.append(thread)
                thread.start()
            self._more.notify()
        return future

    def _next(self):
        with self._more:
            while not self._jobs:
                self._more.wait()

            def distance(job):  # to the frame its page shows now, round the clip's end as the keys step
                maker = job[1]()  # (a gone page's first: it fails fast)
                if maker is None:
                    return (-1, job[0])
                d = abs(job[3] - maker.current_frame)
                return (min(d, maker.n_frames - d), job[0])

            job = min(self._jobs, key=distance)
            self._jobs.remove(job)
            return job

    def _work(self) -> None:
        while True:
            _, ref, camera, frame, future = self._next()
            maker = ref()
            if not future.set_running_or_notify_cancel():
                continue
            try:
                if maker is None:
                    raise LookupError("the page is gone")
                future.set_result(maker.jpeg(camera, frame))
            except BaseException as exc:  # handed to the request, which answers 404 or 500
                future.set_exception(exc)
            del maker


_QUEUE = _NearestFirst(N_THREADS)


def register(maker) -> str:
    """A new token under which ``maker`` is served (``jpeg(camera_index, frame_index) -> bytes``,
    ``n_cameras``, ``n_frames``, ``current_frame``)."""
    token = secrets.token_urlsafe(18)
    with _LOCK:
        _MAKERS[token] = maker
    return token


def tile_url(token: str, camera_index: int, frame_index: int) -> str:
    """The URL of one picture, relative to the page (so a server prefix is kept)."""
    return f"{ROUTE}/{token}/{int(camera_index)}/{int(frame_index)}.jpg"


class TileHandler(AuthRequestHandler):
    """GET ``/cellkit-tiles/<token>/<camera index>/<frame index>.jpg``: the JPEG of that view."""

    @authenticated
    async def get(self, token: str, camera: str, frame: str) -> None:
        with _LOCK:
            maker = _MAKERS.get(token)
        c, f = int(camera), int(frame)
        if maker is None or not (0 <= c < maker.n_cameras and 0 <= f < maker.n_frames):
            raise HTTPError(404)  # (no message: the token stays out of the warning log)
        future = _QUEUE.submit(maker, c, f)
        del maker  # the queue holds the page weakly
        try:
            data = await asyncio.wrap_future(future)
        except LookupError:
            raise HTTPError(404) from None
        self.set_header("Content-Type", "image/jpeg")
        # a view's picture never changes for its page (the token is new for every page)
        self.set_header("Cache-Control", "private, max-age=86400, immutable")
        self.write(data)


def tile_patterns() -> list[tuple]:
    """Tornado routes to pass to ``panel.serve(extra_patterns=...)``."""
    return [(rf"/{ROUTE}/([A-Za-z0-9_-]{{16,64}})/([0-9]{{1,6}})/([0-9]{{1,9}})\.jpg", TileHandler)]


ROUTES = tile_patterns()  # what ``panel serve --plugins cellkit.widgets.people.views.tile_route`` adds
