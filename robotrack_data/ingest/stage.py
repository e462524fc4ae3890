"""``rtd ingest``: a ROS bag becomes a sequence folder (H.264 stereo video + parquet tables).

One streaming pass over the bag in receive-time order: images are paired by header stamp
(:mod:`robotrack_data.ingest.sync`), decoded and encoded right away (only the unpaired heads of the two
streams are held in memory), camera_info, joint states and tf are collected; then the tables are
written and validated. Everything goes into a temporary sibling folder that is renamed into place only
when complete, so a killed ingest leaves nothing that looks finished.

A reader's failure on a truncated or damaged bag is a one-line :class:`~robotrack_data.bags.BagReadError`
that points to ``--recover``; with it (:attr:`IngestOptions.recover`) the bag is read by
:func:`robotrack_data.bags.recover.open_recovered`, which keeps every whole message, and ``meta.json`` records
in ``recovery`` what was kept and what was dropped.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from robotrack_data import __version__
from robotrack_data.atomic import atomic_dir
from robotrack_data.bags import (
    BagError,
    BagReadError,
    TopicInfo,
    bag_bytes,
    bag_fingerprint,
    bag_name,
    decode_image,
    discover_topics,
    header_stamp_ns,
    open_bag,
    read_messages,
    storage_files,
    topic_infos,
)
from robotrack_data.bags.recover import RecoveredBag, open_recovered
from robotrack_data.bags.topics import TopicSelection
from robotrack_data.formats import SEQUENCE_FORMAT, SEQUENCE_FORMAT_VERSION
from robotrack_data.ingest.calibration import (
    CameraCalibration,
    StereoCalibration,
    stereo_calibration,
    transform_from_msg,
)
from robotrack_data.ingest.depth import DEPTH_DIR, DepthRecorder
from robotrack_data.ingest.joints import JointRecorder, joints_at
from robotrack_data.ingest.sync import Decimator, PendingImage, StereoPairer
from robotrack_data.progress import ProgressFn
from robotrack_data.sidecars import write_sidecar
from robotrack_data.tables import write_table
from robotrack_data.video import BackgroundWriter, EncoderSettings, VideoWriter

# 1.1.0 added ``recovery`` (null unless the bag was read with --recover)
#: how a user gets past a damaged bag, at the end of a reader's error (rtd ingest)
RECOVER_HINT = "pass `recover=True` to ingest what can still be read"


@dataclass(frozen=True)
class IngestOptions:
    """How to ingest a bag. Topic fields override discovery; ``None`` means discover."""

    left: str | None = None
    right: str | None = None
    camera_info_left: str | None = None
    camera_info_right: str | None = None
    joints: str | None = None
    sync_tolerance_ns: int = 5_000_000
    every: int = 1
    fps: float | None = None
    encoder: EncoderSettings = field(default_factory=EncoderSettings)
    keep_depth: bool = False  # also keep the depth topic: depth/NNNNNN.png + depth.parquet
    recover: bool = False  # read a truncated or damaged bag up to what is whole (meta.json: recovery)

    def __post_init__(self) -> None:
        if self.sync_tolerance_ns < 0:
            raise BagError(
                f"`sync_tolerance_ns` must be non-negative, got {self.sync_tolerance_ns}", param="sync_tolerance_ns"
            )
        if self.every < 1:
            raise BagError(f"`every` must be at least 1, got {self.every}", param="every")
        if self.fps is not None and self.fps <= 0:
            raise BagError(f"`fps` must be positive, got {self.fps}", param="fps")


@dataclass(frozen=True)
class IngestResult:
    """What an ingest wrote and what it saw."""

    out_dir: Path
    bag: Path
    n_frames: int
    unmatched_left: int
    unmatched_right: int
    decimated: int
    joint_samples: int
    duration_s: float
    seconds: float
    warnings: tuple[str, ...]
    topics: dict[str, str | None]
    recovery: dict[str, Any] | None = None  # meta.json's recovery (with --recover)


def _nominal_fps(info: TopicInfo, duration_ns: int, options: IngestOptions) -> float:
    """Playback rate for the video container (exact frame times live in frames.parquet)."""
    if options.fps is not None:
        return float(options.fps)
    rate = (info.count - 1) / (duration_ns / 1e9) if duration_ns > 0 and info.count > 1 else 10.0
    rate /= options.every
    return float(round(rate, 3)) if rate > 0 else 10.0


class _SequenceWriter:
    """Receives stereo pairs, checks them, and streams them into the two videos."""

    def __init__(self, tmp: Path, fps: float, encoder: EncoderSettings, stack: contextlib.ExitStack) -> None:
        self.tmp = tmp
        self.stack = stack
        self.fps = fps
        self.encoder = encoder
        self.writers: dict[str, BackgroundWriter] = {}
        self.rows: dict[str, list[int]] = {
            k: []
            for k in (
                "frame_index",
                "stamp_ns",
                "stamp_ns_left",
                "stamp_ns_right",
                "receive_ns_left",
                "receive_ns_right",
                "sync_error_ns",
                "pts_left",
                "pts_right",
                "message_index_left",
                "message_index_right",
            )
        }
        self.size: tuple[int, int] | None = None
        self.video_info: dict[str, Any] = {}

    def add(self, left: PendingImage, right: PendingImage, left_type: str, right_type: str) -> None:
        images = {"left": decode_image(left.msg, left_type), "right": decode_image(right.msg, right_type)}
        (hl, wl), (hr, wr) = images["left"].shape[:2], images["right"].shape[:2]
        if (wl, hl) != (wr, hr):
            raise BagError(f"left and right images differ in size ({wl}x{hl} vs {wr}x{hr}) at stamp {left.stamp_ns}")
        if self.size is None:
            self.size = (wl, hl)
            (self.tmp / "video").mkdir()
            for view in ("left", "right"):
                path = self.tmp / "video" / f"{view}.mp4"
                writer = BackgroundWriter(VideoWriter(path, wl, hl, self.fps, self.encoder))
                self.writers[view] = self.stack.enter_context(writer)
        elif self.size != (wl, hl):
            raise BagError(f"image size changed mid-bag from {self.size[0]}x{self.size[1]} to {wl}x{hl}")
        pts = {view: self.writers[view].write(images[view]) for view in ("left", "right")}
        rows = self.rows
        rows["frame_index"].append(len(rows["frame_index"]))
        rows["stamp_ns"].append(left.stamp_ns)
        rows["stamp_ns_left"].append(left.stamp_ns)
        rows["stamp_ns_right"].append(right.stamp_ns)
        rows["receive_ns_left"].append(left.receive_ns)
        rows["receive_ns_right"].append(right.receive_ns)
        rows["sync_error_ns"].append(right.stamp_ns - left.stamp_ns)
        rows["pts_left"].append(pts["left"])
        rows["pts_right"].append(pts["right"])
        rows["message_index_left"].append(left.message_index)
        rows["message_index_right"].append(right.message_index)

    def close(self) -> None:
        for view, writer in self.writers.items():
            info = writer.close()
            self.video_info[view] = info

    @property
    def n_frames(self) -> int:
        return len(self.rows["frame_index"])


class PairSink(Protocol):
    """Where :class:`BagPass` sends each complete stereo pair: the sequence writer of ``rtd ingest``, the
    tracker's queue of ``rtd track --follow``."""

    def add(self, left: PendingImage, right: PendingImage, left_type: str, right_type: str) -> None: ...


