"""Finding the stereo camera, camera_info, joint-state, tf and depth topics of a bag.

Discovery works on message types first, then names: image topics whose path has a ``left`` or
``right`` element (``/zed/zed_node/left/image_rect_color``, ``/stereo/left/image_raw``,
``/cam_left/image``) form the pair, preferring rectified over raw and colour over grey, and pairs whose
names differ only in left/right. Topics named like depth, disparity or confidence maps are never camera
images. Each choice can be overridden.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass

from robotrack_data.bags.images import IMAGE_TYPES
from robotrack_data.bags.reader import BagError, TopicInfo

CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
JOINT_STATE = "sensor_msgs/msg/JointState"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
_NOT_CAMERA = ("depth", "disparity", "confidence", "point_cloud", "mask", "segmentation")


def _side(topic: str) -> str | None:
    name = topic.lower()
    left = re.search(r"(^|[/_])left([/_]|$)", name) is not None
    right = re.search(r"(^|[/_])right([/_]|$)", name) is not None
    if left == right:
        return None
    return "left" if left else "right"


def _score(topic: str, msgtype: str) -> int:
    name = topic.lower()
    return (
        2 * ("rect" in name)
        + ("color" in name or "rgb" in name)
        + ("raw" not in name)
        - (msgtype.endswith("CompressedImage"))
    )


def _common_prefix(a: str, b: str) -> int:
    n = 0
    for x, y in zip(a.split("/"), b.split("/"), strict=False):
        if x != y:
            break
        n += 1
    return n


@dataclass(frozen=True)
class TopicSelection:
    """The topics an ingest reads."""

    left: str
    right: str
    left_type: str
    right_type: str
    left_info: str
    right_info: str
    joints: str | None
    tf: str | None
    tf_static: str | None
    depth: str | None

    def to_dict(self) -> dict[str, str | None]:
        return asdict(self)


def _require(topic: str, by_name: dict[str, TopicInfo], kinds: Sequence[str], param: str) -> TopicInfo:
    info = by_name.get(topic)
    if info is None:
        raise BagError(f"`{param}` topic {topic!r} is not in the bag (see rtd ingest --list)", param=param)
    if info.msgtype not in kinds:
        raise BagError(f"`{param}` topic {topic!r} has type {info.msgtype}, expected {' or '.join(kinds)}", param=param)
    return info


def _pick_cameras(images: list[TopicInfo], left: str | None, right: str | None) -> tuple[str, str]:
    sides: dict[str, list[TopicInfo]] = {"left": [], "right": []}
    for info in images:
        side = _side(info.topic)
        if side:
            sides[side].append(info)
    names = {i.topic for i in images}
    if left is None and right is None:
        pairs = [
            (_score(i.topic, i.msgtype), i.topic, re.sub("left", "right", i.topic))
            for i in sides["left"]
            if re.sub("left", "right", i.topic) in names
        ]
        if pairs:
            _, left, right = max(pairs)
            return left, right
    if left is None:
        if not sides["left"]:
            found = ", ".join(sorted(names)) or "none"
            raise BagError(
                f"no left camera image topic found (image topics: {found}); stereo needs both, give `left`",
                param="left",
            )
        left = max(sides["left"], key=lambda i: (_score(i.topic, i.msgtype), i.topic)).topic
    if right is None:
        if not sides["right"]:
            raise BagError(
                f"found only one camera ({left}); stereo tracking needs a right camera image topic too, give `right`",
                param="right",
            )
        right = max(sides["right"], key=lambda i: (_score(i.topic, i.msgtype), i.topic)).topic
    return left, right


def _pick_info(image_topic: str, infos: list[TopicInfo], side: str) -> str | None:
    same_side = [i for i in infos if _side(i.topic) == side] or infos
    if not same_side:
        return None
    return max(same_side, key=lambda i: (_common_prefix(i.topic, image_topic), -len(i.topic))).topic


def discover_topics(
    topics: Sequence[TopicInfo],
    *,
    left: str | None = None,
    right: str | None = None,
    left_info: str | None = None,
    right_info: str | None = None,
    joints: str | None = None,
) -> TopicSelection:
    """Choose the topics to ingest; explicit arguments override discovery (and are checked)."""
    by_name = {t.topic: t for t in topics}
    images = [t for t in topics if t.msgtype in IMAGE_TYPES and not any(k in t.topic.lower() for k in _NOT_CAMERA)]
    for topic, param in ((left, "left"), (right, "right")):
        if topic is not None:
            _require(topic, by_name, IMAGE_TYPES, param)
    if not images and left is None and right is None:
        found = ", ".join(f"{t.topic} ({t.msgtype})" for t in topics) or "no topics at all"
        raise BagError(f"no camera image topics in the bag ({found})")
    left, right = _pick_cameras(images, left, right)
    if left == right:
        raise BagError(f"left and right camera are the same topic {left}")

    infos = [t for t in topics if t.msgtype == CAMERA_INFO]
    for topic, param in ((left_info, "left_info"), (right_info, "right_info")):
        if topic is not None:
            _require(topic, by_name, (CAMERA_INFO,), param)
    left_info = left_info or _pick_info(left, infos, "left")
    right_info = right_info or _pick_info(right, [i for i in infos if i.topic != left_info], "right")
    if left_info is None:
        raise BagError(
            f"no camera_info topic for the left camera {left}; calibration is required (`left_info`)",
            param="left_info",
        )
    if right_info is None:
        raise BagError(
            f"no camera_info topic for the right camera {right}; calibration is required (`right_info`)",
            param="right_info",
        )

    if joints is not None:
        _require(joints, by_name, (JOINT_STATE,), "joints")
    else:
        candidates = [t for t in topics if t.msgtype == JOINT_STATE]
        if candidates:
            joints = max(candidates, key=lambda t: ("joint_states" in t.topic, t.count, t.topic)).topic
    tf = "/tf" if by_name.get("/tf") and by_name["/tf"].msgtype == TF_MESSAGE else None
    tf_static = "/tf_static" if by_name.get("/tf_static") and by_name["/tf_static"].msgtype == TF_MESSAGE else None
    depth_topics = [t for t in topics if t.msgtype == "sensor_msgs/msg/Image" and "depth" in t.topic.lower()]
    depth = max(depth_topics, key=lambda t: ("registered" in t.topic, t.topic)).topic if depth_topics else None
    return TopicSelection(
        left=left,
        right=right,
        left_type=by_name[left].msgtype,
        right_type=by_name[right].msgtype,
        left_info=left_info,
        right_info=right_info,
        joints=joints,
        tf=tf,
        tf_static=tf_static,
        depth=depth,
    )
