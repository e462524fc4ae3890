"""Live tracking of a bag while it is being recorded (``rtd track --follow BAG``).

A reader thread follows the MCAP file as the recorder writes it (:class:`robotrack_data.bags.follow.
McapFollower`), chooses the topics as ``rtd ingest`` does once their channels have appeared, and hands the
messages to ingest's own pass (:class:`robotrack_data.ingest.stage.BagPass`: the camera calibrations, the
joint states, ``/tf_static``, and left and right images paired by stamp). Each pair is decoded, segmented
and tracked as it comes, from ``T_init``, through the pipeline of ``rtd track`` (:mod:`tracking.pipeline`):
the next pair is segmented in a second thread while this one is optimised in the calling thread (or one
after the other with ``pipeline=False``). The joints are interpolated at the frame stamp from the samples
received by the time the frame is optimised (held from the last one when none after it has arrived yet).
``latency_ms`` of a frame runs from the moment the later of its two images was read from the file to the end
of its optimisation; with ``max_lag`` the tracker skips to the newest pair when more than that many are waiting (a
live tracker falls behind otherwise), and the skipped frames are counted. Pipelined, ``queue_depth`` + 1 more
pairs are in flight at most (by default one segmented and waiting for the optimiser, one being segmented).

Stereo pairs are numbered in arrival order (``frame_index`` 0, 1, ..., skipped pairs included), as
``rtd ingest`` numbers the pairs of the finished bag (with no ``--every`` / ``--fps`` decimation), so a live
run and a run on the ingested sequence are comparable frame by frame, and precomputed masks by frame index
(``masks:DIR``) fit. ``max_lag=None`` keeps every pair in memory until it is tracked. Output:
``OUT/tracks/<name>/poses.parquet`` and ``meta.json``.
"""

from __future__ import annotations

import bisect
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np

from robotrack_data.atomic import check_output
from robotrack_data.bags.follow import LiveMessage, McapFollower
from robotrack_data.bags.images import decode_image
from robotrack_data.bags.reader import BagError, TopicInfo
from robotrack_data.bags.topics import TopicSelection, discover_topics
from robotrack_data.camera import StereoRig
from robotrack_data.frames import StereoFrame
from robotrack_data.ingest.calibration import stereo_calibration
from robotrack_data.ingest.joints import JointRecorder, joints_at
from robotrack_data.ingest.stage import BagPass, IngestOptions
from robotrack_data.ingest.sync import PendingImage
from robotrack_data.robot import RobotModel
from tracking.config import bias_at_render_width
from tracking.errors import TrackError
from tracking.occluders import Occluder
from tracking.pipeline import FrameTiming, intra_op_threads, run_pipeline, thread_plan
from tracking.quality import QualitySummary
from tracking.record import TrackRecord, write_record
from tracking.run import checked_probabilities
from tracking.segment import Segmenter
from tracking.segment.base import index_frame
from tracking.tracker import StereoTracker, TrackerConfig

__all__ = ["LiveRunResult", "track_live"]

_END = object()
_BUFFER = 4096  # messages kept while the topics are not known yet
_POLL_S = 0.05  # how often a wait for the next pair looks whether the run was halted
#: a queued stereo pair: ``(frame_index, left, right, arrival_ns)``
_Pair = tuple[int, PendingImage, PendingImage, int]


@dataclass(frozen=True)
class LiveRunResult:
    out_dir: Path
    n_frames: int
    skipped: int  # pairs passed over to keep up (max_lag)
    unmatched: dict[str, int]
    closed: bool  # the recorder closed the bag (else it stopped growing for the idle timeout)
    seconds: float
    held: int
    interrupted: bool  # ended by Ctrl-C (or ``stop``): the frames tracked so far were written
    latency_ms: dict[str, float] = field(default_factory=dict)  # mean, median, p95, max
    quality: QualitySummary | None = None  # the per-frame quality flags


