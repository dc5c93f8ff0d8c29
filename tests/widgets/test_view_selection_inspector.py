"""ViewSelectionInspector without a browser: stepping, threshold, timeline against the label files, drawn
skeletons, scoring on open, Pose2Sim's trial with its videos, and the served page's opening."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from cellkit.core.people.view_scores import ViewScores
from cellkit.core.synth.people import synthesize_people
from cellkit.io.people.keypoints import read_labels, read_zone_map, write_openpose_json
from cellkit.io.people.people_session import read_people_session
from cellkit.io.synth.people import write_people_dataset
from cellkit.widgets.people.views._skeletons import CANVAS, OTHERS, confidence_color
from cellkit.widgets.people.views.view_selection_inspector import ViewSelectionInspector
from cellkit.widgets.people.views.views_page import ViewsJob, ViewsOptions, views_app

SAMPLE = Path(__file__).parents[2] / "sample_data"


@pytest.fixture(scope="module")
def cell_root(tmp_path_factory) -> Path:
    data = synthesize_people(seed=5, n_users=2, frames_per_zone=4)  # 2 users x 4 zones x 4 = 32 frames
    return write_people_dataset(tmp_path_factory.mktemp("views") / "cell", data)


@pytest.fixture(scope="module")
def cell(cell_root):
    return read_people_session(cell_root)


def fixed_scores(session, seed: int = 0) -> ViewScores:
    labelled, has, _ = session.labelled()
    proba = np.random.default_rng(seed).random((len(session.frames), len(session.cameras)))
    return ViewScores(session.cameras, proba, labelled, has, "fixed for the test")


def test_on_the_tile_route_a_view_is_a_url_and_the_next_frames_are_named_ahead(cell):
    import gc

    import cv2

    from cellkit.widgets.people.views import tile_route
    from cellkit.widgets.people.views._tile_maker import TileMaker

    insp = ViewSelectionInspector(session=cell, scores=fixed_scores(cell), hotkeys=False, tile_route=True)
    insp.step(3)  # no server (a notebook): the pictures stay data URLs, nothing is named ahead
    shown = json.loads(insp._views.frame)
    assert all(t["src"].startswith("data:image/jpeg;base64,") for t in shown["tiles"]) and shown["ahead"] == []
    kp = insp._kp
    maker = TileMaker(cell, kp, 290, route=True)  # as a served inspector makes it
    token, n = maker.token, len(cell.cameras)
    assert maker.url(1, 3) == tile_route.tile_url(token, 1, 3) == f"cellkit-tiles/{token}/1/3.jpg"
    assert maker.ahead_urls(31) == [tile_route.tile_url(token, c, f) for f in (0, 1, 30) for c in range(n)]  # wraps
    served = tile_route._MAKERS[token].jpeg(1, 3)  # what GET .../<token>/1/3.jpg answers
    picture = cv2.cvtColor(cv2.imdecode(np.frombuffer(served, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert np.abs(picture.astype(int) - maker.picture(1, 3)).mean() < 4  # the same view, JPEG-coded
    maker.prefetch([4, 5], also=lambda f: None)  # its worker must let it go between jobs
    del maker, served
    deadline = time.monotonic() + 10
    while token in tile_route._MAKERS and time.monotonic() < deadline:
        time.sleep(0.1)
        gc.collect()
    assert token not in tile_route._MAKERS  # the route forgets a page's pictures with the page


def test_stepping_changes_the_frame_the_views_and_the_3d_skeleton(cell):
    insp = ViewSelectionInspector(session=cell, scores=fixed_scores(cell), hotkeys=False)
    insp.__panel__().get_root()
    assert insp.status == "ready" and insp.frame == cell.frames[0]
    assert insp.status_text.startswith("frame 0 (1 of 32) · selected")
    before, joints = insp.tile_image("cam1"), insp.lifted_joints()
    insp.step(1)
    assert insp.frame == cell.frames[1] and insp.status_text.startswith("frame 1 (2 of 32)")
    assert not np.array_equal(before, insp.tile_image("cam1"))
    assert np.isfinite(insp.lifted_joints()).all(axis=1).sum() >= 12 and not np.allclose(joints, insp.lifted_joints())
    insp.step(-2)
    assert insp.frame_index == 31  # wraps round
    insp.jump_to_frame(cell.frames[10])
    assert insp.frame_index == 10 and insp.status_text.startswith("frame 10 (11 of 32)")
    # the pause is final: a playback step the browser sent before the pause reached it is dropped
    insp.play(True)
    insp._player.value = 11  # the browser's playback steps move the frame while playing
    assert insp.frame_index == 11
    insp.play(False)
    insp._player.value = 12
    assert insp.frame_index == 11 and insp._player.value == 11  # dropped, and the player put back
    assert not {"previous", "next", "first", "last"} & set(insp._player.visible_buttons)  # no stepping by the player
    insp.step(2)  # keys (and the timeline) still step while paused
    assert insp.frame_index == 13 and insp._player.value == 13


def test_the_threshold_changes_the_selection(cell):
    scores = fixed_scores(cell, seed=1)
    insp = ViewSelectionInspector(session=cell, scores=scores, hotkeys=False)
    np.testing.assert_array_equal(insp.selected, scores.proba > 0.5)
    insp.threshold = 0.8
    np.testing.assert_array_equal(insp.selected, scores.proba > 0.8)
    chosen = [c for c, p in zip(cell.cameras, scores.proba[0]) if p > 0.8]
    assert f"selected {', '.join(chosen) or 'none'} ·" in insp.status_text
    insp.param.update(threshold=0.2, top_k=1)
    assert insp.selected.sum(axis=1).max() == 1
    np.testing.assert_array_equal(insp.selected.argmax(axis=1)[insp.selected.any(axis=1)],
                                  scores.proba.argmax(axis=1)[insp.selected.any(axis=1)])


def test_timeline_disagreements_match_the_label_files_against_the_selection(cell, cell_root):
    scores = fixed_scores(cell, seed=2)
    insp = ViewSelectionInspector(session=cell, scores=scores, hotkeys=False)
    labels, zones = read_labels(cell_root / "labels.csv"), read_zone_map(cell_root / "zones.json")
    labelled = np.array([[cam in zones[labels[f][1]] for cam in cell.cameras] for f in cell.frames])
    for threshold in (0.3, 0.5, 0.75):
        insp.threshold = threshold
        expected = [f for f, row, lab in zip(cell.frames, scores.proba > threshold, labelled) if (row != lab).any()]
        assert expected and insp.disagreements == expected
        assert insp.timeline_marks() == expected  # what the timeline draws
    insp.frame_index = 0
    insp.step_disagreement(1)
    assert insp.frame == min(f for f in expected if f > cell.frames[0])
    assert "disagrees with the labels" in insp.status_text


def _circle(n: int, center, radius: float, conf) -> np.ndarray:
    a = 2 * np.pi * np.arange(n) / n
    return np.column_stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a), np.broadcast_to(conf, n)])


@pytest.fixture
def drawn_session(tmp_path):
    """Two cameras, three frames: the operator's joints on a big circle (confidence 0.1 + 0.05 j, the right
    wrist missing in camera A's first frame), a small bystander beside it; no calibration, no pictures."""
    root = tmp_path / "drawn"
    operator = _circle(18, (150, 150), 100, 0.1 + 0.05 * np.arange(18))
    bystander = _circle(18, (380, 60), 20, 0.9)
    for cam in ("A", "B"):
        for frame in range(3):
            op = operator + [frame * 4, 0, 0]
            if cam == "A" and frame == 0:
                op = op.copy()
                op[4] = 0
            write_openpose_json(root / "KP" / cam / f"{frame:06d}.json", np.stack([bystander, op]))
    return root, operator


