import pytest

from cellkit.core.people.camera_pairing import (BY_NAME, EXPLICIT, SORTED_ORDER, CameraPairingError, pair_cameras,
                                                parse_camera_map)

POSE2SIM_CALIB = ["int_cam01_img", "int_cam02_img", "int_cam03_img", "int_cam04_img"]


def test_same_names_pair_by_name_in_keypoint_order():
    p = pair_cameras(["cam3", "cam1"], ["cam1", "cam2", "cam3"])     # a subset of the calibration is fine
    assert p.method == BY_NAME and p.pairs == (("cam3", "cam3"), ("cam1", "cam1"))
    assert p.calibration_names == ["cam3", "cam1"]


def test_names_without_punctuation_and_case_still_match():
    p = pair_cameras(["cam01", "CAM02"], ["cam_01", "cam_02", "cam_03"])   # Qualisys' names
    assert p.method == BY_NAME and p.calibration_names == ["cam_01", "cam_02"]


def test_pose2sim_names_pair_by_sorted_order():
    p = pair_cameras(["cam03", "cam01", "cam04", "cam02"], list(reversed(POSE2SIM_CALIB)))
    assert p.method == SORTED_ORDER
    assert p.pairs == (("cam03", "int_cam03_img"), ("cam01", "int_cam01_img"), ("cam04", "int_cam04_img"),
                       ("cam02", "int_cam02_img"))
    assert p.describe().startswith("cam03 -> int_cam03_img, cam01 -> int_cam01_img")


def test_sorted_order_is_natural():
    # plain string order would pair c10 with ext_2 and c2 with ext_10
    p = pair_cameras(["c1", "c2", "c10"], ["ext_10", "ext_2", "ext_1"])
    assert dict(p.pairs) == {"c1": "ext_1", "c2": "ext_2", "c10": "ext_10"}


def test_different_counts_without_matching_names_is_an_error():
    with pytest.raises(CameraPairingError) as exc:
        pair_cameras(["cam01", "cam02", "cam03"], POSE2SIM_CALIB)
    msg = str(exc.value)
    assert "cam01, cam02, cam03 are not in the calibration" in msg and "counts differ" in msg
    assert "3 keypoint cameras" in msg and "4 calibration cameras: int_cam01_img" in msg and "explicit map" in msg
    with pytest.raises(CameraPairingError, match=r"camera\(s\) cam9 are not in the calibration"):
        pair_cameras(["cam1", "cam9"], ["cam1", "cam2", "cam3"])


def test_sorted_order_that_contradicts_a_shared_name_is_an_error():
    # 'b' is a camera on both sides, but sorted order would make it '0'
    with pytest.raises(CameraPairingError, match="sorted order would give b -> 0 although a calibration camera"):
        pair_cameras(["b", "x"], ["b", "0"])


def test_two_keypoint_cameras_cannot_share_a_calibration_camera():
    with pytest.raises(CameraPairingError, match="'cam_01' and 'cam01' would both be calibration camera 'cam01'"):
        pair_cameras(["cam_01", "cam01"], ["cam01", "cam02", "cam03"])


def test_explicit_map_wins_and_the_rest_goes_by_name():
    p = pair_cameras(["cam01", "cam02", "side"], ["int_cam01_img", "cam02", "left"],
                     {"cam01": "int_cam01_img", "side": "left"})
    assert p.method == EXPLICIT and p.calibration_names == ["int_cam01_img", "cam02", "left"]
    swapped = pair_cameras(["a", "b"], ["a", "b"], {"a": "b", "b": "a"})
    assert swapped.calibration_names == ["b", "a"]


def test_explicit_map_errors_name_the_bad_entry():
    with pytest.raises(CameraPairingError, match="entry cam9=int_cam01_img: 'cam9' is not a keypoint camera"):
        pair_cameras(["cam01", "cam02"], POSE2SIM_CALIB, {"cam9": "int_cam01_img"})
    with pytest.raises(CameraPairingError, match=r"entry cam01=nope: 'nope' is not a calibration camera \(calibration "
                                                 r"cameras: int_cam01_img"):
        pair_cameras(["cam01", "cam02"], POSE2SIM_CALIB, {"cam01": "nope"})
    with pytest.raises(CameraPairingError, match="cam02 are not in the camera map"):
        pair_cameras(["cam01", "cam02"], POSE2SIM_CALIB, {"cam01": "int_cam01_img"})
    with pytest.raises(CameraPairingError, match="would both be calibration camera 'int_cam01_img'"):
        pair_cameras(["cam01", "cam02"], POSE2SIM_CALIB, {"cam01": "int_cam01_img", "cam02": "int_cam01_img"})


def test_parse_camera_map():
    assert parse_camera_map("cam01=int_cam01_img, cam02 = int_cam02_img") == {"cam01": "int_cam01_img",
                                                                              "cam02": "int_cam02_img"}
    for text, bad in (("cam01", "'cam01'"), ("cam01=", "'cam01='"), ("=x", "'=x'"), ("a=b=c", "'a=b=c'"),
                      ("a=b,,c=d", "''"), ("a=b,", "''")):
        with pytest.raises(CameraPairingError, match=f"entry {bad} is not KP_NAME=CALIB_NAME"):
            parse_camera_map(text)
    with pytest.raises(CameraPairingError, match="camera map is empty"):
        parse_camera_map(" ")
    with pytest.raises(CameraPairingError, match="'a' is mapped twice"):
        parse_camera_map("a=b,a=c")