@dataclass
class _Shared:
    """What the reader thread collects and the tracking thread reads (under ``lock``)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    topics: TopicSelection | None = None
    bag_pass: BagPass | None = None  # rtd ingest's message pass: camera_infos, joints, tf_static, pairing
    unmatched: dict[str, int] = field(default_factory=dict)
    error: BaseException | None = None


class _PairQueue:
    """The sink of the live :class:`BagPass`: numbers each complete stereo pair (its ``frame_index``, as
    ``rtd ingest`` numbers them) and queues it with ``arrival_ns``, when the message completing it was read."""

    def __init__(self, pairs: queue.Queue[Any]) -> None:  # pairs (_Pair), then _END
        self.pairs = pairs
        self.n = 0
        self.arrival_ns = 0  # set by the reader before it hands over each message

    def add(self, left: PendingImage, right: PendingImage, left_type: str, right_type: str) -> None:
        self.pairs.put((self.n, left, right, self.arrival_ns))
        self.n += 1


class _Reader:
    """The reader thread's work: messages -> :class:`BagPass` (calibration, joints, tf_static, stereo pairs)."""

    def __init__(
        self,
        follower: McapFollower,
        shared: _Shared,
        pairs: queue.Queue[Any],
        overrides: dict[str, str | None],
        tolerance_ns: int,
    ) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.follower = follower
        self.shared = shared
        self.sink = _PairQueue(pairs)
        self.overrides = overrides
        self.options = IngestOptions(sync_tolerance_ns=tolerance_ns)
        self.typestore = get_typestore(Stores.ROS2_HUMBLE)
        self.wanted: set[str] = set()
        self.waiting: deque[LiveMessage] = deque(maxlen=_BUFFER)

    def run(self) -> None:
        try:
            for m in self.follower.messages():
                if self.shared.bag_pass is None:
                    self.waiting.append(m)
                    if not self._choose_topics():
                        continue
                    while self.waiting:
                        self._handle(self.waiting.popleft())
                else:
                    self._handle(m)
            if self.shared.bag_pass is None:
                found = ", ".join(f"{t} ({ty})" for t, ty in self.follower.topics.items()) or "no topics"
                raise BagError(f"{self.follower.path}: the recording never had a stereo camera ({found})")
            self.shared.bag_pass.pairer.finish()
        except BaseException as err:  # handed to the tracking thread
            self.shared.error = err
        finally:
            with self.shared.lock:
                if self.shared.bag_pass is not None:
                    self.shared.unmatched = cast(dict[str, int], dict(self.shared.bag_pass.pairer.unmatched))
            self.sink.pairs.put(_END)

    def _choose_topics(self) -> bool:
        infos = [TopicInfo(topic, msgtype, 1) for topic, msgtype in self.follower.topics.items()]
        try:
            topics = discover_topics(infos, **self.overrides)
        except BagError:
            return False  # not all channels are there yet
        bag_pass = BagPass(topics, self.options, self.sink)
        self.wanted = bag_pass.wanted - {topics.tf}  # the dynamic tf is not needed, and would pile up
        with self.shared.lock:
            self.shared.topics = topics
            self.shared.bag_pass = bag_pass
        return True

    def _handle(self, m: LiveMessage) -> None:
        if m.topic not in self.wanted:
            return
        try:
            msg = self.typestore.deserialize_cdr(m.data, m.msgtype)
        except Exception as err:  # rosbags raises plain exceptions on corrupt CDR
            raise BagError(f"{self.follower.file}: corrupt message on {m.topic} at {m.log_time_ns} ns ({err})") from err
        self.sink.arrival_ns = m.arrival_ns
        with self.shared.lock:
            # only called once _choose_topics has set the bag pass (self.wanted is empty before)
            cast(BagPass, self.shared.bag_pass).handle(m.topic, msg, m.log_time_ns)


