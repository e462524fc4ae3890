"""ROS bag access: opening bags, finding topics, decoding images."""

from robotrack_data.bags.errors import BagError, BagReadError
from robotrack_data.bags.images import decode_image, image_size
from robotrack_data.bags.reader import (
    TopicInfo,
    bag_bytes,
    bag_fingerprint,
    bag_name,
    find_bags,
    header_stamp_ns,
    is_bag,
    list_topics,
    open_bag,
    read_messages,
    storage_files,
    topic_infos,
)
from robotrack_data.bags.topics import TopicSelection, discover_topics

__all__ = [
    "BagError",
    "BagReadError",
    "TopicInfo",
    "TopicSelection",
    "bag_bytes",
    "bag_fingerprint",
    "bag_name",
    "decode_image",
    "discover_topics",
    "find_bags",
    "header_stamp_ns",
    "image_size",
    "is_bag",
    "list_topics",
    "open_bag",
    "read_messages",
    "storage_files",
    "topic_infos",
]
