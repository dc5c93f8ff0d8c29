"""Handing out frames to annotators: which block of frames one annotator may lease next.

Pure set logic on frame numbers; the label store keeps the leases and labels it works on.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence


def next_block(order: Sequence[int], annotator: str, labelled: Mapping[int, set[str]], held: Mapping[int, set[str]],
               overlap: int, after: int | None, size: int, first: Collection[int] = ()) -> list[int]:
    """The next run of frames ``annotator`` may lease.

    Parameters
    ----------
    order : sequence of int
        Every frame of the session, in labelling order.
    annotator : str
        Who asks.
    labelled, held : mapping frame -> set of str
        Who has labelled each frame, and who holds an unexpired lease on it.
    overlap : int
        How many annotators label each frame (1: nobody is given a frame another has or holds).
    after : int or None
        Prefer frames from this one on (the annotator's place); wrap to the start when none is open.
    size : int
        Frames in a block.
    first : collection of int
        Frames to start a block on before any other, when one of them is open (e.g. frames others
        labelled fewer than ``overlap`` times, after that number was raised); the block runs on over the
        open frames after it.

    Returns
    -------
    list of int
        Consecutive open frames of ``order`` (at most ``size``), the first an open frame of ``first`` when
        there is one, else from ``after`` on when one is open there; empty when every frame has its labels
        or is held by enough others.
    """
    def is_open(f: int) -> bool:
        if annotator in labelled.get(f, ()):
            return False
        return len((labelled.get(f, set()) | held.get(f, set())) - {annotator}) < overlap

    start = _first_open(order, lambda f: f in first and is_open(f), after) if first else None
    if start is None:
        start = _first_open(order, is_open, after)
    if start is None:
        return []
    block: list[int] = []
    for f in order[start:]:
        if len(block) == size or not is_open(f):
            break
        block.append(f)
    return block


def _first_open(order: Sequence[int], accept: Callable[[int], bool], after: int | None) -> int | None:
    """Index of the first frame of ``order`` that ``accept`` takes, from ``after`` on, else from the start."""
    start = next((i for i, f in enumerate(order) if (after is None or f >= after) and accept(f)), None)
    if start is None:
        start = next((i for i, f in enumerate(order) if accept(f)), None)
    return start