def test_the_operator_is_drawn_with_its_joints_coloured_by_confidence_others_grey(drawn_session):
    root, operator = drawn_session
    session = read_people_session(root)
    insp = ViewSelectionInspector(session=session, hotkeys=False)
    assert insp.scores.source.startswith("confidence score")
    tile, scale = insp.tile_image("A"), insp.tile_scale("A")
    for j, (x, y, conf) in enumerate(operator):
        pixel = tile[int(round(y * scale)), int(round(x * scale))].tolist()
        if j == 4:  # the missing right wrist: nothing drawn where it would be
            assert pixel == [CANVAS] * 3
        else:
            assert pixel == list(confidence_color(conf)), f"joint {j}"
    bx, by = 380 * scale, 60 * scale
    assert tile[int(round(by)), int(round(bx + 20 * scale))].tolist() == list(OTHERS)
    assert insp.tile_image("B")[int(round(operator[4, 1] * scale)),
                                int(round(operator[4, 0] * scale))].tolist() == list(confidence_color(0.3))


def test_forests_are_trained_on_open_with_each_users_frames_held_out(cell):
    insp = ViewSelectionInspector(session=cell, n_folds=2, n_estimators=5, hotkeys=False)
    assert insp.status == "ready" and insp.scores.source == "forest, held out by user (2 folds, 5 trees)"
    assert insp.scores.proba.shape == (32, 6) and insp.scores.has_label.all()
    np.testing.assert_array_equal(insp.selected, insp.scores.proba > 0.5)


