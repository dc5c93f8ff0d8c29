"""Handing out frames from the label store (`LabelStore` inherits these methods): leases, who holds what,
and the number of labels per frame (``overlap``).

An annotator holds a block of consecutive frames until they label them, leave or go idle. A new block
starts, in order of preference, on a frame others labelled fewer than ``overlap`` times (after the
number was raised, those are what is missing), else at the annotator's place, else anywhere; raising
``overlap`` also gives back every frame held, so the next frame anybody is handed follows the new number.
"""

from __future__ import annotations

import time
from bisect import bisect_left

from sqlalchemy import and_, case, delete, func, insert, select

from cellkit.core.errors import InputError
from cellkit.core.people.labeling.handout import next_block
from cellkit.io.people._label_schema import LABELS, LEASE_RENEW, LEASES

AHEAD = 4  # blocks' worth of frames the hand-out reads ahead of the annotator's place first


class Handout:
    """Hand-out methods of `LabelStore`; they use its transactions (``_write``, ``_read``), session filter
    (``_s``), settings, ``block``, ``lease_s`` and presses."""

    @property
    def overlap(self) -> int:
        """How many annotators each frame is handed out to (1: nobody gets a frame another has)."""
        return max(1, int(self.setting("overlap", "1")))

    def set_overlap(self, n: int) -> int:
        """Hand each frame out to ``n`` annotators (at least 1). Raising it gives back every frame held, so
        that the next frames handed out are the ones labelled fewer than ``n`` times; returns how many
        leases that gave back (0 when ``n`` did not go up)."""
        if int(n) < 1:
            raise InputError(f"overlap must be at least 1, got {n}")
        with self._write() as con:
            before = max(1, int(self._setting(con, "overlap", "1")))
            self._put_setting(con, "overlap", str(int(n)))
            if int(n) <= before:
                return 0
            return con.execute(delete(LEASES).where(self._s(LEASES))).rowcount

    def claim(self, annotator: str, frames: list[int], after: int | None = None, press: str | None = None) -> int | None:
        """The next frame for ``annotator`` from the frames they hold, else from a newly leased block;
        None when every frame has its labels (or is held by enough others). ``press``: the key press that
        asked (recorded with the outcome, see `LabelStore.committed`)."""
        now = time.time()
        with self._write() as con:
            frame = self._claim(con, annotator, frames, after, now)
            if frame is not None:
                self._touch(con, annotator, frame, now)
            if press is not None:
                self._put_press(con, press, annotator, "claim", frame, place=frame)
            return frame

    def leave(self, annotator: str) -> int:
        """Give back every frame ``annotator`` holds (the page closed); returns how many."""
        with self._write() as con:
            return con.execute(delete(LEASES).where(self._s(LEASES), LEASES.c.annotator == annotator)).rowcount

    def holders(self) -> dict[int, set[str]]:
        """Who holds which frame now: ``{frame: {annotator, ...}}`` (expired leases left out)."""
        with self._read() as con:
            rows = con.execute(select(LEASES.c.frame, LEASES.c.annotator)
                               .where(self._s(LEASES), LEASES.c.expires >= time.time())).all()
        out: dict[int, set[str]] = {}
        for f, a in rows:
            out.setdefault(int(f), set()).add(a)
        return out

    def _claim(self, con, annotator: str, frames: list[int], after: int | None, now: float,
               holds: bool = True) -> int | None:
        # The frames one holds are the ones one has not labelled (a label drops its lease): renewing them
        # lists them, and usually that is all it takes (``holds=False``: the caller renewed them, none).
        mine = sorted(con.execute(LEASE_RENEW, dict(ss=self.session, aa=annotator, ee=now + self.lease_s))
                      .scalars()) if holds else []
        if mine:
            later = [f for f in mine if after is None or f > after]
            return int((later or mine)[0])
        # A new block: frames others labelled too few times first, then the first frames from ``after`` on
        # that fewer than ``overlap`` others labelled or hold.
        con.execute(delete(LEASES).where(self._s(LEASES), LEASES.c.expires < now))
        overlap = max(1, int(self._setting(con, "overlap", "1")))
        order = [int(f) for f in frames]
        short = self._short(con, annotator, overlap) if overlap > 1 else set()
        block = None if short else self._block_ahead(con, annotator, order, after, overlap)
        if block is None:  # frames to top up, nothing open just ahead, or frames out of order: the whole session
            block = next_block(order, annotator, *self._who(con), overlap, after, self.block, first=short)
        if not block:
            return None
        con.execute(insert(LEASES), [dict(session=self.session, frame=f, annotator=annotator,
                                           expires=now + self.lease_s) for f in block])
        return int(block[0])

    def _short(self, con, annotator: str, overlap: int) -> set[int]:
        """Frames others labelled fewer than ``overlap`` times and ``annotator`` did not, counted by the database."""
        mine = func.sum(case((LABELS.c.annotator == annotator, 1), else_=0))
        q = (select(LABELS.c.frame).where(self._s(LABELS)).group_by(LABELS.c.frame)
             .having(and_(func.count() < overlap, mine == 0)))
        return {int(f) for f in con.execute(q).scalars()}

    def _who(self, con, lo: int | None = None, hi: int | None = None) -> tuple[dict, dict]:
        """Who labelled and who holds each frame (``lo`` <= frame <= ``hi`` when given): ``{frame: {name}}``."""
        out: tuple[dict, dict] = ({}, {})
        for table, seen in zip((LABELS, LEASES), out):
            q = select(table.c.frame, table.c.annotator).where(self._s(table))
            if lo is not None:
                q = q.where(table.c.frame >= lo, table.c.frame <= hi)
            for f, a in con.execute(q):
                seen.setdefault(int(f), set()).add(a)
        return out

    def _block_ahead(self, con, annotator: str, order: list[int], after: int | None, overlap: int) -> list[int] | None:
        """The next block when it lies within the ``AHEAD`` blocks' worth of frames from ``after`` on, reading
        only those frames' labels and leases (not the whole session's, as `next_block` on every frame
        would); None when it does not, or when ``order`` is not ascending (then frame ranges are not runs)."""
        if after is None or any(a >= b for a, b in zip(order, order[1:])):
            return None
        start = bisect_left(order, int(after))
        window = order[start:start + AHEAD * self.block]
        if not window:
            return None
        block = next_block(window, annotator, *self._who(con, window[0], window[-1]), overlap, after, self.block)
        if not block or (len(block) < self.block and block[-1] == window[-1] and window[-1] != order[-1]):
            return None  # none open here, or the run may go on past the window
        return block
