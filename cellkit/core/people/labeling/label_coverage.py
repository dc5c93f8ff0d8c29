"""Who labelled which frames: runs of frames, labels per frame and coverage strips, for an overview of a
labelling session. Pure functions on frame numbers; the label store holds the labels."""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence

import numpy as np


def frame_runs(order: Sequence[int], frames: Collection[int]) -> list[tuple[int, int]]:
    """Runs of ``frames`` that follow each other in the session's ``order``.

    Parameters
    ----------
    order : sequence of int
        Every frame of the session, in labelling order.
    frames : collection of int
        The frames of one annotator (frames not in ``order`` are left out).

    Returns
    -------
    list of (int, int)
        ``(first, last)`` frame numbers of each run, in session order.
    """
    wanted = set(frames)
    runs: list[tuple[int, int]] = []
    start = last = None
    for f in order:
        if f in wanted:
            if start is None:
                start = f
            last = f
        elif start is not None:
            runs.append((start, last))
            start = None
    if start is not None:
        runs.append((start, last))
    return runs


def label_counts(order: Sequence[int], labels: Mapping[tuple[int, str], str]) -> np.ndarray:
    """How many annotators labelled each frame.

    Parameters
    ----------
    order : sequence of int
        Every frame of the session, in labelling order (N frames).
    labels : mapping (frame, annotator) -> zone

    Returns
    -------
    ndarray of int, shape (N,)
    """
    index = {int(f): i for i, f in enumerate(order)}
    counts = np.zeros(len(index), dtype=int)
    for f, _ in labels:
        i = index.get(int(f))
        if i is not None:
            counts[i] += 1
    return counts


def coverage_strip(order: Sequence[int], frames: Collection[int], n_bins: int) -> np.ndarray:
    """The share of each stretch of the session that ``frames`` cover: the session's order cut into
    ``n_bins`` bins of (nearly) equal length, one bin per frame when there are fewer frames.

    Parameters
    ----------
    order : sequence of int
        Every frame of the session, in labelling order (N frames).
    frames : collection of int
    n_bins : int
        At most this many bins (at least 1).

    Returns
    -------
    ndarray of float, shape (min(N, n_bins),)
        Fraction (0 to 1) of each bin's frames that are in ``frames``.
    """
    n = len(order)
    if n == 0:
        return np.zeros(0)
    wanted = set(frames)
    hit = np.fromiter((f in wanted for f in order), dtype=float, count=n)
    edges = np.linspace(0, n, min(n, max(1, int(n_bins))) + 1).round().astype(int)
    sums = np.add.reduceat(hit, edges[:-1])
    return sums / np.diff(edges)