class BagPass:
    """Everything collected in the one pass over a bag's messages (``rtd ingest``; ``rtd track --follow``
    while the bag is being recorded): the camera_infos (the first of each), joint states, tf, and the stereo
    pairs, which go to ``sink.add(left, right, left_type, right_type)`` as they become complete."""

    def __init__(
        self, topics: TopicSelection, options: IngestOptions, sink: PairSink, depth: DepthRecorder | None = None
    ) -> None:
        self.topics = topics
        self.depth = depth  # a DepthRecorder of topics.depth, or None
        self.pairer = StereoPairer(options.sync_tolerance_ns)
        self.decimator = Decimator(options.every, options.fps)
        self.sink = sink
        self.joints = JointRecorder(topics.joints) if topics.joints else None
        self.cam_info: dict[str, CameraCalibration] = {}
        self.cam_info_changes = {"left": 0, "right": 0}
        self.tf_rows: dict[str, list[Any]] = {k: [] for k in ("stamp_ns", "receive_ns", "static", "parent", "child")}
        self.tf_T: list[np.ndarray] = []
        self.static_edges: list[tuple[str, str, np.ndarray]] = []
        self.message_index = {"left": 0, "right": 0}

    @property
    def wanted(self) -> set[str]:
        t = self.topics
        depth = t.depth if self.depth is not None else None
        return {x for x in (t.left, t.right, t.left_info, t.right_info, t.joints, t.tf, t.tf_static, depth) if x}

    def handle(self, topic: str, msg: Any, receive_ns: int) -> None:
        t = self.topics
        if topic in (t.left, t.right):
            self._image("left" if topic == t.left else "right", msg, receive_ns)
        elif topic in (t.left_info, t.right_info):
            side = "left" if topic == t.left_info else "right"
            calib = CameraCalibration.from_msg(msg)
            if side not in self.cam_info:
                self.cam_info[side] = calib
            elif not self.cam_info[side].same_as(calib):
                self.cam_info_changes[side] += 1
        elif topic == t.joints and self.joints is not None:
            self.joints.add(msg, receive_ns)
        elif topic in (t.tf, t.tf_static):
            self._tf(msg, receive_ns, static=topic == t.tf_static)
        elif self.depth is not None and topic == t.depth:
            self.depth.add(msg, receive_ns)

    def _image(self, side: str, msg: Any, receive_ns: int) -> None:
        image = PendingImage(header_stamp_ns(msg) or receive_ns, receive_ns, self.message_index[side], msg)
        self.message_index[side] += 1
        for left, right in self.pairer.push(side, image):  # type: ignore[arg-type]
            if self.decimator.keep(left.stamp_ns):
                self.sink.add(left, right, self.topics.left_type, self.topics.right_type)

    def _tf(self, msg: Any, receive_ns: int, *, static: bool) -> None:
        for tr in msg.transforms:
            T = transform_from_msg(tr.transform)
            self.tf_rows["stamp_ns"].append(header_stamp_ns(tr))
            self.tf_rows["receive_ns"].append(receive_ns)
            self.tf_rows["static"].append(static)
            self.tf_rows["parent"].append(tr.header.frame_id)
            self.tf_rows["child"].append(tr.child_frame_id)
            self.tf_T.append(T)
            if static:
                self.static_edges.append((tr.header.frame_id, tr.child_frame_id, T))

    def finish(self, bag: Path, options: IngestOptions) -> tuple[StereoCalibration, list[str]]:
        """Close the videos, check what the bag lacked, and combine the calibration (``rtd ingest``: the sink
        is its sequence writer). Returns warnings."""
        sink = self.sink
        assert isinstance(sink, _SequenceWriter), "BagPass.finish ends an ingest (its sink: the sequence writer)"
        self.pairer.finish()
        sink.close()
        unmatched = self.pairer.unmatched
        tolerance_ms = options.sync_tolerance_ns / 1e6
        if sink.n_frames == 0:
            raise BagError(
                f"{bag}: no stereo pairs within the sync tolerance of {tolerance_ms:g} ms ({unmatched['left']} "
                f"left and {unmatched['right']} right images unmatched); check `sync_tolerance_ns` and the topics",
                param="sync_tolerance_ns",
            )
        warnings: list[str] = []
        for side in ("left", "right"):
            if side not in self.cam_info:
                topic = self.topics.left_info if side == "left" else self.topics.right_info
                raise BagError(f"{bag}: camera_info topic {topic} has no messages; the {side} calibration is missing")
            if self.cam_info_changes[side]:
                warnings.append(f"{side} camera_info changed {self.cam_info_changes[side]} times; the first is used")
        calibration = stereo_calibration(self.cam_info["left"], self.cam_info["right"], self.static_edges)
        warnings.extend(calibration.warnings)
        size = sink.size
        assert size is not None  # set by the first pair written (n_frames > 0 above)
        if size != (calibration.left.width, calibration.left.height):
            raise BagError(
                f"{bag}: images are {size[0]}x{size[1]} but camera_info says "
                f"{calibration.left.width}x{calibration.left.height}"
            )
        if unmatched["left"] or unmatched["right"]:
            warnings.append(
                f"{unmatched['left']} left and {unmatched['right']} right images had no partner within "
                f"{tolerance_ms:g} ms and were skipped"
            )
        if self.joints is None:
            warnings.append("no joint-state topic: joints.parquet and frame_joints.parquet are empty")
        return calibration, warnings


