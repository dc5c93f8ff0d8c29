"""The label store alone (no browser): time and statements per label, and what the block hand-out costs.

    python benchmarks/label_store.py [--frames 1300] [--labelled 1000] [--labels 200] [--postgres]

A session of ``--frames`` frames of which ``--labelled`` were labelled by others first; then one
annotator labels ``--labels`` frames the way the zones app does (`LabelStore.record_label` with the
session's frames: each label hands out the next frame, every ``block`` labels a new block of frames).
Prints per store p50 / p95 of a label, the mean of the labels that handed out a new block against the
others, and the statements sent per label (SQLAlchemy cursor executions; BEGIN and COMMIT come on top).
``--postgres`` also measures a private PostgreSQL server (tests/postgres_server.py) on loopback.
Run it against an earlier commit with benchmarks/versus.py.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from sqlalchemy import event

REPO = Path(__file__).resolve().parents[1]


def percentile(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q / 100 * (len(values) - 1))))]


def measure(url: str, frames: int, labelled: int, labels: int) -> dict:
    from cellkit.io.people.label_store import LabelStore

    order = list(range(frames))
    with LabelStore(url, "bench") as store:
        for f in range(labelled):
            store.record_label(f"other{f % 3}", f, "1")
        statements = [0]
        event.listen(store._engine, "before_cursor_execute", lambda *a: statements.__setitem__(0, statements[0] + 1))
        store.claim("me", order)
        ms, block_ms, sent = [], [], []
        for i in range(labels):
            frame = store.join("me") if i == 0 else ack.next_frame
            before, t0 = statements[0], time.perf_counter()
            ack = store.record_label("me", frame, str(1 + i % 4), frames=order)
            ms.append(1000 * (time.perf_counter() - t0))
            sent.append(statements[0] - before)
            if (i + 1) % store.block == 0:
                block_ms.append(ms[-1])
            if ack.next_frame is None:
                break
        assert len(store.labels("me")) == len(ms)
    others = [m for i, m in enumerate(ms) if (i + 1) % 25]
    return {"n": len(ms), "p50": statistics.median(ms), "p95": percentile(ms, 95),
            "block": statistics.mean(block_ms) if block_ms else float("nan"), "other": statistics.mean(others),
            "statements": statistics.median(sent), "block_statements": max(sent)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=1300)
    parser.add_argument("--labelled", type=int, default=1000)
    parser.add_argument("--labels", type=int, default=200)
    parser.add_argument("--postgres", action="store_true")
    a = parser.parse_args()
    server = None
    with tempfile.TemporaryDirectory(prefix="cellkit-store-bench-") as tmp:
        runs = [("sqlite (WAL)", f"sqlite:///{Path(tmp) / 'labels.db'}")]
        if a.postgres:
            sys.path.insert(0, str(REPO / "tests"))
            from postgres_server import start_or_exit

            server = start_or_exit()
            runs.append(("postgresql (loopback)", server.url))
        try:
            for name, url in runs:
                r = measure(url, a.frames, a.labelled, a.labels)
                print(f"{name:22s} label: p50 {r['p50']:5.2f} ms  p95 {r['p95']:5.2f} ms · with a new block "
                      f"{r['block']:5.2f} ms, others {r['other']:5.2f} ms · statements per label {r['statements']:.0f} "
                      f"(with a new block {r['block_statements']}) · {r['n']} labels after {a.labelled} of "
                      f"{a.frames} frames labelled", flush=True)
        finally:
            if server is not None:
                server.stop()


if __name__ == "__main__":
    main()
