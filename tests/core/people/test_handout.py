"""Handing out frames (pure): blocks of open frames, the annotator's place, frames to top up first; and the
coverage summary of who labelled which frames."""

from __future__ import annotations

import numpy as np
import pytest

from cellkit.core.people.labeling.handout import next_block
from cellkit.core.people.labeling.label_coverage import coverage_strip, frame_runs, label_counts

ORDER = list(range(10))


def test_a_block_starts_at_the_place_and_stops_at_a_frame_that_is_not_open():
    labelled = {2: {"bob"}, 6: {"bob"}}
    assert next_block(ORDER, "me", labelled, {}, 1, after=3, size=5) == [3, 4, 5]
    assert next_block(ORDER, "me", labelled, {}, 1, after=7, size=5) == [7, 8, 9]
    assert next_block(ORDER, "me", labelled, {8: {"ann"}, 9: {"ann"}}, 1, after=7, size=5) == [7]
    assert next_block(ORDER, "me", {f: {"x"} for f in ORDER}, {}, 1, after=0, size=5) == []


def test_frames_to_top_up_come_first_then_the_block_runs_on():
    labelled = {2: {"bob"}, 3: {"bob"}, 6: {"bob", "ann"}}
    first = {2, 3, 6}
    assert next_block(ORDER, "me", labelled, {}, 2, after=5, size=4, first=first) == [2, 3, 4, 5]
    # a frame to top up that others fill already is skipped; with none left the place decides
    assert next_block(ORDER, "me", labelled, {2: {"cat"}, 3: {"cat"}}, 2, after=5, size=3, first=first) == [5]
    assert next_block(ORDER, "me", labelled, {}, 2, after=7, size=3, first={6}) == [7, 8, 9]
    # a frame one labelled oneself is never handed out again
    assert next_block(ORDER, "bob", labelled, {}, 2, after=0, size=3, first=first) == [0, 1]


def test_runs_counts_and_strips_of_the_frames_labelled():
    order = [0, 1, 2, 5, 6, 9]  # frames 3, 4, 7, 8 are not in the session
    assert frame_runs(order, {0, 1, 5, 9, 42}) == [(0, 1), (5, 5), (9, 9)]
    assert frame_runs(order, set()) == [] and frame_runs(order, {2, 5}) == [(2, 5)]
    counts = label_counts(order, {(0, "a"): "1", (0, "b"): "2", (9, "a"): "1", (4, "a"): "1"})
    assert counts.tolist() == [2, 0, 0, 0, 0, 1]
    assert coverage_strip(order, {0, 1, 2}, 3).tolist() == [1.0, 0.5, 0.0]
    assert coverage_strip(order, {0, 9}, 100).tolist() == [1, 0, 0, 0, 0, 1]  # one bin per frame
    strip = coverage_strip(list(range(1000)), set(range(0, 1000, 2)), 7)
    assert strip.shape == (7,) and strip == pytest.approx(0.5, abs=0.01)
    assert coverage_strip([], {1}, 5).shape == (0,) and isinstance(strip, np.ndarray)
