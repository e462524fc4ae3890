"""``rtd export mcap``: a sequence and one of its tracks as a single ROS 2 MCAP file for Foxglove and Rerun.

What is written (every stamp is the frame's ``stamp_ns``, used as the header stamp and as the MCAP log time;
the latched topics are logged once, at the first exported frame):

=============================== ================================ ============================================
topic                           type                             per exported frame
=============================== ================================ ============================================
``/tf``                         tf2_msgs/TFMessage               left optical -> base (the track's
                                                                 ``T_cam_base``), each movable joint's parent
                                                                 link -> child link (forward kinematics of the
                                                                 frame's joints), left optical -> ``tag``
                                                                 (where the reference is valid)
``/tf_static``                  tf2_msgs/TFMessage (latched)     once: left optical -> right optical
                                                                 (``T_left_right``), the chain's fixed joints
``/joint_states``               sensor_msgs/JointState           the robot's joints at the frame stamp (rad)
``/robot_description``          std_msgs/String (latched)        once: the robot's URDF text
``/robot_meshes``               visualization_msgs/MarkerArray   once: the link meshes rtd renders, one
                                (latched)                        TRIANGLE_LIST marker per link, frame-locked
``/{left,right}/image/compressed`` sensor_msgs/CompressedImage   the decoded frame as JPEG
``/{left,right}/camera_info``   sensor_msgs/CameraInfo           the calibration (d, k, r, p, size, frame id)
``/{left,right}/overlay/compressed`` sensor_msgs/CompressedImage the tracked silhouette's outline (and the tag
                                                                 axes) drawn as ``rtd overlay`` draws them
``/reference/tag_pose``         geometry_msgs/PoseStamped        ``T_cam_tag`` in the left optical frame, on
                                                                 frames with a valid reference only
=============================== ================================ ============================================

The tf tree is rooted at the left camera's optical frame: a frame has one parent in tf, and the tracked
edge is camera -> robot base (``T_cam_base``), so the robot hangs below the camera (links from FK), the right
camera below the left through ``T_right_left``, the tag below the left camera. ``T_cam_base`` composes back
from ``/tf`` exactly (float64 quaternions).

The file is written with rosbags' rosbag2 writer (MCAP storage, profile ``ros2``, ``ros2msg`` schemas, CDR,
uncompressed chunks with message indexes and a summary; the rosbag2 metadata and the topics' QoS are inside the
file) into a temporary folder, and its one ``.mcap`` moved onto the output atomically: the output is a plain
``.mcap`` file, which Foxglove, Rerun, ``mcap``'s readers, ``ros2 bag`` (mcap storage) and rosbags open.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from robotrack_data import __version__
from robotrack_data.atomic import atomic_path, check_output, remove_stale_partials
from robotrack_data.errors import RtdError
from robotrack_data.export import _mcap_messages as msgs
from robotrack_data.export.errors import McapExportError
from robotrack_data.geometry import invert
from robotrack_data.progress import ProgressFn
from robotrack_data.robot import RobotModel
from robotrack_data.sequence import VIEWS, Sequence

__all__ = [
    "LAYOUT_FILE",
    "TAG_FRAME",
    "TOPICS",
    "McapExportError",
    "McapExportResult",
    "foxglove_layout",
    "foxglove_layout_path",
    "write_mcap",
]


#: the tag frame's name in /tf (child of the left optical frame)
TAG_FRAME = "tag"
#: the Foxglove layout shipped with the package (``robotrack_data/export/foxglove_layout.json``)
LAYOUT_FILE = "foxglove_layout.json"
DEFAULT_JPEG_QUALITY = 90

#: topic -> message type, for every topic an export can write
TOPICS: dict[str, str] = {
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/robot_description": "std_msgs/msg/String",
    "/robot_meshes": "visualization_msgs/msg/MarkerArray",
    "/left/image/compressed": "sensor_msgs/msg/CompressedImage",
    "/right/image/compressed": "sensor_msgs/msg/CompressedImage",
    "/left/camera_info": "sensor_msgs/msg/CameraInfo",
    "/right/camera_info": "sensor_msgs/msg/CameraInfo",
    "/left/overlay/compressed": "sensor_msgs/msg/CompressedImage",
    "/right/overlay/compressed": "sensor_msgs/msg/CompressedImage",
    "/reference/tag_pose": "geometry_msgs/msg/PoseStamped",
}
_LATCHED = ("/tf_static", "/robot_description", "/robot_meshes")
_OVERLAY_TOPICS = ("/left/overlay/compressed", "/right/overlay/compressed")


@dataclass(frozen=True)
class McapExportResult:
    """What :func:`write_mcap` wrote: the file, the sequence frame indices exported (in order), the message
    count per topic, the file's size in bytes and the seconds it took."""

    path: Path
    frames: list[int]
    counts: dict[str, int]
    size_bytes: int
    seconds: float


