"""``rtd segment``: a segmenter over a whole sequence -> ``SEQDIR/masks/{left,right}.mp4`` + ``meta.json``.

The videos hold the 8-bit probabilities bit-exactly: lossless RGB H.264
(:meth:`~robotrack_data.video.EncoderSettings.lossless_rgb`, the probability replicated in all three channels),
frame k = ``frame_index`` k, at the segmenter's output size. :mod:`robotrack_data.masks` reads them back
(``rtd track --masks SEQDIR/masks``, the default when the folder exists). The folder is written atomically.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from robotrack_data import __version__
from robotrack_data.atomic import atomic_dir
from robotrack_data.frames import StereoFrame
from robotrack_data.progress import ProgressFn
from robotrack_data.sequence import Sequence
from robotrack_data.sidecars import write_sidecar
from robotrack_data.video import EncoderSettings, VideoReader, VideoWriter
from tracking.segment.base import Segmenter, index_frame
from tracking.segment.errors import SegmentError

MASKS_DIR = "masks"


@dataclass(frozen=True)
class SegmentRunResult:
    out_dir: Path
    n_frames: int
    size: tuple[int, int]
    seconds: float
    segment_ms: float  # mean per stereo frame

    @property
    def fps(self) -> float:
        return self.n_frames / self.seconds if self.seconds > 0 else float("nan")


def sequence_frames(
    seq: Sequence, segmenter: Segmenter, order: range | None = None, *, decode_threads: int | None = None
) -> Iterator[StereoFrame]:
    """The frames a segmenter needs, in ``order`` (default: forward): decoded images, or index-only frames.

    Backward orders decode chunks forward (one keyframe seek each) and hand them out reversed.
    ``decode_threads``: threads per view's decoder (``None``: one per core).
    """
    n = len(seq)
    order = range(n) if order is None else order
    stamps = seq.stamps_ns
    if not segmenter.needs_images:
        for i in order:
            yield index_frame(i, int(stamps[i]))
        return
    if order.step == 1:
        yield from seq.frames(order.start, order.stop, decode_threads=decode_threads)
        return
    if order.step != -1:
        raise SegmentError(f"frames are decoded in steps of +1 or -1, not {order.step}")
    chunk = 16
    stop = order.start + 1
    while stop > order.stop + 1:
        start = max(order.stop + 1, stop - chunk)
        yield from reversed(list(seq.frames(start, stop, decode_threads=decode_threads)))
        stop = start


def _fps(seq: Sequence) -> Fraction:
    with VideoReader(seq.path / "video" / "left.mp4") as video:
        return video.fps


def segment_sequence(
    seq: Sequence,
    segmenter: Segmenter,
    *,
    out: str | Path | None = None,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> SegmentRunResult:
    """Segment every frame of ``seq`` into ``out`` (default ``seq/masks``): two mask videos and ``meta.json``."""
    t_start = time.perf_counter()
    final = Path(out) if out is not None else seq.path / MASKS_DIR
    n = len(seq)
    rig = seq.rig()
    size = segmenter.output_size((rig.left.width, rig.left.height))
    fps = _fps(seq)
    settings = EncoderSettings.lossless_rgb()
    decode_s = segment_s = encode_s = 0.0
    with atomic_dir(final, force=force) as tmp:
        writers = {
            view: VideoWriter(tmp / f"{view}.mp4", size[0], size[1], fps, settings) for view in ("left", "right")
        }
        try:
            frames = sequence_frames(seq, segmenter)
            for k in range(n):
                t0 = time.perf_counter()
                frame = next(frames)
                t1 = time.perf_counter()
                pair = segmenter.segment(frame)
                t2 = time.perf_counter()
                for view, prob in zip(("left", "right"), pair, strict=True):
                    if prob.shape != (size[1], size[0]) or prob.dtype != np.uint8:
                        raise SegmentError(
                            f"{segmenter.spec}: frame {frame.frame_index} {view} is {prob.shape} {prob.dtype}, "
                            f"expected ({size[1]}, {size[0]}) uint8"
                        )
                    writers[view].write(np.repeat(prob[:, :, None], 3, axis=2))
                t3 = time.perf_counter()
                decode_s, segment_s, encode_s = decode_s + t1 - t0, segment_s + t2 - t1, encode_s + t3 - t2
                if progress is not None:
                    progress(k + 1, n)
            videos = {view: w.close().to_dict() for view, w in writers.items()}
        except BaseException:
            for w in writers.values():
                w.abort()
            raise
        for video in videos.values():
            video["path"] = Path(video["path"]).name
        seconds = time.perf_counter() - t_start
        meta = {
            "format": "rtd-masks",
            "rtd_version": __version__,
            "sequence": str(seq.path),
            "segmenter": segmenter.describe(),
            "frames": n,
            "size": list(size),
            "encoding": "8-bit probabilities (255 = robot) in all 3 channels, lossless RGB H.264; "
            "frame k = frame_index k",
            "videos": videos,
            "timings": {
                "seconds": seconds,
                "decode_ms_mean": 1000 * decode_s / n,
                "segment_ms_mean": 1000 * segment_s / n,
                "encode_ms_mean": 1000 * encode_s / n,
            },
        }
        write_sidecar(tmp / "meta.json", meta, "masks", allow_nan=True)
    return SegmentRunResult(final, n, size, seconds, 1000 * segment_s / n)
