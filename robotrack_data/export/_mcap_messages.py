"""ROS 2 message builders for :mod:`robotrack_data.export.mcap` (rosbags' Humble typestore).

Every builder returns a rosbags message object of the typestore :data:`TYPESTORE`; :func:`serialize` turns it
into CDR bytes. ROS tf semantics: a ``TransformStamped`` with parent P (``header.frame_id``) and child C
(``child_frame_id``) holds ``T_P_C``, which maps points in C into P. Quaternions are (x, y, z, w), w >= 0
(:func:`robotrack_data.geometry.matrix_to_quat`); lengths are metres, stamps int64 nanoseconds.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.typesys import Stores, get_typestore

from robotrack_data.camera import PinholeCamera
from robotrack_data.errors import RtdError
from robotrack_data.geometry import matrix_to_quat
from robotrack_data.robot import RobotModel

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
_T = TYPESTORE.types
_INFINITE = QosTime(sec=9223372036, nsec=854775807)
#: the robot's mesh colour in /robot_meshes (RGBA, 0-1): a light grey
MESH_RGBA = (0.78, 0.80, 0.84, 1.0)


def qos(*, latched: bool) -> Qos:
    """The offered QoS of a topic: RELIABLE, KEEP_LAST; ``latched`` = TRANSIENT_LOCAL with depth 1 (what
    ``/tf_static`` and ``/robot_description`` use in ROS 2, so that late subscribers get them), else VOLATILE."""
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=1 if latched else 10,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
        deadline=_INFINITE,
        lifespan=_INFINITE,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_INFINITE,
        avoid_ros_namespace_conventions=False,
    )


def serialize(msg: Any) -> bytes:
    """CDR bytes of a message built here."""
    return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


def header(stamp_ns: int, frame_id: str) -> Any:
    """``std_msgs/Header`` at ``stamp_ns`` (int64 ns since the epoch) in ``frame_id``."""
    stamp = _T["builtin_interfaces/msg/Time"](sec=int(stamp_ns) // 1_000_000_000, nanosec=int(stamp_ns) % 1_000_000_000)
    return _T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def _pose_parts(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    T = np.asarray(T, dtype=np.float64)
    return T[:3, 3], matrix_to_quat(T[:3, :3])


def transform_stamped(stamp_ns: int, parent: str, child: str, T_parent_child: np.ndarray) -> Any:
    """``geometry_msgs/TransformStamped`` carrying ``T_parent_child`` (4, 4): child C's pose in parent P."""
    t, q = _pose_parts(T_parent_child)
    transform = _T["geometry_msgs/msg/Transform"](
        translation=_T["geometry_msgs/msg/Vector3"](x=float(t[0]), y=float(t[1]), z=float(t[2])),
        rotation=_T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )
    return _T["geometry_msgs/msg/TransformStamped"](
        header=header(stamp_ns, parent), child_frame_id=child, transform=transform
    )


def tf_message(transforms: list[Any]) -> Any:
    """``tf2_msgs/TFMessage`` of ``transforms`` (TransformStamped)."""
    return _T["tf2_msgs/msg/TFMessage"](transforms=transforms)


def pose_stamped(stamp_ns: int, frame_id: str, T_frame_child: np.ndarray) -> Any:
    """``geometry_msgs/PoseStamped``: the pose ``T_frame_child`` (4, 4) of a child frame in ``frame_id``."""
    t, q = _pose_parts(T_frame_child)
    pose = _T["geometry_msgs/msg/Pose"](
        position=_T["geometry_msgs/msg/Point"](x=float(t[0]), y=float(t[1]), z=float(t[2])),
        orientation=_T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
    )
    return _T["geometry_msgs/msg/PoseStamped"](header=header(stamp_ns, frame_id), pose=pose)