def foxglove_layout_path() -> Path:
    """Where the Foxglove layout shipped with rtd is (``robotrack_data/export/foxglove_layout.json``)."""
    return Path(str(resources.files("robotrack_data.export").joinpath(LAYOUT_FILE)))


def foxglove_layout() -> dict[str, Any]:
    """The Foxglove layout shipped with rtd (import it in Foxglove: Layouts -> Import from file): the left and
    right overlays, the left image, a 3D panel with the robot, the cameras and the tag, and the joint states."""
    return json.loads(foxglove_layout_path().read_text(encoding="utf-8"))


def _check_frames(seq: Sequence, robot: RobotModel) -> None:
    rig = seq.rig()
    names = {rig.left.frame_id, rig.right.frame_id, TAG_FRAME, *robot.links}
    if not rig.left.frame_id or not rig.right.frame_id or rig.left.frame_id == rig.right.frame_id:
        raise McapExportError(
            f"{seq.path}: the cameras need two distinct optical frame ids in calibration.parquet "
            f"(have {rig.left.frame_id!r}, {rig.right.frame_id!r}); re-ingest the sequence"
        )
    if len(names) != 2 + 1 + len(robot.links):
        raise McapExportError(
            f"frame names clash in the tf tree: cameras {rig.left.frame_id!r}, {rig.right.frame_id!r}, "
            f"{TAG_FRAME!r} and the robot's links {list(robot.links)}"
        )


def _link_edges(robot: RobotModel) -> tuple[list[int], list[int]]:
    """Indices ``k`` of the chain's joints (``links[k]`` -> ``links[k + 1]``), split into movable and fixed."""
    movable = [k for k, t in enumerate(robot.chain.joint_types) if t != "fixed"]
    fixed = [k for k, t in enumerate(robot.chain.joint_types) if t == "fixed"]
    return movable, fixed


def _T_parent_child(T_base_link: dict[str, np.ndarray], parent: str, child: str) -> np.ndarray:
    """``T_parent_child = inv(T_base_parent) @ T_base_child`` from forward kinematics (4, 4)."""
    return invert(T_base_link[parent]) @ T_base_link[child]


