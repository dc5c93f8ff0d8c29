"""The picture of one camera at one frame for the view-selection inspector: the image (or an empty
canvas) with the skeletons drawn, as RGB and as cached JPEG bytes, shown through a data URL or, on a
served page, a URL of `cellkit.widgets.people.views.tile_route`."""

from __future__ import annotations

import logging
import threading
import weakref
from collections import OrderedDict

import numpy as np

from cellkit.core.errors import CellkitError
from cellkit.core.people.keypoints import OPENPOSE18, to_openpose18
from cellkit.widgets._images import data_url, jpeg_bytes, placeholder
from cellkit.widgets.people.views._skeletons import base_tile, draw_people
from cellkit.widgets.people.views.tile_route import register, tile_url


log = logging.getLogger(__name__)


def next_frames(f: int) -> list[int]:
    """The frame indices one may step to next from ``f``, nearest first (not wrapped round)."""
    return [f + 1, f + 2, f - 1]


class TileMaker:
    """Tiles of a `PeopleSession` with the operator's OpenPose-18 keypoints (C, F, 18, 3); ``route``:
    registered on the tile route, which serves them (else data URLs)."""

    def __init__(self, session, operator: np.ndarray, width: int, cache_size: int = 256, route: bool = False):
        self.session, self.operator, self.width = session, operator, int(width)
        self.n_cameras, self.n_frames = len(session.cameras), len(session.frames)
        self._cache: OrderedDict = OrderedDict()
        self._size = cache_size
        self._lock = threading.Lock()
        self._more = threading.Condition(self._lock)
        self._wanted: list[int] = []
        self._worker: threading.Thread | None = None
        self._also = None
        self.errors: dict = {}
        self.current_frame = 0  # the frame index the page shows (the tile route draws nearest it first)
        self.token: str | None = None
        if route:  # the page fetches the pictures over HTTP
            self.token = register(self)

    def others(self, c: int, f: int) -> list[np.ndarray]:
        """Everyone but the operator in camera ``c`` at frame index ``f``, OpenPose-18."""
        people = self.session.keypoints.people.get((self.session.cameras[c], self.session.frames[f]))
        if people is None or not len(people):
            return []
        op18 = to_openpose18(people, self.session.keypoints.schema)
        me = self.operator[c, f]
        return [p for p in op18 if not np.array_equal(p, me, equal_nan=True)]

    def picture(self, c: int, f: int) -> np.ndarray:
        """RGB tile (h, width, 3) uint8 of camera ``c`` at frame index ``f``, skeletons drawn."""
        cam, frame = self.session.cameras[c], self.session.frames[f]
        size = self.session.image_sizes[cam]
        try:
            image, reduced = self.session.picture(cam, frame, self.width)
        except CellkitError as exc:  # an unreadable picture: say so on the tile and draw the skeletons anyway
            self.errors[(cam, frame)] = str(exc)
            h = int(round(self.width * size[1] / size[0]))
            tile, scale = placeholder(self.width, h, "cannot read this picture"), self.width / size[0]
        else:
            tile, scale = base_tile(image, size if image is None else (image.shape[1], image.shape[0]), self.width)
            scale *= reduced  # tile px per picture px x picture px per image px
        return draw_people(tile, self.operator[c, f], self.others(c, f), OPENPOSE18.bones, scale)

    def jpeg(self, c: int, f: int) -> bytes:
        """The JPEG of `picture` (cached)."""
        key = (c, f)
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
        data = jpeg_bytes(self.picture(c, f), 80)
        with self._lock:
            self._cache[key] = data
            while len(self._cache) > self._size:
                self._cache.popitem(last=False)
        return data

    def url(self, c: int, f: int) -> str:
        """Where the page finds `picture`: its URL on the tile route, else a JPEG data URL."""
        if self.token is not None:
            return tile_url(self.token, c, f)
        return data_url(self.jpeg(c, f))

    def ahead_urls(self, f: int) -> list[str]:
        """On the tile route: the picture URLs of `next_frames`, for the browser to fetch and hold; else []."""
        if self.token is None:
            return []
        return [self.url(c, i % self.n_frames) for i in next_frames(f) for c in range(self.n_cameras)]

    def has(self, c: int, f: int) -> bool:
        with self._lock:
            return (c, f) in self._cache

    def prefetch(self, frames: list[int], also=None) -> None:
        """Prepare the tiles of frame indices ``frames`` in a background thread (decoding, resizing, drawing
        and encoding release the GIL), so that stepping on finds them ready; ``also(f)`` is called for
        each frame after its tiles (e.g. to lift its skeleton)."""
        with self._lock:
            self._wanted[:] = [f % self.n_frames for f in frames]  # in place: the worker holds this list
            self._also = also
            if self._worker is None:  # one worker for good: starting a thread per step costs a GIL hand-over
                self._worker = threading.Thread(target=_prefetch_loop, args=(weakref.ref(self), self._more,
                                                self._wanted), daemon=True, name="cellkit-views-prefetch")
                self._worker.start()
            self._more.notify()

    def _next_wanted(self):
        """The next (frame index, also) to prepare, or None."""
        with self._lock:
            return (self._wanted.pop(0), self._also) if self._wanted else None

    def _prepare(self, f: int, also) -> None:
        for c in range(self.n_cameras):
            if self.token is None and not self.has(c, f):  # on the route the page asks for them itself
                self.jpeg(c, f)
        if also is not None:
            also(f)


def _prefetch_loop(ref: weakref.ref, more: threading.Condition, wanted: list) -> None:
    """The prefetch worker. It waits without holding its TileMaker, so a closed page's maker (and its
    pictures) can go, and the worker with it."""
    while True:
        with more:
            if not wanted:
                more.wait(0.5)
        maker = ref()
        if maker is None:
            return
        while (job := maker._next_wanted()) is not None:
            try:
                maker._prepare(*job)
            except Exception:  # one frame that cannot be prepared must not end prefetching for the page
                log.exception("cellkit views: preparing frame index %s ahead failed", job[0])
        del maker, job
