"""Zone labels out of the label store as the labels CSV ``cellkit views train --labels`` reads.

Columns ``frame,user,zone,annotator``, one row per frame (`cellkit.io.people.keypoints.read_labels` keeps one
label per frame and ignores the extra column):

* ``user`` is the person recorded in the frame (`ZoneSession.user`: SESSION/users.csv, else the user
  column of SESSION/labels.csv, else ``unknown``), which ``--folds users`` groups by;
* ``annotator`` is who labelled it. With one annotator chosen, that annotator's labels; by default the
  consensus: each frame's majority zone over every annotator who labelled it, ``annotator`` naming those
  who gave it (joined by ``|``); frames whose annotators tie are left out and counted.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Callable

from cellkit.core.people.labeling.agreement import consensus_labels
from cellkit.io.writing import replacing

COLUMNS = ("frame", "user", "zone", "annotator")


def export_rows(labels: dict, zones: list[str], user: Callable[[int], str],
                annotator: str | None = None) -> tuple[list[tuple], int]:
    """Rows ``(frame, user, zone, annotator)`` sorted by frame, and the number of tied frames left out.

    Parameters
    ----------
    labels : dict (frame, annotator) -> zone
        Every annotator's labels (`LabelStore.labels()`).
    zones : list of str
        The zones; labels of other zones are left out.
    user : callable frame -> str
        The person recorded in a frame.
    annotator : str, optional
        Export only this annotator's labels instead of the consensus.
    """
    if annotator is not None:
        rows = [(f, user(f), z, a) for (f, a), z in labels.items() if a == annotator and z in zones]
        return sorted(rows), 0
    chosen, ties = consensus_labels(labels, list(zones))
    return [(f, user(f), z, "|".join(who)) for f, (z, who) in sorted(chosen.items())], ties


def labels_csv(rows: list[tuple]) -> str:
    """The CSV text of `export_rows`' rows, with its header."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(COLUMNS)
    writer.writerows(rows)
    return out.getvalue()


def write_labels_csv(path: str | Path, rows: list[tuple]) -> Path:
    """Write `export_rows`' rows to ``path`` atomically; returns the path."""
    path = Path(path)
    with replacing(path) as tmp:
        tmp.write_text(labels_csv(rows))
    return path
