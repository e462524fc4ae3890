"""Tracking a whole sequence: segmentation in, ``tracks/<run>/poses.parquet`` + ``meta.json`` out.

The segmentation comes from a segmenter (:mod:`tracking.segment`): precomputed masks (a folder, as with
``rtd track --masks DIR``: PNG folders ``DIR/left/``, ``DIR/right/`` or mask videos ``DIR/left.mp4``,
``DIR/right.mp4``, 8-bit probabilities indexed by ``frame_index``, any resolution) or a segmenter run
inline on the decoded images (``rtd track --segmenter SPEC``). Either way the tracker sees the same 8-bit
probabilities, converted and resized by :func:`robotrack_data.masks.probabilities`, so a run with an inline
segmenter and a run on the masks ``rtd segment`` wrote with it give the same poses.

Frames go decode -> segment -> optimise, overlapped across frames (:mod:`tracking.pipeline`: threads on
CPU, two CUDA streams for a TorchScript segmenter on CUDA) or sequentially (``pipeline=False``). Per-frame
stage timings go into ``poses.parquet`` (``decode_ms``, ``segment_ms``, ``ms`` = optimisation,
``latency_ms``) and their means into ``meta.json``; both are written by :mod:`tracking.record`, as for a
live run.

``resolution="full"`` renders at the sequence's image size (masks are resized to it); ``"low"`` renders at
the segmenter's output size (the stored masks' size, or the network's fitted input size; the cameras are
rescaled, pixel centres respected). A ``reverse`` run plays the sequence backwards from the last frame; its
rows still carry the sequence's own ``frame_index``. The initial pose file is JSON
``{"T_cam_base": [[4 rows]]}``, a roboreg-style 4x4 ``.npy`` / ``.csv`` holding ``T_cam_base``, or a
synthetic ``truth.parquet`` (the calibrated start: its first frame, or its last for a reverse run).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np

from robotrack_data.atomic import check_output
from robotrack_data.calibration_file import is_calibration, parse_calibration, read_calibration
from robotrack_data.frames import StereoFrame
from robotrack_data.geometry import check_transform
from robotrack_data.masks import probabilities
from robotrack_data.progress import ProgressFn
from robotrack_data.robot import RobotModel
from robotrack_data.sequence import Sequence
from robotrack_data.tables import column_matrices, read_table
from robotrack_data.transform_json import TransformFileError, read_transform_json
from tracking.config import bias_at_render_width
from tracking.errors import TrackError
from tracking.occluders import Occluder
from tracking.pipeline import FrameTiming, intra_op_threads, run_pipeline, thread_plan
from tracking.pipeline import Mode as PipelineMode
from tracking.quality import QualitySummary
from tracking.record import TrackRecord, write_record
from tracking.segment import Segmenter, sequence_frames
from tracking.segment.base import AsyncSegmenter, is_asynchronous
from tracking.segment.precomputed import PrecomputedSegmenter
from tracking.tracker import FrameResult, StereoTracker, TrackerConfig

Resolution = Literal["full", "low"]


def checked_probabilities(
    spec: str, pair: tuple[np.ndarray, np.ndarray], seg_size: tuple[int, int], size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """A segmenter's ``(left, right)`` 8-bit probabilities, checked to be ``seg_size`` ``(w, h)`` uint8
    (its ``output_size``), as the tracker's float probabilities at the render ``size``."""
    for view, prob in zip(("left", "right"), pair, strict=True):
        if prob.dtype != np.uint8 or prob.shape != (seg_size[1], seg_size[0]):
            raise TrackError(
                f"{spec}: {view} probabilities are {prob.shape} {prob.dtype}, "
                f"expected ({seg_size[1]}, {seg_size[0]}) uint8"
            )
    return probabilities(pair[0], size), probabilities(pair[1], size)


@dataclass(frozen=True)
class TrackRunResult:
    out_dir: Path
    n_frames: int
    seconds: float
    regimes: dict[str, int]
    held: int
    pipeline: str = "sequential"
    loop_fps: float = float("nan")  # frames per second of the decode/segment/optimise loop alone
    stages: dict[str, Any] = field(default_factory=dict)  # meta.json's "pipeline": mode, threads, mean stage times
    quality: QualitySummary | None = None  # the per-frame quality flags: counts, empty segmentations, lost frames
    edge_bias_px: float = 0.0  # the edge-bias estimate at the run's last frame

    @property
    def fps(self) -> float:
        return self.n_frames / self.seconds if self.seconds > 0 else float("nan")