class _LiveFrames:
    """The queued stereo pairs as the pipeline's frames: past ``max_lag`` waiting pairs it skips to the newest,
    it decodes the images (when the segmenter needs them), and it notes each frame's arrival time and decode
    milliseconds in ``taken`` (by frame index) for the tracking thread. Waiting for a pair ends when ``halt``
    is set, so that the thread it runs in can be joined."""

    def __init__(
        self,
        pairs: queue.Queue[Any],
        shared: _Shared,
        segmenter: Segmenter,
        max_lag: int | None,
        halt: threading.Event,
    ) -> None:
        self.pairs, self.shared, self.segmenter, self.max_lag, self.halt = pairs, shared, segmenter, max_lag, halt
        self.skipped = 0
        self.taken: dict[int, tuple[int, float]] = {}
        self._head: _Pair | None = None

    def _next(self) -> _Pair | None:
        """The next pair to track, or ``None`` when the recording has ended or the run is halted."""
        item = None
        while item is None:
            if self.halt.is_set():
                return None
            try:
                item = self.pairs.get(timeout=_POLL_S)
            except queue.Empty:
                continue
        while self.max_lag is not None and item is not _END and self.pairs.qsize() > self.max_lag:
            newer = self.pairs.get()
            if newer is _END:
                self.pairs.put(_END)
                break
            item, self.skipped = newer, self.skipped + 1
        if item is _END:
            self.pairs.put(_END)  # for any later call
            return None
        return cast(_Pair, item)  # not _END: a pair

    def first(self) -> _Pair | None:
        """Wait for the first pair (the calibration and the joints come with it); ``None``: there is none."""
        self._head = self._next()
        return self._head

    def frames(self) -> Iterator[StereoFrame]:
        item = self._head
        while item is not None:
            index, left, right, arrival_ns = item
            td = time.perf_counter()
            if self.segmenter.needs_images:
                topics = self.shared.topics
                assert topics is not None
                frame = StereoFrame(
                    index,
                    left.stamp_ns,
                    decode_image(left.msg, topics.left_type),
                    decode_image(right.msg, topics.right_type),
                )
            else:
                frame = index_frame(index, left.stamp_ns)
            self.taken[index] = (arrival_ns, 1000 * (time.perf_counter() - td))
            yield frame
            item = self._next()


def _rig(shared: _Shared) -> StereoRig:
    with shared.lock:
        state = shared.bag_pass
        assert state is not None
        calibration = stereo_calibration(state.cam_info["left"], state.cam_info["right"], list(state.static_edges))
    rig = calibration.rig()
    if rig.left.distorted or rig.right.distorted:
        raise TrackError("the tracker renders pinhole cameras: the recorded images must be rectified")
    return rig


def _wait_for_calibration_and_joints(shared: _Shared, bag: Any, timeout_s: float) -> None:
    """Wait (up to ``timeout_s``) for both camera_infos and a first joint state: they come with the first images."""
    deadline = time.monotonic() + timeout_s
    while True:
        with shared.lock:
            state = shared.bag_pass
            if state is not None and state.joints is None:
                raise TrackError(f"{bag}: the recording has no joint-state topic; the tracker needs the joints")
            ready = state is not None and len(state.cam_info) == 2 and state.joints is not None and len(state.joints)
        if ready:
            return
        if shared.error is not None:
            raise shared.error
        if time.monotonic() > deadline:
            raise BagError(f"{bag}: no camera_info for both cameras and joint states within {timeout_s:g} s")
        time.sleep(0.005)


_JOINT_WINDOW = 64  # samples on each side of a frame stamp that its interpolation looks at


