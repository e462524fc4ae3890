"""Small hand-made ROS 2 bags for ingest tests (written with rosbags' Writer, nothing mocked)."""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_HUMBLE)
T0 = 1_700_000_000_000_000_000
PERIOD = 100_000_000
LEFT = "/cam/left/image_rect"
RIGHT = "/cam/right/image_rect"
LEFT_INFO = "/cam/left/camera_info"
RIGHT_INFO = "/cam/right/camera_info"
JOINTS = "/robot/joint_states"


def header(stamp: int, frame: str = ""):
    m = TS.types
    return m["std_msgs/msg/Header"](
        stamp=m["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id=frame
    )


def image_msg(stamp: int, img: np.ndarray, encoding: str = "bgr8"):
    data = np.ascontiguousarray(img)
    return TS.types["sensor_msgs/msg/Image"](
        header=header(stamp, "cam"),
        height=data.shape[0],
        width=data.shape[1],
        encoding=encoding,
        is_bigendian=0,
        step=data.strides[0],
        data=data.reshape(-1).view(np.uint8),
    )


def info_msg(stamp: int, width: int, height: int, tx: float = 0.0, frame: str = "cam_optical"):
    m = TS.types
    k = np.array([300.0, 0, (width - 1) / 2, 0, 300.0, (height - 1) / 2, 0, 0, 1])
    p = np.array([300.0, 0, (width - 1) / 2, tx, 0, 300.0, (height - 1) / 2, 0, 0, 0, 1, 0])
    roi = m["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return m["sensor_msgs/msg/CameraInfo"](
        header=header(stamp, frame),
        height=height,
        width=width,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=k,
        r=np.eye(3).reshape(-1),
        p=p,
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def joint_msg(stamp: int, names: list[str], q: np.ndarray):
    return TS.types["sensor_msgs/msg/JointState"](
        header=header(stamp),
        name=names,
        position=np.asarray(q, float),
        velocity=np.zeros(len(q)),
        effort=np.zeros(len(q)),
    )


def pattern(i: int, width: int, height: int, side: int) -> np.ndarray:
    yy, xx = np.mgrid[0:height, 0:width]
    img = np.stack([(xx * 2 + i * 7) % 256, (yy * 3 + side * 50) % 256, ((xx + yy) // 2 + i) % 256], axis=-1)
    return img.astype(np.uint8)


def write_bag(
    path: Path,
    *,
    frames: int = 6,
    size: tuple[int, int] = (64, 48),
    right_size: tuple[int, int] | None = None,
    left: bool = True,
    right: bool = True,
    infos: bool = True,
    joints: bool = True,
    joint_names: Callable[[int], list[str]] | None = None,
    joint_value: Callable[[int], np.ndarray] | None = None,
    right_offset_ns: Callable[[int], int] | None = None,
    storage: StoragePlugin = StoragePlugin.MCAP,
    zstd: bool = False,
) -> Path:
    """A bag with ``frames`` stereo pairs at 10 Hz and joint states at 50 Hz; knobs break one thing each.
    ``zstd``: MCAP chunks compressed with zstd (rosbags' storage compression)."""
    w, h = size
    rw, rh = right_size or size
    bag_writer = Writer(path, version=9, storage_plugin=storage)
    if zstd:
        bag_writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with bag_writer as writer:
        conns = {}
        specs = []
        if left:
            specs.append((LEFT, "sensor_msgs/msg/Image"))
        if right:
            specs.append((RIGHT, "sensor_msgs/msg/Image"))
        if infos:
            specs += [(LEFT_INFO, "sensor_msgs/msg/CameraInfo"), (RIGHT_INFO, "sensor_msgs/msg/CameraInfo")]
        if joints:
            specs.append((JOINTS, "sensor_msgs/msg/JointState"))
        for topic, msgtype in specs:
            conns[topic] = writer.add_connection(topic, msgtype, typestore=TS)

        def put(topic: str, stamp: int, msg) -> None:
            writer.write(conns[topic], stamp, TS.serialize_cdr(msg, conns[topic].msgtype))

        k = 0
        for i in range(frames):
            stamp = T0 + i * PERIOD
            for j in range(5):
                js = stamp + j * PERIOD // 5
                if joints:
                    names = joint_names(k) if joint_names else ["j1", "j2"]
                    q = joint_value(k) if joint_value else np.array([0.1 * k, -0.2])
                    put(JOINTS, js, joint_msg(js, names, q))
                k += 1
            if left:
                put(LEFT, stamp + 1000, image_msg(stamp, pattern(i, w, h, 0)))
            if right:
                rs = stamp + (right_offset_ns(i) if right_offset_ns else 0)
                put(RIGHT, stamp + 2000, image_msg(rs, pattern(i, rw, rh, 1)))
            if infos:
                put(LEFT_INFO, stamp + 3000, info_msg(stamp, w, h, frame="left_optical"))
                put(RIGHT_INFO, stamp + 3000, info_msg(stamp, rw, rh, tx=-300.0 * 0.1, frame="right_optical"))
    return path


def write_ros1_bag(path: Path, *, frames: int = 4, size: tuple[int, int] = (64, 48)) -> Path:
    """A ROS 1 bag with the same stereo content (ROS 1 message definitions: uppercase CameraInfo fields)."""
    from rosbags.rosbag1 import Writer as Writer1

    ts1 = get_typestore(Stores.ROS1_NOETIC)
    m = ts1.types
    w, h = size

    def hdr(stamp: int, frame: str):
        t = m["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
        return m["std_msgs/msg/Header"](seq=0, stamp=t, frame_id=frame)

    def info(stamp: int, tx: float, frame: str):
        k = np.array([300.0, 0, (w - 1) / 2, 0, 300.0, (h - 1) / 2, 0, 0, 1])
        p = np.array([300.0, 0, (w - 1) / 2, tx, 0, 300.0, (h - 1) / 2, 0, 0, 0, 1, 0])
        roi = m["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return m["sensor_msgs/msg/CameraInfo"](
            header=hdr(stamp, frame),
            height=h,
            width=w,
            distortion_model="plumb_bob",
            D=np.zeros(5),
            K=k,
            R=np.eye(3).reshape(-1),
            P=p,
            binning_x=0,
            binning_y=0,
            roi=roi,
        )

    with Writer1(path) as writer:
        specs = {
            LEFT: "sensor_msgs/msg/Image",
            RIGHT: "sensor_msgs/msg/Image",
            LEFT_INFO: "sensor_msgs/msg/CameraInfo",
            RIGHT_INFO: "sensor_msgs/msg/CameraInfo",
        }
        conns = {t: writer.add_connection(t, mt, typestore=ts1) for t, mt in specs.items()}
        for i in range(frames):
            stamp = T0 + i * PERIOD
            for topic, side in ((LEFT, 0), (RIGHT, 1)):
                img = pattern(i, w, h, side)
                msg = m["sensor_msgs/msg/Image"](
                    header=hdr(stamp, "cam"),
                    height=h,
                    width=w,
                    encoding="bgr8",
                    is_bigendian=0,
                    step=w * 3,
                    data=img.reshape(-1),
                )
                writer.write(conns[topic], stamp + 1000, ts1.serialize_ros1(msg, specs[topic]))
            writer.write(conns[LEFT_INFO], stamp + 3000, ts1.serialize_ros1(info(stamp, 0.0, "l"), specs[LEFT_INFO]))
            writer.write(
                conns[RIGHT_INFO], stamp + 3000, ts1.serialize_ros1(info(stamp, -30.0, "r"), specs[RIGHT_INFO])
            )
    return path


# --- MCAP layout, read with the mcap library (not rtd's parser): where the chunks are, what they hold ---


def mcap_file(bag: Path) -> Path:
    return bag if bag.suffix == ".mcap" else next(bag.glob("*.mcap"))


def mcap_chunks(mcap: Path) -> list[dict]:
    """Every chunk of an intact MCAP file in file order: its span and its messages as (topic, log_time)."""
    from mcap.records import Channel, Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    buf = io.BytesIO(mcap.read_bytes())
    topics: dict[int, str] = {}
    chunks = []
    start = 8
    for record in StreamReader(buf, emit_chunks=True).records:
        end = buf.tell()
        if isinstance(record, Chunk):
            messages = []
            for inner in breakup_chunk(record):
                if isinstance(inner, Channel):
                    topics[inner.id] = inner.topic
                elif isinstance(inner, Message):
                    messages.append((topics[inner.channel_id], inner.log_time))
            chunks.append({"offset": start, "end": end, "compression": record.compression, "messages": messages})
        start = end
    return chunks


def whole_frames(chunks: list[dict], kept: Callable[[dict], bool]) -> list[int]:
    """The frame indices whose left and right images both lie in chunks that ``kept`` accepts."""
    seen: dict[str, set[int]] = {LEFT: set(), RIGHT: set()}
    for chunk in chunks:
        if kept(chunk):
            for topic, log_time in chunk["messages"]:
                if topic in seen:
                    seen[topic].add((log_time - T0) // PERIOD)
    return sorted(seen[LEFT] & seen[RIGHT])


def add_chunk_crcs(mcap: Path) -> None:
    """Store each chunk's CRC-32 of its uncompressed records, as rosbag2's MCAP recorder does (rosbags'
    writer leaves it 0, "not computed"): the 4 bytes after a chunk's start, end and uncompressed size."""
    data = bytearray(mcap.read_bytes())
    for chunk in mcap_chunks(mcap):
        body = chunk["offset"] + 9
        (compression_length,) = struct.unpack_from("<I", data, body + 28)
        at = body + 32 + compression_length
        (size,) = struct.unpack_from("<Q", data, at)
        raw = bytes(data[at + 8 : at + 8 + size])
        if chunk["compression"] == "zstd":
            import zstandard

            raw = zstandard.ZstdDecompressor().decompress(raw, max_output_size=1 << 30)
        struct.pack_into("<I", data, body + 24, zlib.crc32(raw))
    mcap.write_bytes(bytes(data))