def read_init(path: str | Path, *, reverse: bool = False) -> np.ndarray:
    """``T_cam_base`` (4, 4) from JSON ``{"T_cam_base": ...}``, a 4x4 ``.npy`` / ``.csv``, or a synthetic
    ``truth.parquet`` (its first frame; the last one for a reverse run)."""
    path = Path(path)
    if path.suffix == ".parquet":
        T_all = column_matrices(read_table(path, "truth"), "T_cam_base")
        return cast(np.ndarray, T_all[-1 if reverse else 0])
    if path.suffix not in (".npy", ".csv"):
        try:
            return read_transform_json(path, "T_cam_base")
        except TransformFileError as err:  # what an initial pose may be, after what is wrong with this one
            raise TrackError(
                f"{err}; an initial pose is a JSON with T_cam_base (as rtd calibrate writes), a 4x4 .npy or .csv, "
                "or a truth.parquet"
            ) from err
    try:
        T = np.load(path) if path.suffix == ".npy" else np.loadtxt(path, delimiter=",")
    except (OSError, ValueError) as err:
        raise TrackError(f"{path}: cannot read an initial T_cam_base ({err})") from err
    return check_transform(T, f"{path}: T_cam_base", atol=1e-6, error=TrackError)


def init_provenance(path: str | Path) -> dict[str, str]:
    """Where an initial pose came from, for ``meta.json``: ``kind`` ``truth`` (a synthetic truth.parquet),
    ``calibration`` (an ``rtd calibrate`` JSON) or ``file``, and the path."""
    path = Path(path)
    kind = "file"
    if path.suffix == ".parquet":
        kind = "truth"
    elif path.suffix == ".json":
        kind = "calibration" if read_calibration(path, error=TrackError) is not None else "file"
    return {"kind": kind, "source": str(path)}


def read_edge_bias(path: str | Path) -> tuple[float, int | None] | None:
    """The edge bias a calibration JSON estimated: ``(px, width)`` (``edge_bias_px``, in pixels of the render
    width it was measured at, ``edge_bias.resolution``; ``None`` width when not recorded), or None (another
    kind of file, or none recorded)."""
    path = Path(path)
    if path.suffix != ".json":
        return None
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict):
        return None
    if is_calibration(doc):
        doc = parse_calibration(doc, str(path), TrackError)  # its format version, then its schema
    value = doc.get("edge_bias_px")
    edge_bias = doc.get("edge_bias")
    resolution = edge_bias.get("resolution") if isinstance(edge_bias, dict) else None
    if not (isinstance(value, (int, float)) and np.isfinite(value)):
        return None
    width = int(resolution[0]) if isinstance(resolution, list) and resolution and resolution[0] > 0 else None
    return float(value), width


def _segmenter_of(masks: str | Path | Segmenter) -> tuple[Segmenter, bool]:
    """``(segmenter, owned)``: a folder of masks becomes a ``masks:DIR`` segmenter (closed by us)."""
    if isinstance(masks, (str, Path)):
        return PrecomputedSegmenter(masks), True
    if not isinstance(masks, Segmenter):
        raise TrackError(f"expected a masks folder or a segmenter, got {type(masks).__name__}")
    return masks, False