def test_pose2sim_trial_shows_its_video_frames_then_empty_canvases(tmp_path):
    session = read_people_session(SAMPLE / "pose2sim_trial",
                                  calibration=SAMPLE / "pose2sim_calibration" / "Calib_qualisys.toml")
    insp = ViewSelectionInspector(session=session, hotkeys=False)
    assert insp.tile_image("cam01").std() > 20  # a picture
    assert np.isfinite(insp.lifted_joints()).all(axis=1).sum() >= 14
    insp.jump_to_frame(50)  # past the ten frames the shipped videos keep
    assert (insp.tile_image("cam01") == CANVAS).mean() > 0.8


def test_the_page_opens_a_session_or_says_why_not(drawn_session, tmp_path):
    root, _ = drawn_session
    inspector = views_app(root).objects[0]  # the inspector's layout, headed by its title
    assert inspector.objects[0].object.startswith("### drawn · 2 cameras · 3 frames · 0 labelled · p from confidence")
    (tmp_path / "bad" / "KP" / "A").mkdir(parents=True)
    (tmp_path / "bad" / "KP" / "A" / "000000.json").write_text(json.dumps({"persons": []}))
    alert = views_app(tmp_path / "bad").objects[0]
    assert "Cannot open the people session" in alert.object and "000000.json" in alert.object


def test_the_drift_check_comes_after_the_session_opened_and_reports_where_it_stands(cell_root):
    job = ViewsJob(ViewsOptions(str(cell_root), n_folds=0, n_estimators=3))
    assert job.health_params()["checking"]  # before (and while) the check runs: the progress bar
    job.run()
    assert job.finished.is_set() and job.health_finished.is_set() and len(job.result) == 3
    params = job.health_params()
    assert not params["checking"] and params["message"] == ""
    assert len(params["report"].names) == len(job.result[0].cameras) == 6  # the synthetic cell's cameras


def test_a_click_on_the_timeline_jumps_to_the_frame_under_it(cell):
    insp = ViewSelectionInspector(session=cell, scores=fixed_scores(cell), hotkeys=False)
    view = insp._timeline.view
    view._handle_msg({"x": 12.4})  # what the page sends: the frame index (data x) under the click
    assert insp.frame_index == 12
    view._handle_msg({"x": 26.6})
    assert insp.frame_index == 27
    view._handle_msg({"x": 40.0})  # right of the last frame: nothing
    assert insp.frame_index == 27
    assert view.cursor == 27

