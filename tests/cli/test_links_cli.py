"""`cellkit detect` and `cellkit serve calibrate` on a session with links: nothing outside it is read, and the
warning names the link and where it points."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest


@pytest.fixture
def linked(tmp_path):
    """A two-camera session whose cam1 holds a PNG-named link to a file outside it, and a camera folder
    ``cam3`` that is a link outside; ``cam2/2000.png`` links to a file inside."""
    root = tmp_path / "session"
    for cam in ("cam1", "cam2"):
        (root / cam).mkdir(parents=True)
        for t in (1000, 1500):
            cv2.imwrite(str(root / cam / f"{t}.png"), np.full((24, 32), 128, np.uint8))
    elsewhere = tmp_path / "elsewhere"
    (elsewhere / "cam3").mkdir(parents=True)
    (elsewhere / "hostname").write_text("a system file, no PNG\n")
    cv2.imwrite(str(elsewhere / "cam3" / "1000.png"), np.full((24, 32), 128, np.uint8))
    (root / "cam1" / "2000.png").symlink_to(elsewhere / "hostname")
    (root / "cam2" / "2000.png").symlink_to("1000.png")
    (root / "cam3").symlink_to(elsewhere / "cam3", target_is_directory=True)
    return root, elsewhere


def test_detect_skips_links_outside_with_a_warning_and_never_opens_them(cli, linked, tmp_path):
    root, elsewhere = linked
    out = tmp_path / "detections.json"
    rc, stdout, err = cli("detect", root, "--board", "7x4", "--square", "30", "--jobs", "1", "--out", out)
    assert rc == 0, err
    link = root / "cam1" / "2000.png"
    assert f"warning: {link}: not read (a link to {elsewhere / 'hostname'}, outside the session folder" in err
    assert f"warning: {root / 'cam3'}: not read (a link to {elsewhere / 'cam3'}" in err
    assert "not a PNG" not in stdout + err and "unreadable" not in stdout
    doc = json.loads(out.read_text())
    assert doc["cameras"] == ["cam1", "cam2"]
    files = [Path(v["file"]) for views in doc["views"].values() for v in views]
    assert link not in files and root / "cam2" / "2000.png" in files  # a link inside still works
    assert not [f for f in files if "elsewhere" in str(f)]


def test_serve_prints_what_the_session_reader_skipped(cli, linked, monkeypatch):
    import panel as pn

    import cellkit.widgets.calib.review_page as review_page

    root, elsewhere = linked
    monkeypatch.setattr(review_page, "warm_review", lambda root: None)
    monkeypatch.setattr(pn, "serve", lambda *args, **kwargs: None)
    rc, _, err = cli("serve", "calibrate", root, "--no-3d")
    assert rc == 0, err
    assert f"warning: {root / 'cam1' / '2000.png'}: not read (a link to {elsewhere / 'hostname'}" in err
