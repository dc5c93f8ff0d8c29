"""Synchronised views at video rate: background decoding, views side by side, tracking crops, `cellkit pose --track`."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from cellkit.core.errors import InputError
from cellkit.core.people.estimators import MoveNet, detect_tracked
from cellkit.core.people.operator import select_operator
from cellkit.io.people.keypoints import read_openpose_json
from cellkit.io.people.pose_inference import estimate_poses
from cellkit.io.people.view_stream import ViewPoses, read_views

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data"
VIDEOS = SAMPLE / "pose2sim_trial" / "videos"


@pytest.fixture(scope="module")
def movenet():
    return MoveNet((SAMPLE / "models" / "movenet_multipose_lightning_fp16.onnx").read_bytes())


def decoded(video: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(video))
    out = []
    while True:
        ok, bgr = capture.read()
        if not ok:
            return out
        out.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def test_read_views_gives_every_frame_of_every_video_in_step(tmp_path):
    videos = [VIDEOS / "cam01.mp4", VIDEOS / "cam03.mp4"]
    expected = [decoded(v) for v in videos]
    got = list(read_views(videos, ahead=2))
    assert len(got) == len(expected[0]) == 10
    for f, views in enumerate(got):
        for v in range(2):
            np.testing.assert_array_equal(views[v], expected[v][f])


def test_read_views_stops_cleanly_when_left_early_and_refuses_bad_videos(tmp_path):
    stream = read_views([VIDEOS / "cam02.mp4"] * 3, ahead=1)
    first = next(stream)
    assert len(first) == 3 and first[0].shape == (1920, 1080, 3)
    stream.close()                                   # the decoding thread is told to stop and is joined
    (tmp_path / "broken.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42 not a video")
    with pytest.raises(InputError, match="broken.mp4: the video cannot be opened"):
        next(read_views([VIDEOS / "cam01.mp4", tmp_path / "broken.mp4"]))


def test_view_poses_side_by_side_equals_one_at_a_time(movenet):
    frames = [decoded(VIDEOS / f"cam0{c}.mp4")[:3] for c in (1, 2, 3, 4)]
    with ViewPoses(movenet, 4, workers=2, track=None) as parallel:
        for f in range(3):
            views = [frames[c][f] for c in range(4)]
            got = parallel(views)
            for c, image in enumerate(views):
                people = movenet(image).keypoints
                np.testing.assert_array_equal(got[c], people[select_operator(people, "largest")])
    with pytest.raises(InputError, match="expected 4 views"):
        parallel(views[:2])


def test_view_poses_tracking_follows_detect_tracked_and_resets(movenet):
    frames = decoded(VIDEOS / "cam02.mp4")[:4]
    with ViewPoses(movenet, 1, workers=1, track=192) as poses:
        previous = None
        for image in frames:
            _, previous = detect_tracked(movenet, image, previous, crop_size=192)
            np.testing.assert_array_equal(poses([image])[0], previous)
        poses.reset()                                # a first frame again: the whole view
        people = movenet(frames[0]).keypoints
        np.testing.assert_array_equal(poses([frames[0]])[0], people[select_operator(people, "largest")])
    nobody = np.zeros((64, 96, 3), np.uint8)
    with ViewPoses(movenet, 1, workers=1, track=192) as poses:
        np.testing.assert_array_equal(poses([nobody]), np.zeros((1, 17, 3)))
    with pytest.raises(InputError, match="need a MoveNet"):
        ViewPoses(lambda image: None, 1, track=192)


def test_estimate_poses_with_tracking_and_int8(tmp_path):
    """`cellkit pose --model movenet-int8 --track 192`: every frame written, near the whole-view fp16 keypoints."""
    estimate_poses(VIDEOS / "cam04.mp4", tmp_path / "ref")
    estimate_poses(VIDEOS / "cam04.mp4", tmp_path / "fast", model="movenet-int8", track=192)
    ref = sorted((tmp_path / "ref" / "cam04").glob("*.json"))
    fast = sorted((tmp_path / "fast" / "cam04").glob("*.json"))
    assert [p.name for p in fast] == [p.name for p in ref] and len(ref) == 10
    dist = []
    for a, b in zip(ref, fast):
        pa, pb = read_openpose_json(a)[0], read_openpose_json(b)[0]
        ok = (pa[:, 2] > 0.3) & (pb[:, 2] > 0.3)
        dist.append(np.linalg.norm(pa[ok, :2] - pb[ok, :2], axis=1))
    assert np.median(np.concatenate(dist)) < 15.0
    with pytest.raises(InputError, match="need MoveNet"):
        estimate_poses(VIDEOS / "cam04.mp4", tmp_path / "bp", model="blazepose", track=192)
