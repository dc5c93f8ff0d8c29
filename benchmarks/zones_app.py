"""Zones app in headless Chromium: key press -> label committed -> acknowledged in the page, on loopback.

    python benchmarks/zones_app.py [--presses 100] [--users 4] [--frames-per-zone 25] [--db URL] [--postgres]
    python benchmarks/zones_app.py --presses 1000 --kills 2     # nothing lost across server kills

Serves ``cellkit serve zones`` on a synthetic people session (``--users`` x 4 zones x
``--frames-per-zone`` frames, by default enough for every press to label a new frame; six cameras,
skeletons only) as a separate process, opens the page as one
annotator and presses zone keys one at a time, the way a person labels: each press waits for its
acknowledgement before the next (plus a 150 ms pause: the next frame's tiles arrive in the meantime).
The round trip is measured inside the page (`KeyListener`: performance.now() at keydown -> the
acknowledgement message, which the server sends only after the label's transaction committed), so it
includes the websocket both ways, the SQLite (or PostgreSQL) commit with the hand-out of the next frame,
and the browser's message handling. Afterwards every acknowledged label is checked in the store, and
the page is reloaded to see that it shows as many labels of the annotator as the store holds.
``--postgres`` starts a private PostgreSQL server (tests/postgres_server.py) and measures it too.
The peer ("floor") is the same `KeyListener` on an otherwise empty page that acknowledges each press at
once, without a store: what Panel and the websocket cost by themselves on this machine.
Target (issue #8): p95 < 50 ms. ``--kills K`` runs `kill_run` instead (see there).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import random
import re
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def serve(root: Path, db: str | None, log: Path, port: int | None = None) -> tuple[subprocess.Popen, int]:
    port = port or free_port()
    command = [sys.executable, "-m", "cellkit", "serve", "zones", str(root), "--port", str(port)]
    command += ["--db", db] if db else []
    proc = subprocess.Popen(command, stdout=log.open("ab"), stderr=subprocess.STDOUT,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    end = time.monotonic() + 120
    while time.monotonic() < end:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return proc, port
        except OSError:
            if proc.poll() is not None:
                raise SystemExit(log.read_text())
            time.sleep(0.1)
    raise SystemExit("the app did not start")


def percentile(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q / 100 * (len(values) - 1))))]


@contextlib.contextmanager
def labeler_page(port: int, annotator: str):
    """Headless Chromium on the zones page of ``annotator``, its first tile drawn."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1500, "height": 1000})
        page.goto(f"http://127.0.0.1:{port}/?annotator={annotator}")
        page.locator(".ck-tile").first.wait_for(timeout=120_000)
        try:
            yield page
        finally:
            browser.close()


def stored_labels(root: Path, db: str | None, annotator: str) -> dict:
    """The annotator's labels in the session's store, {frame: zone}."""
    from cellkit.io.people.label_store import LabelStore

    url = db or f"sqlite:///{(root / '.cellkit' / 'labels.db').resolve()}"
    with LabelStore(url, root.resolve().name) as store:
        return store.labels(annotator)


def measure(root: Path, db: str | None, presses: int, annotator: str) -> dict:
    proc, port = serve(root, db, root.parent / f"serve-{annotator}.log")
    try:
        with labeler_page(port, annotator) as page:
            time.sleep(1.0)
            for i in range(presses):
                page.keyboard.press(str(1 + i % 4))
                page.wait_for_function(f"(window.cellkitKeyAcks || []).length > {i}", timeout=20_000)
                time.sleep(0.15)
            acks = page.evaluate("window.cellkitKeyAcks")
            page.reload()  # what the page shows after a reload: the annotator's count, from the store
            page.locator(".ck-status-text", has_text="you: ").wait_for(timeout=120_000)
            shown = int(re.search(r"you: (\d+) labelled", page.locator(".ck-status-text").inner_text()).group(1))
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(20)
    stored = stored_labels(root, db, annotator)
    saved = [a["status"] for a in acks if "✓ saved" in a["status"]]
    ms = [a["ms"] for a in acks]
    return {"n": len(ms), "p50": statistics.median(ms), "p95": percentile(ms, 95), "max": max(ms),
            "saved": len(saved), "in_store": len(stored), "after_reload": shown}


def kill_run(root: Path, db: str | None, presses: int, kills: int, annotator: str, pause: float = 3.0) -> dict:
    """Press zone keys at 20 per second in runs of 100 (``pause`` s apart), without waiting for acknowledgements,
    while the server is SIGKILLed ``kills`` times (evenly spread; each time started again 1.5 s later on the
    same port and database, keys going on meanwhile; the page reloads itself at the next pause); then wait
    for the page to have sent everything and compare the store with the keys pressed: every press should be
    one label, in order, none lost and none doubled."""
    log = root.parent / f"serve-{annotator}.log"
    proc, port = serve(root, db, log)
    at = {round(presses * (k + 1) / (kills + 1)) for k in range(kills)}
    rng = random.Random(0)  # not periodic: a lost or doubled run of keys cannot line up again
    keys = "".join(rng.choice("1234") for _ in range(presses))
    restart = None
    try:
        with labeler_page(port, annotator) as page:
            for i, key in enumerate(keys):
                if i in at:
                    proc.send_signal(signal.SIGKILL)
                    proc.wait(20)
                    restart = time.monotonic() + 1.5
                if restart is not None and time.monotonic() >= restart:
                    proc, _ = serve(root, db, log, port)
                    restart = None
                page.keyboard.press(key)
                time.sleep(pause if i % 100 == 99 else 0.05)  # runs of 100 keys, as a person labels
            if restart is not None:
                time.sleep(max(0.0, restart - time.monotonic()))
                proc, _ = serve(root, db, log, port)
            end = time.monotonic() + 120
            while time.monotonic() < end:
                try:
                    b = page.locator(".ck-keys")
                    if b.get_attribute("data-online", timeout=1000) == "true" and \
                            b.get_attribute("data-pending", timeout=1000) == "0":
                        break
                except Exception:  # reloading
                    pass
                time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(20)
    stored = "".join(z for _, z in sorted(stored_labels(root, db, annotator).items()))
    lost = max(0, len(keys) - len(stored))
    return {"presses": len(keys), "labels": len(stored), "in_order": stored == keys, "lost": lost,
            "extra": max(0, len(stored) - len(keys))}


