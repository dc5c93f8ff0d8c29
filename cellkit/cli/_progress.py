"""Progress bars and executors shared by the CLI commands."""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import socket
import sys
from urllib.parse import urlsplit
from concurrent.futures import Executor, ProcessPoolExecutor

from tqdm import tqdm


class ProgressBar:
    """A tqdm bar usable as a ``progress(done, total)`` callback; on a pipe or a log file (stderr not a
    terminal) a plain line at the start, at each quarter and at the end instead."""

    def __init__(self, description: str, unit: str = "img"):
        self._description, self._unit = description, unit
        self._plain = not _terminal()
        self._bar = None if self._plain else tqdm(desc=description, unit=unit, file=sys.stderr, dynamic_ncols=True,
                                                  leave=False)
        self._quarter = -1

    def __call__(self, done: int, total: int) -> None:
        if self._plain:
            quarter = 4 * done // total if total else 4
            if quarter > self._quarter:
                self._quarter = quarter
                print(f"{self._description}: {done} / {total} {self._unit}", file=sys.stderr, flush=True)
            return
        if self._bar.total != total:
            self._bar.total = total
        self._bar.n = done
        self._bar.refresh()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


class StageBar:
    """A bar for ``progress(stage, fraction)`` callbacks of the calibration pipeline; a plain line per
    stage when stderr is not a terminal."""

    def __init__(self, description: str):
        self._description, self._stage = description, None
        self._bar = None if not _terminal() else tqdm(
            desc=description, total=100, file=sys.stderr, dynamic_ncols=True, leave=False,
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {postfix}")

    def __call__(self, stage: str, fraction: float) -> None:
        if self._bar is None:
            if stage != self._stage:
                self._stage = stage
                print(f"{self._description}: {stage}", file=sys.stderr, flush=True)
            return
        self._bar.set_postfix_str(stage)
        self._bar.n = int(round(100 * fraction))
        self._bar.refresh()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _terminal() -> bool:
    return bool(getattr(sys.stderr, "isatty", lambda: False)())


@contextlib.contextmanager
def executor_for(jobs: int | None, scheduler: str | None):
    """The executor long work runs on: a dask.distributed cluster when ``scheduler`` is given,
    else a local process pool of ``jobs`` workers (all cores by default)."""
    if scheduler:
        from distributed import Client

        require_reachable(scheduler)
        with Client(scheduler) as client:
            yield client.get_executor()
        return
    workers = jobs or os.cpu_count() or 1
    # forkserver, not fork: a child forked after this process used OpenCV's thread pool (any calibration
    # in a notebook, the review app or a test) deadlocks in cv2.setNumThreads
    pool: Executor = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("forkserver"))
    try:
        yield pool
    finally:
        pool.shutdown(cancel_futures=True)


def require_reachable(scheduler: str, timeout_s: float = 5.0) -> None:
    """A one-line `InputError` when nothing answers at the scheduler's address (instead of distributed's
    30 s wait and traceback); addresses other than tcp://HOST:PORT are left to distributed."""
    from cellkit.core.errors import InputError

    parts = urlsplit(scheduler if "://" in scheduler else f"tcp://{scheduler}")
    if parts.scheme not in ("tcp", "tls"):
        return
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host = port = None
    if not host or not port:
        raise InputError(f"--scheduler {scheduler}: expected an address such as tcp://127.0.0.1:8786")
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        raise InputError(f"--scheduler {scheduler}: no dask scheduler answers there ({exc.strerror or exc}); start "
                         "one (`dask scheduler`) or leave out --scheduler to use this machine's cores") from None


def _worker_count(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a number of worker processes, at least 1 (got {value}); "
                                         "leave it out to use every core")
    return value


def add_executor_options(parser) -> None:
    """--jobs and --scheduler, the same on every command that runs long work."""
    parser.add_argument("--jobs", type=_worker_count, default=None, help="worker processes (default: all cores)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run on a dask.distributed scheduler, e.g. tcp://127.0.0.1:8786")