def track_sequence(
    seq: Sequence,
    masks: str | Path | Segmenter,
    T_init: np.ndarray,
    robot: RobotModel,
    config: TrackerConfig,
    *,
    name: str,
    reverse: bool = False,
    resolution: Resolution = "full",
    pipeline: bool = True,
    threads: int | None = None,
    queue_depth: int = 2,
    occluders: tuple[Occluder, ...] = (),
    force: bool = False,
    progress: ProgressFn | None = None,
    init_source: dict[str, str] | None = None,
    edge_bias_width: int | None = None,
) -> TrackRunResult:
    """Track every frame of ``seq`` and write ``seq/tracks/<name>/``.

    ``masks``: a folder of precomputed masks or a :class:`~tracking.segment.Segmenter` (run inline).
    ``pipeline``: overlap decode, segmentation and optimisation of consecutive frames (threads on CPU, CUDA
    streams for an asynchronous segmenter); ``False`` runs them one after the other. ``threads``: the CPU
    thread budget (default: torch's current intra-op thread count); a pipelined run gives torch and OpenCV
    :func:`tracking.pipeline.thread_plan`'s share of it. ``queue_depth``: frames buffered between stages.
    ``occluders``: bodies on robot links that hide the robot but are not segmented as robot (the tag plate,
    :mod:`tracking.occluders`); the pixels they cover are left out of the loss. ``init_source``: where
    ``T_init`` came from (:func:`init_provenance`), recorded in ``meta.json``. ``edge_bias_width``: the image
    width at which ``config.edge_bias_px`` was measured (a calibration's render width), when it may differ
    from the render width: the bias is scaled to the render's pixels.
    """
    check_output(seq.path / "tracks" / name, force=force)  # before a frame is tracked
    t0 = time.perf_counter()
    segmenter, owned = _segmenter_of(masks)
    try:
        rig = seq.rig()
        if rig.left.distorted or rig.right.distorted:
            raise TrackError("the tracker renders pinhole cameras: the sequence's images must be rectified")
        n = len(seq)
        image_size = (rig.left.width, rig.left.height)
        seg_size = segmenter.output_size(image_size)
        if resolution == "low":
            rig = rig.scaled(*seg_size)
        elif resolution != "full":
            raise TrackError(f"`resolution` {resolution!r} is unknown; use full or low", param="resolution")
        size = (rig.left.width, rig.left.height)
        q = seq.joint_positions_for(robot.joint_names)
        order = range(n - 1, -1, -1) if reverse else range(n)
        asynchronous = is_asynchronous(segmenter)
        mode: PipelineMode = "sequential" if not pipeline else ("cuda-streams" if asynchronous else "threads")
        plan = thread_plan(
            threads, pipelined=mode != "sequential", light_segmenter=not segmenter.needs_images or asynchronous
        )
        budget, intra = plan.budget, plan.intra

        def convert(pair: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
            return checked_probabilities(segmenter.spec, pair, seg_size, size)

        config = bias_at_render_width(config, edge_bias_width, size[0])
        tracker = StereoTracker(robot, rig, T_init, config, occluders=occluders)
        record = TrackRecord()

        def optimise(frame: StereoFrame, segs: tuple[np.ndarray, np.ndarray]) -> FrameResult:
            return tracker.step(segs[0], segs[1], q[frame.frame_index])

        def on_frame(frame: StereoFrame, r: FrameResult, timing: FrameTiming) -> None:
            record.add(
                frame.frame_index,
                frame.stamp_ns,
                r,
                decode_ms=timing.decode_ms,
                segment_ms=timing.segment_ms,
                latency_ms=timing.latency_ms,
            )
            if progress is not None:
                progress(len(record), n)

        # the decoder keeps to the thread budget (FFmpeg's default is a thread per core): in a pipelined run each
        # view's decoder gets one thread, as it shares the segment stage's share
        decode_threads = budget if mode == "sequential" else 1
        frames = sequence_frames(seq, segmenter, order, decode_threads=decode_threads)
        t_loop = time.perf_counter()
        with intra_op_threads(intra):
            run_pipeline(
                frames,
                lambda frame: convert(segmenter.segment(frame)),
                optimise,
                mode=mode,
                depth=queue_depth,
                decode_thread=plan.decode_thread,
                submit=segmenter.submit if isinstance(segmenter, AsyncSegmenter) else None,
                finish=lambda pending: convert(pending.result()),
                on_frame=on_frame,
            )
        loop_s = time.perf_counter() - t_loop
        if len(record) != n:
            raise TrackError(f"the pipeline delivered {len(record)} of {n} frames")
        fps = n / loop_s if loop_s > 0 else float("nan")
        quality = record.quality()
        meta = record.meta(
            config=config,
            robot=robot,
            rig=rig,
            segmenter=segmenter,
            T_init=T_init,
            occluders=occluders,
            quality=quality,
            reverse=reverse,
            resolution=resolution,
            pipeline={
                "mode": mode,
                "queue_depth": queue_depth,
                "thread_budget": budget,
                "intra_op_threads": intra,
                "decoder_threads": decode_threads,
                "decode_thread": plan.decode_thread,
                "frames_per_s": fps if loop_s > 0 else None,
            },
            seconds=time.perf_counter() - t0,
            extra={
                "sequence": str(seq.path),
                "masks": segmenter.describe().get("path") if not segmenter.needs_images else None,
                "init": init_source,
            },
        )
        out = write_record(seq.path / "tracks" / name, record, meta, force=force)
        regimes: dict[str, int] = {}
        for r in record.results:
            regimes[r.regime] = regimes.get(r.regime, 0) + 1
        bias = meta["edge_bias_px_final"]
        return TrackRunResult(
            out, n, meta["seconds"], regimes, record.held, mode, fps, meta["pipeline"], quality, bias or 0.0
        )
    finally:
        if owned:
            segmenter.close()
