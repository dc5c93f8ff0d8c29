"""The 3-D rig page (``?view=rig``) in headless Chromium, on a five-camera session: every camera's name is
in the vtk.js scene next to its camera, the frusta are small next to the camera spacing, there is a floor
under the boards, the highlight follows the picker, and vtk.js draws the page without a flood of WebGL warnings."""

from __future__ import annotations

import numpy as np
import pytest
from ui_support import ConsoleLog, free_port, listens, screenshot, wait_for

pytestmark = pytest.mark.ui

# Every actor of the page's vtk.js renderer: number of points, bounds (mm) and colour (0-1). Panel draws
# into shadow DOM, so walk Bokeh's views to the VTK pane's render window.
SCENE_JS = """
() => {
  const views = [], seen = new Set();
  const walk = (v) => { if (!v || seen.has(v)) return; seen.add(v); views.push(v);
                        for (const c of (v.child_views ?? [])) walk(c); };
  for (const r of (window.Bokeh?.index?.roots ?? [])) walk(r);
  const vtk = views.find((v) => v._vtk_renwin && v._vtk_renwin.getRenderer());
  if (!vtk) return null;
  return vtk._vtk_renwin.getRenderer().getActors()
    .map((a) => ({n: a.getMapper()?.getInputData()?.getNumberOfPoints() ?? 0, bounds: a.getBounds(),
                  color: a.getProperty().getColor()}))
    .filter((a) => a.n > 0);
}
"""


@pytest.fixture(scope="module")
def five_cameras(tmp_path_factory):
    """Five cameras on an arc in front of the board, calibrated once (a stored run with board poses)."""
    from rig_session import ARC5, write_rig_session

    from cellkit.io.calib.review import ReviewSession

    root = write_rig_session(tmp_path_factory.mktemp("rig5") / "arc5", n_sets=12, centers=ARC5)
    ReviewSession.open(root).calibrate()
    return root


@pytest.fixture
def rig_url(five_cameras):
    import panel as pn

    from cellkit.widgets.calib.review_page import calibrate_app

    pn.extension("vtk")
    port = free_port()
    pn.serve({"/": lambda: calibrate_app(five_cameras, poll_ms=0)}, port=port, address="127.0.0.1", threaded=True,
             show=False, websocket_origin=[f"127.0.0.1:{port}"])
    wait_for(lambda: listens(port), timeout=20, what="the server to listen")
    return f"http://127.0.0.1:{port}/?view=rig"


def _expected_scene(root):
    """The scene the page builds, built here from the same stored run (off screen, no browser)."""
    from cellkit.io.calib.review import ReviewSession
    from cellkit.widgets.calib.rig_view import RigView3D

    stored, _ = ReviewSession.open(root).latest_run()
    return stored.calibration, RigView3D(calibration=stored.calibration, board_R=stored.board_R,
                                         board_t=stored.board_t, camera=stored.calibration.names[0])


def _webgl_warnings(page) -> list[str]:
    """Every WebGL message the page logs from now on (Chromium prefixes them ``[.WebGL-0x...]``)."""
    seen: list[str] = []
    page.on("console", lambda m: seen.append(m.text) if "WebGL" in m.text else None)
    return seen


def _bounds(points: np.ndarray) -> np.ndarray:
    return np.c_[points.min(axis=0), points.max(axis=0)].ravel()


def _actor_like(actors: list[dict], points: np.ndarray) -> dict | None:
    """The browser actor with the same number of points and the same bounds as ``points``."""
    want = _bounds(points)
    for actor in actors:
        if actor["n"] == len(points) and np.allclose(actor["bounds"], want, atol=1e-2 + 1e-5 * np.abs(want).max()):
            return actor
    return None


def _rgb(hex_color: str) -> list[float]:
    return [int(hex_color[i:i + 2], 16) / 255.0 for i in (1, 3, 5)]


def test_every_camera_is_named_in_the_browser_scene_and_the_highlight_follows_the_picker(rig_url, five_cameras, page):
    from cellkit.widgets.calib.rig_view import CAMERA, SELECTED

    log = ConsoleLog(page)
    webgl = _webgl_warnings(page)
    calib, expected = _expected_scene(five_cameras)
    page.goto(rig_url)
    page.locator(".ck-rig-note", has_text="5 cameras").wait_for(timeout=60_000)
    n_actors = len(expected.actor_names)
    actors = wait_for(lambda: (lambda s: s if s and len(s) == n_actors else None)(page.evaluate(SCENE_JS)),
                      timeout=60, what=f"the vtk.js scene with its {n_actors} actors")
    centers = np.array([c.center for c in calib.cameras])
    spacing = np.linalg.norm(centers[:, None] - centers[None], axis=-1)
    np.fill_diagonal(spacing, np.inf)
    for cam, nearest in zip(calib.cameras, spacing.min(axis=1)):
        label = _actor_like(actors, expected.actor_points(f"label:{cam.name}"))
        assert label is not None, f"the name of {cam.name} is not in the browser's scene"
        assert expected.label_text(f"label:{cam.name}") == cam.name
        middle = np.reshape(label["bounds"], (3, 2)).mean(axis=1)
        assert np.linalg.norm(middle - cam.center) < 0.5 * nearest  # by its own camera
        frustum = _actor_like(actors, expected.actor_points(f"camera:{cam.name}"))
        assert frustum is not None, f"the frustum of {cam.name} is not in the browser's scene"
        assert np.linalg.norm(np.diff(np.reshape(frustum["bounds"], (3, 2)), axis=1)) < 0.5 * nearest
        color = SELECTED if cam.name == calib.names[0] else CAMERA
        assert label["color"] == pytest.approx(_rgb(color), abs=1e-3)
    assert _actor_like(actors, expected.actor_points("floor")) is not None
    assert log.errors == []
    # A translucent actor made vtk.js's first render, before Panel's pane had its size, warn once per draw
    # call ("Framebuffer is incomplete: Attachment has zero size", 256 of them); now only Chromium's own
    # note on reading pixels back in software ("GPU stall due to ReadPixels", four at most) is left.
    page.wait_for_timeout(1000)
    assert not [w for w in webgl if "zero size" in w or "not positive" in w], webgl[:3]
    assert len(webgl) <= 8, webgl

    other = calib.names[2]
    page.locator("select").first.select_option(other)
    label_points = expected.actor_points(f"label:{other}")
    wait_for(lambda: (lambda a: a is not None and np.allclose(a["color"], _rgb(SELECTED), atol=1e-3))(
        _actor_like(page.evaluate(SCENE_JS) or [], label_points)), timeout=30, what=f"{other}'s name highlighted")
    page.wait_for_timeout(500)
    assert log.errors == []
    # Last, and unchecked: a full-page screenshot resizes the window, and Panel 1.9's vtk.js render window
    # keeps a window-resize listener after the scene is re-sent (it throws then; not cellkit's to fix).
    screenshot(page, "rig_page_five_cameras")
