"""Calibration review app in headless Chromium: frame-step round trip, first page load, reopen.

    python benchmarks/app.py [--steps 15] [--sets 10]

1. Frame step on the six-camera grid (synthetic cell, 1280 x 720 captures, 2 rows x 6 cameras):
   from the click on "Next set" to the new tile pixels decoded and painted (measured inside the page:
   performance.now() around button.click(), a MutationObserver on the grid, img.decode(), one frame).
   "prefetched" steps at a person's pace (the curator prepares the next sets in the background);
   "cold" turns prefetching off, so every step loads, resizes and encodes six images: the peer.
2. First page load of the served app (`cellkit serve calibrate`) on a fresh copy of the sample session
   (detection included), a reload in the same server, and a reopen after a server restart (detection
   cache on disk), right away and after 5 s: goto -> every tile of the grid shown. Each load is a new
   browser context (nothing cached). The peer is `--no-3d` (no rig page at all), measured in the same run.
Targets (issue #3): step < 150 ms, first load < 5 s, reopen < 2 s.
"""

from __future__ import annotations

import argparse
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
REPO = Path(__file__).resolve().parents[1]

STEP_JS = """
([button, grid]) => new Promise((resolve) => {
  const before = grid.querySelector('img').src;
  const t0 = performance.now();
  const done = async () => {
    const img = grid.querySelector('img');
    if (!img || img.src === before) return false;
    observer.disconnect();
    await img.decode();
    requestAnimationFrame(() => resolve(performance.now() - t0));
    return true;
  };
  const observer = new MutationObserver(() => { done(); });
  observer.observe(grid, {childList: true, subtree: true, attributes: true});
  button.click();
})
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_http(url: str, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError(f"{url} did not answer in {timeout:.0f} s")


def grid_ready(page, n_tiles: int, timeout_ms: int = 120_000) -> None:
    page.locator(".ck-tile").first.wait_for(timeout=timeout_ms)
    end = time.monotonic() + timeout_ms / 1000
    while page.locator(".ck-tile img").count() < n_tiles and time.monotonic() < end:
        time.sleep(0.02)


def measure_steps(browser, url: str, n_steps: int, pause_s: float) -> list[float]:
    page = browser.new_page(viewport={"width": 1600, "height": 1000})
    page.goto(url)
    grid_ready(page, 12)
    time.sleep(1.0)  # let the first prefetch finish
    button = page.get_by_role("button", name="Next set ▶").element_handle()
    grid = page.locator(".ck-grid").element_handle()
    times = []
    for _ in range(n_steps):
        times.append(page.evaluate(STEP_JS, [button, grid]))
        time.sleep(pause_s)
    page.close()
    return times


def serve_grid(root: Path, prefetch: bool) -> str:
    import panel as pn

    from cellkit.io.calib.review import ReviewSession
    from cellkit.widgets.calib.calibration_review import CalibrationReview

    review = ReviewSession.open(root)

    def page():
        app = CalibrationReview(review=review, poll_ms=0, rig_3d=False)
        app.curator.prefetch = prefetch
        return app

    port = free_port()
    pn.serve({"/": page}, port=port, address="127.0.0.1", threaded=True, show=False,
             websocket_origin=[f"127.0.0.1:{port}"])
    url = f"http://127.0.0.1:{port}/"
    wait_http(url)
    return url


def start_cli(root: Path, port: int, log: Path, extra: tuple[str, ...] = ()) -> subprocess.Popen:
    with log.open("ab") as out:
        proc = subprocess.Popen([sys.executable, "-m", "cellkit", "serve", "calibrate", str(root), "--port", str(port),
                                 "--liveness", *extra], stdout=out, stderr=subprocess.STDOUT, cwd=REPO)
    wait_http(f"http://127.0.0.1:{port}/liveness")
    return proc


def timed_load(browser, url: str, n_tiles: int) -> float:
    page = browser.new_page(viewport={"width": 1600, "height": 1000})
    t0 = time.perf_counter()
    page.goto(url)
    grid_ready(page, n_tiles)
    elapsed = time.perf_counter() - t0
    page.close()
    return elapsed


def summary(name: str, ms: list[float]) -> str:
    ms = sorted(ms)
    p90 = ms[min(len(ms) - 1, int(0.9 * len(ms)))]
    return f"{name:<28} median {statistics.median(ms):6.1f} ms  p90 {p90:6.1f} ms  max {ms[-1]:6.1f} ms  (n={len(ms)})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=15)
    parser.add_argument("--sets", type=int, default=10, help="synchronised sets of the synthetic cell")
    parser.add_argument("--loads-only", action="store_true", help="skip the frame steps; time page loads only")
    args = parser.parse_args()
    import panel as pn
    from playwright.sync_api import sync_playwright

    from cellkit.io.synth.session import write_synth_session

    work = Path(tempfile.mkdtemp(prefix="cellkit-bench-app-"))
    try:
        t0 = time.perf_counter()
        cell = write_synth_session(work / "cell", seed=0, n_sets=max(args.sets, args.steps + 3), n_closeups=0)
        print(f"synthetic six-camera cell written in {time.perf_counter() - t0:.1f} s")
        pn.extension("vtk")
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            if not args.loads_only:
                frame_steps(browser, cell, args.steps)
            report_loads(browser, work)
            browser.close()
    finally:
        shutil.rmtree(work, ignore_errors=True)


def frame_steps(browser, cell: Path, n_steps: int) -> None:
    import panel as pn

    t0 = time.perf_counter()
    warm_url = serve_grid(cell, prefetch=True)
    print(f"detection of the cell (one-off, then cached): {time.perf_counter() - t0:.1f} s")
    warm = measure_steps(browser, warm_url, n_steps, pause_s=0.4)
    pn.state.kill_all_servers()
    cold = measure_steps(browser, serve_grid(cell, prefetch=False), n_steps, pause_s=0.4)
    pn.state.kill_all_servers()
    print("\nframe step, 2 rows x 6 cameras, click -> new pixels painted")
    print(summary("prefetched (person's pace)", warm))
    print(summary("cold (prefetch off, peer)", cold))
    print(f"cold / prefetched median: {statistics.median(cold) / statistics.median(warm):.1f}x")


def load_times(browser, work: Path, extra: tuple[str, ...] = ()) -> tuple[float, float, float, float]:
    """First load (detection included), reload, reopen right after a server restart, and reopen once the
    restarted server has warmed up, in s."""
    sample = work / ("stereo" + "".join(extra).replace("-", "_"))
    shutil.copytree(REPO / "sample_data" / "opencv_stereo", sample,
                    ignore=shutil.ignore_patterns(".cellkit", "__pycache__"))
    log = work / "serve.log"
    port = free_port()
    url = f"http://127.0.0.1:{port}/"
    proc = start_cli(sample, port, log, extra)
    try:
        first = timed_load(browser, url, 4)
        reload = timed_load(browser, url, 4)
    finally:
        proc.terminate()
        proc.wait(10)
    proc = start_cli(sample, port, log, extra)
    try:
        reopen = timed_load(browser, url, 4)
    finally:
        proc.terminate()
        proc.wait(10)
    proc = start_cli(sample, port, log, extra)
    try:
        time.sleep(5.0)  # the server's own warm-up (imports, cache, first build) done before anyone asks
        settled = timed_load(browser, url, 4)
    finally:
        proc.terminate()
        proc.wait(10)
    return first, reload, reopen, settled


def report_loads(browser, work: Path) -> None:
    import os

    print(f"\nload average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    default = load_times(browser, work)
    peer = load_times(browser, work, ("--no-3d",))
    print("served app (cellkit serve calibrate) on sample_data/opencv_stereo, goto -> grid shown")
    print(f"{'':34}{'default':>9}{'--no-3d (peer)':>16}")
    names = ("first load (detection included)", "reload, same server", "reopen after restart (cache)",
             "reopen, restarted server idle 5 s")
    for name, a, b in zip(names, default, peer):
        print(f"{name:<34}{a:8.2f}s{b:15.2f}s")
    print("targets: first load < 5 s, reopen < 2 s")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
