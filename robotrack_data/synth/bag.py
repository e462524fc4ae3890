"""Writing the synthetic recording as a real ROS 2 bag with rosbags (MCAP or sqlite3 storage).

Topics mirror a ZED 2i + LBR stack: rectified ``bgra8`` images and camera_info per view,
``/lbr/joint_states``, ``/tf_static`` (TRANSIENT_LOCAL) with the left→right optical transform, and
optionally registered depth (``32FC1``, metres). ROS ``tf`` semantics: a transform with parent P and
child C holds ``T_P_C`` (the pose of C in P, mapping points in C into P).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from robotrack_data.camera import PinholeCamera
from robotrack_data.geometry import matrix_to_quat

Storage = Literal["mcap", "sqlite3"]
STORAGE_PLUGINS = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}

_INFINITE = QosTime(sec=9223372036, nsec=854775807)


@dataclass(frozen=True)
class Topics:
    """Topic names written by ``rtd synth`` (ZED ROS 2 wrapper naming)."""

    left_image: str = "/zed/zed_node/left/image_rect_color"
    right_image: str = "/zed/zed_node/right/image_rect_color"
    left_info: str = "/zed/zed_node/left/camera_info"
    right_info: str = "/zed/zed_node/right/camera_info"
    depth: str = "/zed/zed_node/depth/depth_registered"
    joints: str = "/lbr/joint_states"
    tf_static: str = "/tf_static"

    def to_dict(self) -> dict[str, str]:
        return dict(self.__dict__)


def _qos(durability: QosDurability, depth: int) -> Qos:
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=depth,
        reliability=QosReliability.RELIABLE,
        durability=durability,
        deadline=_INFINITE,
        lifespan=_INFINITE,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INFINITE,
        avoid_ros_namespace_conventions=False,
    )


class SynthBagWriter:
    """Context manager that writes the synthetic topics into a new bag directory ``path``."""

    def __init__(self, path: Path, storage: Storage, topics: Topics, *, depth: bool) -> None:
        self.path = Path(path)
        self.topics = topics
        self.ts = get_typestore(Stores.ROS2_HUMBLE)
        self._writer = Writer(self.path, version=9, storage_plugin=STORAGE_PLUGINS[storage])
        self._depth = depth
        self._conn: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> SynthBagWriter:
        self._writer.open()
        volatile = _qos(QosDurability.VOLATILE, 10)
        specs = [
            (self.topics.left_image, "sensor_msgs/msg/Image", volatile),
            (self.topics.right_image, "sensor_msgs/msg/Image", volatile),
            (self.topics.left_info, "sensor_msgs/msg/CameraInfo", volatile),
            (self.topics.right_info, "sensor_msgs/msg/CameraInfo", volatile),
            (self.topics.joints, "sensor_msgs/msg/JointState", volatile),
            (self.topics.tf_static, "tf2_msgs/msg/TFMessage", _qos(QosDurability.TRANSIENT_LOCAL, 1)),
        ]
        if self._depth:
            specs.append((self.topics.depth, "sensor_msgs/msg/Image", volatile))
        for topic, msgtype, qos in specs:
            self._conn[topic] = self._writer.add_connection(
                topic, msgtype, typestore=self.ts, offered_qos_profiles=[qos]
            )
            self.counts[topic] = 0
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self._writer.close()

    # -- message builders -------------------------------------------------------------------------
    def _header(self, stamp_ns: int, frame_id: str) -> Any:
        m = self.ts.types
        stamp = m["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
        return m["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def _write(self, topic: str, msg: Any, receive_ns: int) -> None:
        conn = self._conn[topic]
        self._writer.write(conn, receive_ns, self.ts.serialize_cdr(msg, conn.msgtype))
        self.counts[topic] += 1

    def write_image(
        self, topic: str, stamp_ns: int, receive_ns: int, frame_id: str, image: np.ndarray, encoding: str
    ) -> None:
        """Write an ``(H, W, C)`` uint8 or ``(H, W)`` float32 image as sensor_msgs/Image."""
        data = np.ascontiguousarray(image)
        h, w = data.shape[:2]
        msg = self.ts.types["sensor_msgs/msg/Image"](
            header=self._header(stamp_ns, frame_id),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=data.strides[0],
            data=data.reshape(-1).view(np.uint8),
        )
        self._write(topic, msg, receive_ns)

    def write_camera_info(
        self, topic: str, stamp_ns: int, receive_ns: int, camera: PinholeCamera, P: np.ndarray
    ) -> None:
        m = self.ts.types
        roi = m["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        msg = m["sensor_msgs/msg/CameraInfo"](
            header=self._header(stamp_ns, camera.frame_id),
            height=camera.height,
            width=camera.width,
            distortion_model=camera.distortion_model,
            d=camera.D.astype(np.float64),
            k=camera.K.reshape(-1).astype(np.float64),
            r=np.eye(3).reshape(-1),
            p=P.reshape(-1).astype(np.float64),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )
        self._write(topic, msg, receive_ns)

    def write_joint_state(
        self,
        stamp_ns: int,
        receive_ns: int,
        names: list[str],
        position: np.ndarray,
        velocity: np.ndarray,
        effort: np.ndarray,
    ) -> None:
        msg = self.ts.types["sensor_msgs/msg/JointState"](
            header=self._header(stamp_ns, ""),
            name=list(names),
            position=np.asarray(position, np.float64),
            velocity=np.asarray(velocity, np.float64),
            effort=np.asarray(effort, np.float64),
        )
        self._write(self.topics.joints, msg, receive_ns)

    def write_tf_static(
        self, stamp_ns: int, receive_ns: int, parent: str, child: str, T_parent_child: np.ndarray
    ) -> None:
        m = self.ts.types
        q = matrix_to_quat(T_parent_child[:3, :3])
        t = T_parent_child[:3, 3]
        transform = m["geometry_msgs/msg/Transform"](
            translation=m["geometry_msgs/msg/Vector3"](x=float(t[0]), y=float(t[1]), z=float(t[2])),
            rotation=m["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        )
        stamped = m["geometry_msgs/msg/TransformStamped"](
            header=self._header(stamp_ns, parent), child_frame_id=child, transform=transform
        )
        self._write(self.topics.tf_static, m["tf2_msgs/msg/TFMessage"](transforms=[stamped]), receive_ns)
