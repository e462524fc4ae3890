"""Image decoding for every supported encoding, and calibration consistency checks."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from robotrack_data.bags import BagError, decode_image, discover_topics
from robotrack_data.bags.reader import TopicInfo
from robotrack_data.ingest.calibration import CameraCalibration, stereo_calibration
from tests.bagfactory import TS, image_msg, info_msg

BGR = np.random.default_rng(0).integers(0, 256, (6, 8, 3), dtype=np.uint8)


@pytest.mark.parametrize(
    ("encoding", "data", "expected"),
    [
        ("bgr8", BGR, BGR),
        ("rgb8", BGR[..., ::-1], BGR),
        ("bgra8", np.dstack([BGR, np.full((6, 8), 255, np.uint8)]), BGR),
        ("rgba8", np.dstack([BGR[..., ::-1], np.full((6, 8), 9, np.uint8)]), BGR),
        ("mono8", BGR[..., 0], np.dstack([BGR[..., 0]] * 3)),
        ("mono16", BGR[..., 0].astype(np.uint16) << 8, np.dstack([BGR[..., 0]] * 3)),
    ],
)
def test_raw_encodings(encoding, data, expected):
    msg = image_msg(0, np.ascontiguousarray(data), encoding)
    assert np.array_equal(decode_image(msg, "sensor_msgs/msg/Image"), expected)


def test_row_padding_is_respected():
    padded = np.zeros((6, 10, 3), np.uint8)
    padded[:, :8] = BGR
    msg = image_msg(0, padded, "bgr8")
    msg.width = 8
    assert np.array_equal(decode_image(msg, "sensor_msgs/msg/Image"), BGR)


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_compressed_images(ext):
    ok, buf = cv2.imencode(ext, BGR)
    assert ok
    msg = TS.types["sensor_msgs/msg/CompressedImage"](
        header=image_msg(0, BGR).header, format=ext[1:], data=buf.reshape(-1)
    )
    out = decode_image(msg, "sensor_msgs/msg/CompressedImage")
    assert out.shape == BGR.shape
    if ext == ".png":
        assert np.array_equal(out, BGR)


def test_depth_and_unknown_encodings_are_refused():
    depth = image_msg(0, np.zeros((4, 4), np.float32).view(np.uint8).reshape(4, 16), "32FC1")
    with pytest.raises(BagError, match="depth"):
        decode_image(depth, "sensor_msgs/msg/Image")
    with pytest.raises(BagError, match="unsupported image encoding"):
        decode_image(image_msg(0, BGR, "yuv422"), "sensor_msgs/msg/Image")


def test_tf_static_and_projection_disagreement_warns():
    left = CameraCalibration.from_msg(info_msg(0, 64, 48, frame="left_optical"))
    right = CameraCalibration.from_msg(info_msg(0, 64, 48, tx=-300.0 * 0.1, frame="right_optical"))
    T_left_right = np.eye(4)
    T_left_right[0, 3] = 0.1
    agree = stereo_calibration(left, right, [("left_optical", "right_optical", T_left_right)])
    assert agree.source == "tf_static" and not agree.warnings
    np.testing.assert_allclose(agree.T_right_left[:3, 3], [-0.1, 0, 0])
    far = T_left_right.copy()
    far[0, 3] = 0.12
    chain = [("base", "left_optical", np.eye(4)), ("base", "right_optical", far)]  # found through a parent
    disagree = stereo_calibration(left, right, chain)
    assert disagree.source == "tf_static"
    assert disagree.warnings and "disagree by 20.0 mm" in disagree.warnings[0]
    alone = stereo_calibration(left, right, [])
    assert alone.source == "projection"


def test_discovery_prefers_rectified_pairs_and_refuses_depth():
    topics = [
        TopicInfo("/stereo/left/image_raw", "sensor_msgs/msg/Image", 10),
        TopicInfo("/stereo/left/image_rect", "sensor_msgs/msg/Image", 10),
        TopicInfo("/stereo/right/image_rect", "sensor_msgs/msg/Image", 10),
        TopicInfo("/stereo/right/image_raw", "sensor_msgs/msg/Image", 10),
        TopicInfo("/stereo/depth/image", "sensor_msgs/msg/Image", 10),
        TopicInfo("/stereo/left/camera_info", "sensor_msgs/msg/CameraInfo", 10),
        TopicInfo("/stereo/right/camera_info", "sensor_msgs/msg/CameraInfo", 10),
        TopicInfo("/joint_states", "sensor_msgs/msg/JointState", 100),
    ]
    chosen = discover_topics(topics)
    assert (chosen.left, chosen.right) == ("/stereo/left/image_rect", "/stereo/right/image_rect")
    assert chosen.right_info == "/stereo/right/camera_info" and chosen.joints == "/joint_states"
    assert chosen.depth == "/stereo/depth/image"
    forced = discover_topics(topics, left="/stereo/left/image_raw", right="/stereo/right/image_raw")
    assert forced.left == "/stereo/left/image_raw"
    with pytest.raises(BagError, match="expected sensor_msgs"):
        discover_topics(topics, left="/joint_states")
