"""View-selection inspector: frame-step time with six views, in Python and in headless Chromium.

    python benchmarks/views_app.py [--steps 20] [--frames-per-zone 10] [--no-browser]

The synthetic people cell (six 1280 x 720 cameras, 3 users x 4 zones x ``--frames-per-zone`` frames),
scored by held-out forests (10 trees, 3 folds), in two variants: no pictures (six empty canvases, as
`cellkit synth --kind people` writes it) and with a 1280 x 720 JPEG per camera and frame.

1. In Python: `ViewSelectionInspector.step(1)` until every view, the bars, the timeline cursor and the 3-D
   skeleton are updated (one frame's work on the server). "cold": prefetching off, every step reads,
   resizes, draws and encodes six pictures; "prefetched": steps at a person's pace (every 250 ms), the
   next frames prepared in the background.
2. In the browser: from the ArrowRight key press (page-wide hotkey) to the new pictures decoded and
   painted (performance.now() around the key event, a MutationObserver on the views, img.decode(), one
   animation frame), served in this process on a free loopback port; once with the pictures inside the
   page's messages (data URLs, as in a notebook or under ``panel serve apps/views.py``) and once over the
   tile route (`cellkit.widgets.people.views.tile_route`, as ``cellkit serve views`` serves it: the browser
   fetches the next frames' pictures ahead). An older commit without the route measures the first only.
Target (issue #8): step < 100 ms with six views.
"""

from __future__ import annotations

import argparse
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]

STEP_JS = """
(views) => new Promise((resolve) => {
  const before = views.querySelector('img') && views.querySelector('img').src;
  const t0 = performance.now();
  const done = async () => {
    const imgs = [...views.querySelectorAll('img')];
    if (!imgs.length || imgs[0].src === before) return;
    observer.disconnect();
    await Promise.all(imgs.map((i) => i.decode()));
    requestAnimationFrame(() => resolve(performance.now() - t0));
  };
  const observer = new MutationObserver(() => { done(); });
  observer.observe(views, {childList: true, subtree: true, attributes: true});
  document.dispatchEvent(new KeyboardEvent('keydown', {key: 'ArrowRight', bubbles: true}));
})
"""


def make_session(root: Path, frames_per_zone: int, pictures: bool) -> Path:
    from cellkit.core.synth.people import synthesize_people
    from cellkit.io.synth.people import write_people_dataset

    data = synthesize_people(seed=0, n_users=3, frames_per_zone=frames_per_zone)
    write_people_dataset(root, data)
    if pictures:
        rng = np.random.default_rng(0)
        base = cv2.resize(rng.integers(0, 255, (45, 80, 3), dtype=np.uint8), (1280, 720), interpolation=cv2.INTER_CUBIC)
        for c, cam in enumerate(data.names):
            (root / cam).mkdir()
            for frame in data.frames:
                img = np.roll(base, 7 * int(frame) + 90 * c, axis=1)
                cv2.putText(img, f"{cam} {frame}", (40, 80), cv2.FONT_HERSHEY_SIMPLEX, 2, (255, 255, 255), 3)
                cv2.imwrite(str(root / cam / f"{int(frame):06d}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    return root


def inspector_class():
    """The inspector, where the measured tree has it (`benchmarks/versus.py` runs commits before
    widgets/people/ was split into views/ and zones/)."""
    try:
        from cellkit.widgets.people.views.view_selection_inspector import ViewSelectionInspector
    except ImportError:
        from cellkit.widgets.people.view_selection_inspector import ViewSelectionInspector
    return ViewSelectionInspector


def stats(ms: list[float]) -> str:
    ms = sorted(ms)
    p95 = ms[min(len(ms) - 1, int(round(0.95 * (len(ms) - 1))))]
    return f"p50 {statistics.median(ms):6.1f} ms   p95 {p95:6.1f} ms   max {ms[-1]:6.1f} ms"


def python_steps(session, scores, steps: int, prefetch: bool, pause: float) -> list[float]:
    ViewSelectionInspector = inspector_class()
    insp = ViewSelectionInspector(session=session, scores=scores, prefetch=prefetch, hotkeys=False)
    insp.__panel__().get_root()  # the bokeh models exist, as on a page
    out = []
    for _ in range(steps):
        time.sleep(pause)
        t = time.perf_counter()
        insp.step(1)
        out.append(1000 * (time.perf_counter() - t))
    return out


def browser_steps(session, scores, steps: int, route: bool = False) -> list[float]:
    import panel as pn
    from playwright.sync_api import sync_playwright

    ViewSelectionInspector = inspector_class()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    extra, options = {}, {}
    if route:
        from cellkit.widgets.people.views.tile_route import tile_patterns

        extra, options = dict(extra_patterns=tile_patterns()), dict(tile_route=True)
    pn.serve({"/": lambda: ViewSelectionInspector(session=session, scores=scores, **options)}, port=port,
             address="127.0.0.1", threaded=True, show=False, websocket_origin=[f"127.0.0.1:{port}"], **extra)
    time.sleep(1.0)
    out = []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1500, "height": 1000})
            page.goto(f"http://127.0.0.1:{port}/")
            page.locator(".ck-view img").first.wait_for(timeout=60_000)
            views = page.locator(".ck-views").element_handle()
            for _ in range(2):  # warm-up
                page.evaluate(STEP_JS, views)
            for _ in range(steps):
                time.sleep(0.25)
                out.append(page.evaluate(STEP_JS, views))
            browser.close()
    finally:
        pn.state.kill_all_servers()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--frames-per-zone", type=int, default=10)
    parser.add_argument("--no-browser", action="store_true")
    args = parser.parse_args()
    from cellkit.core.people.operator import operator_keypoints
    from cellkit.core.people.view_scores import score_views
    from cellkit.io.people.people_session import read_people_session

    import importlib.util
    import os

    try:  # (older commits have no tile route, nor a views/ package)
        has_route = importlib.util.find_spec("cellkit.widgets.people.views.tile_route") is not None
    except ModuleNotFoundError:
        has_route = False
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for pictures in (False, True):
            root = make_session(Path(tmp) / ("pictures" if pictures else "canvases"), args.frames_per_zone, pictures)
            session = read_people_session(root)
            kp = operator_keypoints(session.keypoints.people, list(session.cameras), list(session.frames),
                                    session.keypoints.schema)
            labelled, has, users = session.labelled()
            scores = score_views(kp, session.cameras, labelled, has, users, n_folds=3, n_estimators=10)
            name = "six 1280x720 JPEG pictures" if pictures else "six empty canvases"
            rows.append((f"{name}, Python, cold", python_steps(session, scores, args.steps, False, 0.0)))
            if pictures:
                rows.append((f"{name}, Python, prefetched", python_steps(session, scores, args.steps, True, 0.25)))
            if not args.no_browser:
                rows.append((f"{name}, browser, in the messages", browser_steps(session, scores, args.steps)))
                if has_route:
                    rows.append((f"{name}, browser, tile route", browser_steps(session, scores, args.steps, True)))
        print(f"\nframe step, {len(session.frames)} frames, 6 cameras ({args.steps} steps each)")
        for label, ms in rows:
            print(f"{label:<56}{stats(ms)}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
