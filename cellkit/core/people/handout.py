"""Handing out frames to annotators: which block of frames one annotator may lease next.

Pure set logic on frame numbers; the label store keeps the leases and labels it works on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence


def next_block(order: Sequence[int], annotator: str, labelled: Mapping[int, set[str]], held: Mapping[int, set[str]],
               overlap: int, after: int | None, size: int) -> list[int]:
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

    Returns
    -------
    list of int
        Consecutive open frames of ``order`` (at most ``size``), the first from ``after`` on when one is
        open there; empty when every frame has its labels or is held by enough others.
    """
    def is_open(f: int) -> bool:
        if annotator in labelled.get(f, ()):
            return False
        return len((labelled.get(f, set()) | held.get(f, set())) - {annotator}) < overlap

    start = next((i for i, f in enumerate(order) if (after is None or f >= after) and is_open(f)), None)
    if start is None:
        start = next((i for i, f in enumerate(order) if is_open(f)), None)
    if start is None:
        return []
    block: list[int] = []
    for f in order[start:]:
        if len(block) == size or not is_open(f):
            break
        block.append(f)
    return block
