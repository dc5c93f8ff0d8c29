"""Poses of several synchronised views at video rate: the next frame decodes while this one is estimated.

`read_views` decodes the views' videos in a background thread, a few frames ahead; `ViewPoses` runs the
pose estimator on the views of one frame side by side on a thread pool (onnxruntime releases the GIL) and
keeps, per view, the operator found in the frame before, so that the next frame only searches a crop
around them (`detect_tracked`).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from cellkit.core.errors import InputError
from cellkit.core.people.estimators import MoveNet, detect_tracked

_END = object()


def read_views(videos: Sequence[str | Path], ahead: int = 2) -> Iterator[list[np.ndarray]]:
    """RGB frames (H, W, 3) uint8 of every video, one synchronised frame at a time, until one video ends.

    Parameters
    ----------
    videos : sequence of paths
        One video per view.
    ahead : int
        Frames decoded in advance by the background thread (it waits when that many are queued).

    Raises
    ------
    InputError
        A video that cannot be opened.
    """
    captures = [cv2.VideoCapture(str(v)) for v in videos]
    for video, capture in zip(videos, captures):
        if not capture.isOpened():
            for c in captures:
                c.release()
            raise InputError(f"{video}: the video cannot be opened or decoded")
    frames: queue.Queue = queue.Queue(maxsize=max(1, ahead))
    stop = threading.Event()

    def decode() -> None:
        try:
            while not stop.is_set():
                views = []
                for capture in captures:
                    ok, bgr = capture.read()
                    if not ok:
                        return
                    views.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
                frames.put(views)
        finally:
            frames.put(_END)

    worker = threading.Thread(target=decode, daemon=True)
    worker.start()
    try:
        while (item := frames.get()) is not _END:
            yield item
    finally:
        stop.set()
        while worker.is_alive():        # unblock a put() waiting on a full queue
            try:
                frames.get_nowait()
            except queue.Empty:
                worker.join(0.01)
        for capture in captures:
            capture.release()


class ViewPoses:
    """The operator's keypoints in each view of a synchronised frame, views estimated side by side.

    Parameters
    ----------
    estimator : MoveNet or callable
        ``estimator(image) -> Detections``; tracking crops need a `MoveNet`.
    n_views : int
    workers : int
        Views estimated at the same time (threads; give the estimator's session 1 intra-op thread each).
    track : int, optional
        Longer side (px) of the crop around the previous frame's operator fed to the network (default 192:
        on the Pose2Sim demo as accurate as the whole view at 256, in 1280 x 720 views more so, at 0.78x
        the CPU time; benchmarks/pose.py); None: the whole view every frame (the reference path).
    rule : str
        Who the operator is among the people found (`select_operator`).
    refresh : int
        With tracking, search the whole view again every this many frames (0: only when the operator is lost).

    Call it with the views of one frame, in order; `reset` forgets the previous frame.
    """

    def __init__(self, estimator, n_views: int, workers: int = 2, track: int | None = 192, rule: str = "largest",
                 refresh: int = 0):
        if track is not None and not isinstance(estimator, MoveNet):
            raise InputError("tracking crops need a MoveNet estimator (track=None for others)")
        self.estimator, self.n_views, self.track, self.rule, self.refresh = estimator, n_views, track, rule, refresh
        self._pool = ThreadPoolExecutor(workers) if workers > 1 else None
        self.reset()

    def reset(self) -> None:
        """Forget the operators of the previous frame: the next frame searches every view whole."""
        self._previous: list[np.ndarray | None] = [None] * self.n_views
        self._count = 0

    def _one(self, view: int, image: np.ndarray) -> np.ndarray:
        # without tracking (or on a refresh frame) there is no previous operator: the whole view is searched
        fresh = self.track is None or (self.refresh and self._count % self.refresh == 0)
        _, operator = detect_tracked(self.estimator, image, None if fresh else self._previous[view],
                                     crop_size=self.track, rule=self.rule)
        self._previous[view] = operator
        return np.zeros((len(self.estimator.schema.joints), 3)) if operator is None else operator

    def __call__(self, views: Sequence[np.ndarray]) -> np.ndarray:
        """Operator keypoints (n_views, n_joints, 3): x px, y px, confidence; zeros in a view without anybody."""
        if len(views) != self.n_views:
            raise InputError(f"expected {self.n_views} views, got {len(views)}")
        if self._pool is None:
            out = [self._one(i, v) for i, v in enumerate(views)]
        else:
            out = list(self._pool.map(self._one, range(self.n_views), views))
        self._count += 1
        return np.stack(out)

    def close(self) -> None:
        """Stop the worker threads."""
        if self._pool is not None:
            self._pool.shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