def _joints(shared: _Shared, stamp_ns: int, names: tuple[str, ...]) -> np.ndarray:
    """The robot's joints at ``stamp_ns``, interpolated as ``rtd ingest`` does (:func:`joints_at`) from the
    samples around the stamp: the recorder only grows, and sorting all of it for every frame would not."""
    with shared.lock:
        recorder = shared.bag_pass.joints if shared.bag_pass is not None else None
        if recorder is None or not len(recorder):
            raise TrackError("no joint states have arrived: the tracker needs the robot's joint positions")
        k = bisect.bisect_left(recorder.stamp_ns, stamp_ns)  # samples arrive in (nearly) stamp order
        lo, hi = max(0, k - _JOINT_WINDOW), k + _JOINT_WINDOW
        window = JointRecorder(
            recorder.topic,
            recorder.names,
            recorder.stamp_ns[lo:hi],
            recorder.receive_ns[lo:hi],
            recorder.position[lo:hi],
        )
    at = joints_at(np.array([stamp_ns]), window)
    missing = [n for n in names if n not in at.names]
    if missing:
        raise TrackError(f"the joint states lack the robot's joints {missing} (have {list(at.names)})")
    return at.position[0, [at.names.index(n) for n in names]]


def track_live(
    bag: str | Path,
    segmenter: Segmenter,
    T_init: np.ndarray,
    robot: RobotModel,
    config: TrackerConfig,
    out_dir: str | Path,
    *,
    name: str,
    resolution: str = "full",
    occluders: tuple[Occluder, ...] = (),
    topics: dict[str, str | None] | None = None,
    sync_tolerance_ms: float = 5.0,
    idle_timeout_s: float = 10.0,
    max_lag: int | None = None,
    pipeline: bool = True,
    threads: int | None = None,
    queue_depth: int = 1,
    force: bool = False,
    progress: Callable[[int], None] | None = None,
    stop: threading.Event | None = None,
    edge_bias_width: int | None = None,
) -> LiveRunResult:
    """Track a recording in progress; writes ``out_dir/tracks/<name>/`` when the recording ends.

    ``topics``: overrides of the topic discovery (``left``, ``right``, ``left_info``, ``right_info``,
    ``joints``). ``max_lag``: skip to the newest pair when more than this many wait (``None``: track every
    pair, however late). ``pipeline``: segment the next pair while this one is optimised (threads, as
    ``rtd track``'s pipeline: :mod:`tracking.pipeline`); ``False`` does one after the other. ``threads``: the
    CPU thread budget (default: torch's). ``queue_depth``: segmented pairs that may wait for the optimiser
    (one: the latency matters more than smoothing out uneven stages). ``stop``: set it to end the run early
    (the frames tracked so far are written). ``edge_bias_width``: the image width at which
    ``config.edge_bias_px`` was measured, when it may differ from the render width (as in
    :func:`tracking.run.track_sequence`).
    """
    if max_lag is not None and max_lag < 0:
        raise TrackError(f"`max_lag` must be at least 0, got {max_lag}", param="max_lag")
    if resolution not in ("full", "low"):
        raise TrackError(f"`resolution` {resolution!r} is unknown; use full or low", param="resolution")
    if queue_depth < 1:
        raise TrackError(f"`queue_depth` must be at least 1, got {queue_depth}", param="queue_depth")
    check_output(Path(out_dir) / "tracks" / name, force=force)  # a run that cannot be written is not started
    plan = thread_plan(threads, pipelined=pipeline, light_segmenter=not segmenter.needs_images)
    mode: Literal["threads", "sequential"] = "threads" if pipeline else "sequential"
    t0 = time.perf_counter()
    stop = stop or threading.Event()
    follower = McapFollower(bag, idle_timeout_s=idle_timeout_s, stop=stop)
    shared = _Shared()
    pairs: queue.Queue[Any] = queue.Queue()
    reader = _Reader(follower, shared, pairs, dict(topics or {}), round(sync_tolerance_ms * 1e6))
    thread = threading.Thread(target=reader.run, name="rtd-follow", daemon=True)
    thread.start()
    halt = threading.Event()  # ends the pipeline's stages (set by run_pipeline when it returns)
    source = _LiveFrames(pairs, shared, segmenter, max_lag, halt)
    tracker: StereoTracker | None = None
    size: tuple[int, int] = (0, 0)
    seg_size: tuple[int, int] = (0, 0)
    record = TrackRecord()
    interrupted = False

    def segment(frame: StereoFrame) -> tuple[np.ndarray, np.ndarray]:
        return checked_probabilities(segmenter.spec, segmenter.segment(frame), seg_size, size)

    def optimise(frame: StereoFrame, segs: tuple[np.ndarray, np.ndarray]) -> Any:
        assert tracker is not None
        return tracker.step(segs[0], segs[1], _joints(shared, frame.stamp_ns, robot.joint_names))

    def on_frame(frame: StereoFrame, r: Any, stages: FrameTiming) -> None:
        done_ns = time.monotonic_ns()
        arrival_ns, decode_ms = source.taken.pop(frame.frame_index)
        latency_ms = (done_ns - arrival_ns) / 1e6
        record.add(
            frame.frame_index,
            frame.stamp_ns,
            r,
            decode_ms=decode_ms,
            segment_ms=stages.segment_ms,
            latency_ms=latency_ms,
        )
        if progress is not None:
            progress(len(record))

    try:
        if source.first() is not None:
            _wait_for_calibration_and_joints(shared, bag, idle_timeout_s)
            rig = _rig(shared)
            seg_size = segmenter.output_size((rig.left.width, rig.left.height))
            if resolution == "low":
                rig = rig.scaled(*seg_size)
            size = (rig.left.width, rig.left.height)
            config = bias_at_render_width(config, edge_bias_width, size[0])
            tracker = StereoTracker(robot, rig, T_init, config, occluders=occluders)
            with intra_op_threads(plan.intra):
                run_pipeline(
                    source.frames(),
                    segment,
                    optimise,
                    mode=mode,
                    depth=queue_depth,
                    decode_thread=plan.decode_thread,
                    on_frame=on_frame,
                    stop=halt,
                )
    except KeyboardInterrupt:
        interrupted = True  # keep what was tracked
    finally:
        halt.set()
        stop_requested = stop.is_set()
        stop.set()  # ends the follower if we leave early
        thread.join()
    skipped = source.skipped
    interrupted = interrupted or stop_requested
    if shared.error is not None and not isinstance(shared.error, KeyboardInterrupt):
        raise shared.error
    n = len(record)
    if n == 0:
        raise BagError(f"{bag}: the recording ended without a stereo pair to track")
    latency = np.asarray(record.timing["latency_ms"])
    stats = {
        "mean": float(latency.mean()),
        "median": float(np.median(latency)),
        "p95": float(np.percentile(latency, 95)),
        "max": float(latency.max()),
    }
    assert tracker is not None
    seconds = time.perf_counter() - t0
    quality = record.quality()
    meta = record.meta(
        config=config,
        robot=robot,
        rig=tracker.rig,
        segmenter=segmenter,
        T_init=T_init,
        occluders=occluders,
        quality=quality,
        reverse=False,
        resolution=resolution,
        pipeline={
            "mode": mode,
            "queue_depth": queue_depth,
            "thread_budget": plan.budget,
            "intra_op_threads": plan.intra,
            "decode_thread": plan.decode_thread,
            "frames_per_s": n / seconds if seconds > 0 else None,
        },
        seconds=seconds,
        extra={
            "live": {
                "bag": str(follower.file),
                "closed_by_recorder": follower.closed,
                "ends_inside_a_record": follower.truncated,
                "topics": shared.topics.to_dict() if shared.topics else None,
                "skipped_pairs": skipped,
                "interrupted": interrupted,
                "max_lag": max_lag,
                "unmatched_images": shared.unmatched,
                "latency_ms": stats,
            },
        },
    )
    out = write_record(Path(out_dir) / "tracks" / name, record, meta, force=force)
    return LiveRunResult(
        out_dir=out,
        n_frames=n,
        skipped=skipped,
        unmatched=shared.unmatched,
        closed=follower.closed,
        seconds=seconds,
        held=record.held,
        interrupted=interrupted,
        latency_ms=stats,
        quality=quality,
    )