def write_mcap(
    seq: Sequence,
    run: str,
    robot: RobotModel,
    out: str | Path,
    *,
    every: int = 1,
    overlay: bool = True,
    jpeg_quality: int = DEFAULT_JPEG_QUALITY,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> McapExportResult:
    """Export track ``run`` of ``seq`` with ``robot`` into the MCAP file ``out`` (see the module docstring).

    ``every`` exports frames 0, every, 2 every, …; ``overlay`` draws the outline topics (rectified cameras
    only); ``jpeg_quality`` (1-100) of every image. ``progress(done, total)`` is called after each frame.
    Refuses an existing ``out`` unless ``force``; nothing is left at ``out`` if the export fails.
    """
    from robotrack_data.report.overlay import draw_outline, draw_tag_axes, posed_silhouette, valid_tag_poses
    from robotrack_data.score.poses import read_track
    from robotrack_data.tables import column_vectors

    t0 = time.perf_counter()
    out = Path(out)
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise McapExportError(f"every must be a positive integer, got {every!r}")
    if not 1 <= int(jpeg_quality) <= 100:
        raise McapExportError(f"the JPEG quality must be within 1-100, got {jpeg_quality}")
    if out.suffix != ".mcap":
        raise McapExportError(f"{out}: the output must be a .mcap file")
    final = check_output(out, force=force)
    track_dir = seq.path / "tracks" / run
    track = read_track(track_dir)  # its own errors (ScoreError) name the track's folder
    _check_frames(seq, robot)
    rig = seq.rig()
    cams = {"left": rig.left, "right": rig.right}
    if overlay:
        try:
            seq.pinhole_cameras(doing="overlays")
        except RtdError as err:  # what the overlays need, and how to export without them
            raise McapExportError(f"{err}; pass `overlay=False`", param=("overlay", *err.params)) from err
    n = len(seq)
    poses = dict(zip(track.frame_index.tolist(), track.T_cam_base, strict=True))
    frames = list(range(0, n, every))
    missing = [i for i in frames if i not in poses]
    if missing:
        raise McapExportError(
            f"track {run!r} has no pose for {len(missing)} frames of {seq.name} (first: {missing[:5]})"
        )
    q = seq.joint_positions_for(robot.joint_names)
    stamps = seq.stamps_ns
    reference, tag_size = valid_tag_poses(seq)
    table = seq.calibration_table
    rows = {cam: i for i, cam in enumerate(table.column("camera").to_pylist())}
    R = column_vectors(table, "r").reshape(-1, 3, 3)
    P = column_vectors(table, "p").reshape(-1, 3, 4)
    info = {v: (R[rows[v]], P[rows[v]]) for v in VIEWS}
    left_frame, right_frame = rig.left.frame_id, rig.right.frame_id
    movable, fixed = _link_edges(robot)
    links = robot.links
    topics = {t: m for t, m in TOPICS.items() if overlay or t not in _OVERLAY_TOPICS}
    counts = dict.fromkeys(topics, 0)

    remove_stale_partials(final)  # a killed export's temporaries (file and bag folder)
    bag_dir = final.parent / f".{final.name}.{os.getpid()}.{time.time_ns()}.bag.partial"
    with atomic_path(final, replace=force) as tmp:
        try:
            writer = Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP)
            writer.set_custom_data("rtd_version", __version__)
            writer.set_custom_data("rtd_sequence", seq.name)
            writer.set_custom_data("rtd_track", run)
            writer.set_custom_data("rtd_robot", robot.source)
            with writer:
                conns = {
                    t: writer.add_connection(
                        t, m, typestore=msgs.TYPESTORE, offered_qos_profiles=[msgs.qos(latched=t in _LATCHED)]
                    )
                    for t, m in topics.items()
                }

                def write(topic: str, msg: Any, stamp_ns: int) -> None:
                    writer.write(conns[topic], stamp_ns, msgs.serialize(msg))
                    counts[topic] += 1

                t_first = int(stamps[frames[0]])
                static = [msgs.transform_stamped(t_first, left_frame, right_frame, invert(rig.T_right_left))]
                if fixed:
                    T0 = robot.fk(q[frames[0]])
                    static += [
                        msgs.transform_stamped(
                            t_first, links[k], links[k + 1], _T_parent_child(T0, links[k], links[k + 1])
                        )
                        for k in fixed
                    ]
                write("/tf_static", msgs.tf_message(static), t_first)
                write("/robot_description", msgs.string(robot.urdf_text), t_first)
                write("/robot_meshes", msgs.robot_meshes(t_first, robot), t_first)
                done = 0
                for frame in seq.frames():
                    i = frame.frame_index
                    if i % every:
                        continue
                    stamp = int(stamps[i])
                    T_cam_base = poses[i]
                    T_base_link = robot.fk(q[i])
                    posed = robot.posed_mesh(q[i]) if overlay else None
                    T_cam_tag = reference.get(i)
                    tf = [msgs.transform_stamped(stamp, left_frame, robot.base_link, T_cam_base)]
                    tf += [
                        msgs.transform_stamped(
                            stamp, links[k], links[k + 1], _T_parent_child(T_base_link, links[k], links[k + 1])
                        )
                        for k in movable
                    ]
                    if T_cam_tag is not None:
                        tf.append(msgs.transform_stamped(stamp, left_frame, TAG_FRAME, T_cam_tag))
                        write("/reference/tag_pose", msgs.pose_stamped(stamp, left_frame, T_cam_tag), stamp)
                    write("/tf", msgs.tf_message(tf), stamp)
                    write("/joint_states", msgs.joint_state(stamp, robot.joint_names, q[i]), stamp)
                    for v, image in zip(VIEWS, (frame.left, frame.right), strict=True):
                        cam = cams[v]
                        write(f"/{v}/camera_info", msgs.camera_info(stamp, cam, *info[v]), stamp)
                        jpeg = msgs.compressed_image(stamp, cam.frame_id, image, jpeg_quality)
                        write(f"/{v}/image/compressed", jpeg, stamp)
                        if overlay:
                            assert posed is not None  # posed_mesh above, with overlay
                            T_view = rig.T_right_left if v == "right" else np.eye(4)
                            mask = posed_silhouette(posed, T_view @ T_cam_base, cam)
                            drawn = draw_outline(image.copy(), mask)
                            if T_cam_tag is not None:
                                draw_tag_axes(drawn, cam, T_view @ T_cam_tag, tag_size)
                            jpeg = msgs.compressed_image(stamp, cam.frame_id, drawn, jpeg_quality)
                            write(f"/{v}/overlay/compressed", jpeg, stamp)
                    done += 1
                    if progress is not None:
                        progress(done, len(frames))
            (bag_dir / f"{bag_dir.name}.mcap").replace(tmp)
        finally:
            shutil.rmtree(bag_dir, ignore_errors=True)
    return McapExportResult(
        path=final,
        frames=frames,
        counts=counts,
        size_bytes=final.stat().st_size,
        seconds=time.perf_counter() - t0,
    )
