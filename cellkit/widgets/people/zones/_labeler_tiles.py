"""The tiles of one frame for the frame labeler (every camera's image or empty canvas, the skeletons and
the zones' outlines, as JPEG data URLs), prepared by one worker thread and kept for the frames around.

In a served page a frame's tiles are drawn off the event loop, so that a key press arriving meanwhile
is committed and acknowledged at once instead of waiting behind a drawing; the frames the labeler is
likely to show next are prepared ahead."""

from __future__ import annotations

import threading
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from cellkit.core.errors import CellkitError
from cellkit.widgets._images import jpeg_data_url
from cellkit.widgets.people.zones._zone_tiles import view_tile

CACHE_FRAMES = 40


class LabelerTiles:
    """Tile data URLs of a `ZoneSession`'s frames, one list (in camera order) per (frame, width, zones)."""

    def __init__(self, session):
        self.session = session
        self._cache: OrderedDict = OrderedDict()  # (frame, width) -> Future of the list of data URLs
        self._lock = threading.Lock()
        self._pool: ThreadPoolExecutor | None = None
        self._zones: tuple = ()

    def forget(self, zones) -> None:
        """The zones changed: what was drawn with the old outlines goes."""
        with self._lock:
            self._zones = tuple(zones)
            self._cache.clear()

    def future(self, frame: int, width: int) -> Future:
        """The tiles of ``frame`` at ``width`` px: ready, being drawn by the worker, or queued for it."""
        key = (int(frame), int(width))
        with self._lock:
            fut = self._cache.get(key)
            if fut is not None:
                self._cache.move_to_end(key)
                return fut
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cellkit-labeler-tiles")
            fut = self._pool.submit(self._draw, key[0], key[1], self._zones)
            self._cache[key] = fut
            while len(self._cache) > CACHE_FRAMES:
                self._cache.popitem(last=False)
        return fut

    def urls(self, frame: int, width: int) -> list[str]:
        """The tiles of ``frame`` (waits for the worker when they are not drawn yet)."""
        return self.future(frame, width).result()

    def close(self) -> None:
        """Stop the worker (queued frames are dropped)."""
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def _draw(self, frame: int, width: int, zones: tuple) -> list[str]:
        return [self._tile(cam, frame, width, zones) for cam in self.session.cameras]

    def _tile(self, cam: str, frame: int, width: int, zones: tuple) -> str:
        s = self.session
        note, image = "", None
        try:
            people = s.people(cam, frame)
        except CellkitError:
            people, note = np.zeros((0, 0, 3)), "keypoint file unreadable"
        try:
            image = s.image(cam, frame)
        except CellkitError:
            note = "image unreadable"
        polygons = [(i, z.images[cam]) for i, z in enumerate(zones) if cam in z.images]
        bones = s.schema.bones if s.schema is not None else ()
        if image is None and not len(people) and not note:
            note = "nobody detected"
        return jpeg_data_url(view_tile(image, s.image_size(cam), width, people, bones, polygons, note=note), 80)