def joint_state(stamp_ns: int, names: tuple[str, ...], position: np.ndarray) -> Any:
    """``sensor_msgs/JointState`` with ``position`` (J,) in rad (m for prismatic joints); no velocity or effort."""
    empty = np.zeros(0, dtype=np.float64)
    return _T["sensor_msgs/msg/JointState"](
        header=header(stamp_ns, ""),
        name=list(names),
        position=np.ascontiguousarray(position, dtype=np.float64),
        velocity=empty,
        effort=empty,
    )


def camera_info(stamp_ns: int, camera: PinholeCamera, R: np.ndarray, P: np.ndarray) -> Any:
    """``sensor_msgs/CameraInfo`` of ``camera`` (size, distortion model and ``d``, ``k``) with the rectification
    ``R`` (3, 3) and projection ``P`` (3, 4) of the sequence's calibration; ``frame_id`` the optical frame."""
    roi = _T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return _T["sensor_msgs/msg/CameraInfo"](
        header=header(stamp_ns, camera.frame_id),
        height=int(camera.height),
        width=int(camera.width),
        distortion_model=camera.distortion_model,
        d=np.ascontiguousarray(camera.D, dtype=np.float64).reshape(-1),
        k=np.ascontiguousarray(camera.K, dtype=np.float64).reshape(-1),
        r=np.ascontiguousarray(R, dtype=np.float64).reshape(-1),
        p=np.ascontiguousarray(P, dtype=np.float64).reshape(-1),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def compressed_image(stamp_ns: int, frame_id: str, image_bgr: np.ndarray, quality: int) -> Any:
    """``sensor_msgs/CompressedImage``: ``image_bgr`` (H, W, 3) uint8 BGR as JPEG (``format`` ``jpeg``)."""
    ok, jpeg = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RtdError(f"cannot encode a {image_bgr.shape} image as JPEG")
    return _T["sensor_msgs/msg/CompressedImage"](
        header=header(stamp_ns, frame_id), format="jpeg", data=np.frombuffer(jpeg.tobytes(), dtype=np.uint8)
    )


def string(text: str) -> Any:
    """``std_msgs/String``."""
    return _T["std_msgs/msg/String"](data=text)


def robot_meshes(stamp_ns: int, robot: RobotModel) -> Any:
    """``visualization_msgs/MarkerArray``: one ``TRIANGLE_LIST`` marker per link mesh of ``robot``, in that link's
    frame (``header.frame_id`` = the link, ``frame_locked`` so that viewers move it with the link's tf), the
    triangles' corners in metres in the link frame. Draws the robot rtd renders anywhere, with no mesh files."""
    markers = []
    identity = _T["geometry_msgs/msg/Pose"](
        position=_T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
        orientation=_T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    Marker: Any = _T["visualization_msgs/msg/Marker"]  # the typestore's classes are typed as the bare MsgType
    for k, mesh in enumerate(robot.meshes):
        corners = mesh.vertices[mesh.faces.reshape(-1)]
        markers.append(
            Marker(
                header=header(stamp_ns, mesh.link),
                ns="robot",
                id=k,
                type=Marker.TRIANGLE_LIST,
                action=Marker.ADD,
                pose=identity,
                scale=_T["geometry_msgs/msg/Vector3"](x=1.0, y=1.0, z=1.0),
                color=_T["std_msgs/msg/ColorRGBA"](r=MESH_RGBA[0], g=MESH_RGBA[1], b=MESH_RGBA[2], a=MESH_RGBA[3]),
                lifetime=_T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
                frame_locked=True,
                points=[_T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in corners],
                colors=[],
                texture_resource="",
                texture=_T["sensor_msgs/msg/CompressedImage"](
                    header=header(0, ""), format="", data=np.zeros(0, np.uint8)
                ),
                uv_coordinates=[],
                text="",
                mesh_resource="",
                mesh_file=_T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
                mesh_use_embedded_materials=False,
            )
        )
    return _T["visualization_msgs/msg/MarkerArray"](markers=markers)