def _frame_joints_columns(frame_index: list[int], stamps: np.ndarray, recorder: JointRecorder) -> dict[str, Any]:
    if not len(recorder):
        return {k: [] for k in ("frame_index", "name", "position", "gap_before_ns", "gap_after_ns")} | {
            "stamp_ns": np.zeros(0, np.int64)
        }
    fj = joints_at(stamps, recorder)
    return {
        "frame_index": frame_index,
        "stamp_ns": stamps,
        "name": [list(fj.names)] * len(stamps),
        "position": [p.tolist() for p in fj.position],
        "gap_before_ns": fj.gap_before_ns,
        "gap_after_ns": fj.gap_after_ns,
    }


def ingest_bag(
    bag: str | Path,
    out_dir: str | Path,
    options: IngestOptions | None = None,
    *,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> IngestResult:
    """Ingest one bag into the sequence folder ``out_dir`` (refused if it exists, unless ``force``)."""
    t_start = time.perf_counter()
    options = options or IngestOptions()
    bag = Path(bag)
    out_dir = Path(out_dir)
    opened = open_recovered(bag) if options.recover else open_bag(bag, hint=RECOVER_HINT)
    # the output first: recovery's first pass reads the whole bag
    with atomic_dir(out_dir, force=force) as tmp, opened as reader, contextlib.ExitStack() as stack:
        connections = list(reader.connections)
        infos = topic_infos(connections)
        topics = discover_topics(
            infos,
            left=options.left,
            right=options.right,
            left_info=options.camera_info_left,
            right_info=options.camera_info_right,
            joints=options.joints,
        )
        left_topic = next(i for i in infos if i.topic == topics.left)
        fps = _nominal_fps(left_topic, int(reader.duration), options)
        sink = _SequenceWriter(tmp, fps, options.encoder, stack)
        depth = None
        if options.keep_depth:
            if topics.depth is None:
                raise BagError(
                    f"{bag}: `keep_depth=True`, but the bag has no depth topic (an Image topic named *depth*)",
                    param="keep_depth",
                )
            depth = DepthRecorder(tmp / DEPTH_DIR, topics.depth)
            stack.callback(depth.abort)  # stops its encoder thread however the pass ends
        state = BagPass(topics, options, sink, depth)
        done_left = 0
        selected = [c for c in connections if c.topic in state.wanted]
        recovery = reader.report if isinstance(reader, RecoveredBag) else None  # options.recover
        for conn, receive_ns, raw in read_messages(reader, bag, selected, hint=RECOVER_HINT):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as err:  # rosbags raises plain exceptions on corrupt CDR
                if recovery is not None:  # a damaged message in a chunk without a CRC: dropped, counted
                    recovery.messages_undecodable += 1
                    continue
                reason = f"corrupt message on {conn.topic} at {receive_ns} ns ({err})"
                raise BagReadError(bag, reason, recoverable=bool(storage_files(bag)), hint=RECOVER_HINT) from err
            state.handle(conn.topic, msg, receive_ns)
            if conn.topic == topics.left:
                done_left += 1
                if progress is not None:
                    progress(done_left, left_topic.count)
        calibration, warnings = state.finish(bag, options)
        if recovery is not None and not recovery.complete:
            warnings.insert(0, recovery.summary())
        recorder = state.joints or JointRecorder("")

        stamps = np.asarray(sink.rows["stamp_ns"], dtype=np.int64)
        write_table(tmp / "frames.parquet", "frames", sink.rows)
        write_table(tmp / "joints.parquet", "joints", recorder.table_columns())
        write_table(
            tmp / "frame_joints.parquet",
            "frame_joints",
            _frame_joints_columns(sink.rows["frame_index"], stamps, recorder),
        )
        write_table(tmp / "calibration.parquet", "calibration", calibration.table_columns())
        tf_matrices = np.asarray(state.tf_T).reshape(-1, 4, 4)
        write_table(tmp / "tf.parquet", "tf", {**state.tf_rows, "T_parent_child": tf_matrices})
        depth_meta = None
        if depth is not None:
            depth_cols = depth.finish(stamps, options.sync_tolerance_ns)
            write_table(tmp / "depth.parquet", "depth", depth_cols)
            kept = len(depth_cols["frame_index"])
            depth_meta = {"topic": depth.topic, "messages": len(depth), "frames": kept, "units": "mm", "dir": DEPTH_DIR}
            if kept < sink.n_frames:
                warnings.append(
                    f"{sink.n_frames - kept} of {sink.n_frames} frames have no {depth.topic} message within "
                    f"{options.sync_tolerance_ns / 1e6:g} ms (no depth kept for them)"
                )
        unmatched = state.pairer.unmatched
        duration_s = float((stamps[-1] - stamps[0]) / 1e9) if len(stamps) > 1 else 0.0
        meta: dict[str, Any] = {
            "format": SEQUENCE_FORMAT,
            "format_version": SEQUENCE_FORMAT_VERSION,
            "rtd_version": __version__,
            "name": out_dir.name,
            "source": {
                "path": str(bag.resolve()),
                "name": bag_name(bag),
                "bytes": bag_bytes(bag),
                "fingerprint": bag_fingerprint(bag),
                "start_ns": int(reader.start_time),
                "duration_ns": int(reader.duration),
                "message_counts": {i.topic: i.count for i in infos},
                "message_types": {i.topic: i.msgtype for i in infos},
            },
            "topics": topics.to_dict(),
            "frames": {
                "count": sink.n_frames,
                "width": sink.size[0],  # type: ignore[index]
                "height": sink.size[1],  # type: ignore[index]
                "first_stamp_ns": int(stamps[0]),
                "last_stamp_ns": int(stamps[-1]),
                "duration_s": duration_s,
                "unmatched_left": unmatched["left"],
                "unmatched_right": unmatched["right"],
                "out_of_order_left": state.pairer.out_of_order["left"],
                "out_of_order_right": state.pairer.out_of_order["right"],
                "sync_tolerance_ns": options.sync_tolerance_ns,
                "decimation": {"every": options.every, "fps": options.fps, "dropped": state.decimator.dropped},
            },
            "video": {
                "left": "video/left.mp4",
                "right": "video/right.mp4",
                "fps": fps,
                "encoder": options.encoder.to_dict(),
                "bytes": {view: int(info.bytes) for view, info in sink.video_info.items()},
            },
            "calibration": calibration.to_meta(),
            "joints": {"topic": topics.joints, "names": list(recorder.names or ()), "samples": len(recorder)},
            "depth": depth_meta,
            "recovery": recovery.to_meta() if recovery is not None else None,
            "warnings": warnings,
        }
        write_sidecar(tmp / "meta.json", meta, "sequence")
    return IngestResult(
        out_dir=out_dir,
        bag=bag,
        n_frames=sink.n_frames,
        unmatched_left=unmatched["left"],
        unmatched_right=unmatched["right"],
        decimated=state.decimator.dropped,
        joint_samples=len(recorder),
        duration_s=duration_s,
        seconds=time.perf_counter() - t_start,
        warnings=tuple(warnings),
        topics=topics.to_dict(),
        recovery=meta["recovery"],
    )


def _ingest_job(args: tuple[Path, Path, IngestOptions, bool]) -> IngestResult:
    bag, out, options, force = args
    return ingest_bag(bag, out, options, force=force)


@dataclass(frozen=True)
class FolderResult:
    results: tuple[IngestResult, ...]
    failures: tuple[tuple[Path, str], ...]
    errors: tuple[BagError, ...] = ()  # the failures' errors, in their order (their params, for a front end)


def ingest_folder(
    bags: list[Path],
    dataset: str | Path,
    options: IngestOptions | None = None,
    *,
    jobs: int = 1,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> FolderResult:
    """Ingest every bag into ``dataset/sequences/<bag name>/``, ``jobs`` bags at a time (processes).

    A bag that fails does not stop the others; failures are returned with their messages.
    """
    import concurrent.futures as cf
    import multiprocessing as mp

    options = options or IngestOptions()
    if not bags:
        raise BagError("no bags to ingest")
    names = [bag_name(b) for b in bags]
    if len(set(names)) != len(names):
        raise BagError(f"bag names repeat ({names}); sequence folders would collide")
    root = Path(dataset) / "sequences"
    jobs_args = [(b, root / n, options, force) for b, n in zip(bags, names, strict=True)]
    results: list[IngestResult] = []
    failures: list[tuple[Path, str]] = []
    errors: list[BagError] = []
    if jobs <= 1:
        for k, args in enumerate(jobs_args):
            try:
                results.append(_ingest_job(args))
            except BagError as err:
                failures.append((args[0], str(err)))
                errors.append(err)
            if progress is not None:
                progress(k + 1, len(jobs_args))
    else:
        with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(_ingest_job, a): a[0] for a in jobs_args}
            for k, fut in enumerate(cf.as_completed(futures)):
                try:
                    results.append(fut.result())
                except BagError as err:
                    failures.append((futures[fut], str(err)))
                    errors.append(err)
                if progress is not None:
                    progress(k + 1, len(jobs_args))
    results.sort(key=lambda r: r.out_dir.name)
    return FolderResult(tuple(results), tuple(failures), tuple(errors))