def floor(presses: int) -> dict:
    """The same key component on an empty page, acknowledging at once (no store, no tiles)."""
    import panel as pn
    from playwright.sync_api import sync_playwright

    from cellkit.widgets.keyboard import KeyListener

    def app():
        keys = KeyListener(keys=list("1234"))
        keys.param.watch(lambda e: keys.acknowledge(keys.seq, f"press {keys.seq}"), "presses")
        return pn.Column(keys)

    port = free_port()
    pn.serve({"/": app}, port=port, address="127.0.0.1", threaded=True, show=False,
             websocket_origin=[f"127.0.0.1:{port}"])
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page()
            page.goto(f"http://127.0.0.1:{port}/")
            page.locator(".ck-keys").wait_for(timeout=60_000)
            time.sleep(1.0)
            for i in range(presses):
                page.keyboard.press(str(1 + i % 4))
                page.wait_for_function(f"(window.cellkitKeyAcks || []).length > {i}", timeout=20_000)
                time.sleep(0.15)
            ms = page.evaluate("window.cellkitKeyLatencies")
            browser.close()
    finally:
        pn.state.kill_all_servers()
    return {"n": len(ms), "p50": statistics.median(ms), "p95": percentile(ms, 95), "max": max(ms)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--presses", type=int, default=100)
    parser.add_argument("--users", type=int, default=4)
    parser.add_argument("--frames-per-zone", type=int, default=0,
                        help="default: enough for every press to label a frame of its own (at least 25)")
    parser.add_argument("--db", default=None, help="measure this database instead of the session's SQLite file")
    parser.add_argument("--postgres", action="store_true", help="also measure a private PostgreSQL server")
    parser.add_argument("--kills", type=int, default=0, help="instead: a scripted run of --presses keys with this "
                        "many server kills in it (issue #19: nothing lost in 1,000 presses with two kills)")
    parser.add_argument("--pause", type=float, default=3.0, help="with --kills: seconds between runs of 100 keys")
    args = parser.parse_args()
    from cellkit.core.synth.people import synthesize_people
    from cellkit.io.synth.people import write_people_dataset

    folder = Path(tempfile.mkdtemp(prefix="cellkit-zones-bench-"))
    server = None
    try:
        root = folder / "cell"
        per_zone = args.frames_per_zone or max(25, -(-args.presses // (4 * args.users)))
        data = synthesize_people(seed=0, n_users=args.users, frames_per_zone=per_zone)
        write_people_dataset(root, data)
        print(f"session: {len(data.frames)} frames x {len(data.cameras)} cameras; {os.cpu_count()} cores; "
              f"load {os.getloadavg()[0]:.1f}")
        if args.kills:
            r = kill_run(root, args.db, args.presses, args.kills, "killrun", args.pause)
            print(f"{r['presses']} presses ({args.pause:g} s pause every 100) with {args.kills} server kills: "
                  f"{r['labels']} labels in the store, "
                  f"{'in the order pressed' if r['in_order'] else 'NOT in the order pressed'}; lost {r['lost']}, "
                  f"extra {r['extra']}")
            return
        runs = [("sqlite (SESSION/.cellkit/labels.db)" if args.db is None else args.db, args.db)]
        if args.postgres:
            sys.path.insert(0, str(REPO / "tests"))
            from postgres_server import start_or_exit

            server = start_or_exit()
            runs.append(("postgresql (loopback)", server.url))
        for i, (name, db) in enumerate(runs):
            r = measure(root, db, args.presses, f"bench{i}")
            print(f"{name:38s} key -> committed -> acknowledged: p50 {r['p50']:6.1f} ms  p95 {r['p95']:6.1f} ms  "
                  f"max {r['max']:6.1f} ms  ({r['n']} presses; {r['saved']} acknowledged as saved, "
                  f"{r['in_store']} in the store, {r['after_reload']} shown after a reload)")
        r = floor(args.presses)
        print(f"{'floor: KeyListener alone, no store':38s} key -> acknowledged:              p50 {r['p50']:6.1f} ms  "
              f"p95 {r['p95']:6.1f} ms  max {r['max']:6.1f} ms  ({r['n']} presses)")
        print(f"load average after the run: {os.getloadavg()[0]:.1f}")
    finally:
        if server is not None:
            server.stop()
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
