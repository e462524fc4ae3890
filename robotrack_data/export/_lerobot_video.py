"""Remuxing rtd's H.264 videos into LeRobot v3 video files: packets copied, never re-encoded.

LeRobot v3 stores a camera's episodes one after another in ``videos/<key>/chunk-CCC/file-FFF.mp4`` and finds an
episode's frames by time: frame ``i`` of an episode is the frame shown at ``from_timestamp + i / fps`` seconds
(within ``tolerance_s``, 1e-4 s by default). rtd writes frame ``i`` at pts ``i * ticks`` in the time base
``1 / (fps_video * ticks)``, where ``fps_video`` is a playback rate from the bag's duration (not a whole number).
A remux keeps every packet's bytes and its integer pts / dts and only changes the time base to
``1 / (fps * ticks)`` for the dataset's whole-number ``fps``; the episodes that follow in the same file are
shifted by the frames before them. Decoding then gives exactly the frames ``Sequence.frame(i)`` gives.

Several sequences share one file only when their streams are interchangeable (the same codec parameters,
SPS/PPS included, and the same size); otherwise, and when a file reached the size limit, the next file starts.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import cast

import av

from robotrack_data.export.errors import RemuxError


@dataclass(frozen=True)
class StreamKey:
    """What must agree for two videos' packets to share one output stream."""

    codec: str
    width: int
    height: int
    pix_fmt: str | None
    extradata: bytes


@dataclass(frozen=True)
class Segment:
    """Where one episode's frames went: the output file, its first frame in it and its frame count."""

    path: Path
    first_frame: int
    frames: int


def probe(path: Path) -> tuple[StreamKey, int]:
    """The stream key and the packet bytes of the video at ``path``."""
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            ctx = stream.codec_context
            key = StreamKey(ctx.name, ctx.width, ctx.height, ctx.pix_fmt, bytes(ctx.extradata or b""))
            size = sum(p.size for p in container.demux(stream) if p.size)
    except (av.error.FFmpegError, IndexError, OSError) as err:
        raise RemuxError(f"{path}: cannot read the video ({err})") from err
    return key, size


class VideoFile:
    """One LeRobot video file being written: episodes' packets appended, retimed to ``fps``.

    ``ticks`` (per frame) is taken from the first video; every video appended must have whole ticks per frame
    equal to it, a constant frame duration and frames at pts ``start + i * ticks``."""

    def __init__(self, path: Path, fps: int) -> None:
        self.path = path
        self.fps = fps
        self.frames = 0
        self.bytes = 0
        self.key: StreamKey | None = None
        self._container = av.open(str(path), "w", format="mp4")
        self._stream: av.video.stream.VideoStream | None = None
        self._ticks = 0

    def append(self, src: Path, key: StreamKey) -> Segment:
        """Copy every packet of ``src`` after the frames already in the file; returns the episode's segment."""
        with av.open(str(src)) as inp:
            ist = inp.streams.video[0]
            # av's stubs type the rates and the time base Fraction | None
            rate = cast(Fraction, ist.average_rate or ist.guessed_rate)
            ticks_fraction = 1 / (Fraction(rate) * Fraction(cast(Fraction, ist.time_base)))
            if ticks_fraction.denominator != 1:
                raise RemuxError(
                    f"{src}: a frame lasts {ticks_fraction} ticks of its time base, not a whole number; "
                    "re-ingest the sequence (rtd ingest) to remux it"
                )
            ticks = int(ticks_fraction)
            if self._stream is None:
                self._stream = self._container.add_stream_from_template(ist)
                self._stream.time_base = Fraction(1, self.fps * ticks)
                self._ticks = ticks
                self.key = key
            elif ticks != self._ticks or key != self.key:
                raise RemuxError(f"{src}: its stream does not match the file's first ({self.path})")
            start = ist.start_time or 0
            offset = self.frames * ticks
            time_base = Fraction(1, self.fps * ticks)
            count = 0
            for packet in inp.demux(ist):
                if packet.size == 0 or packet.pts is None:
                    continue
                if (packet.pts - start) % ticks:
                    raise RemuxError(f"{src}: a frame at pts {packet.pts} is off the {ticks}-tick frame grid")
                dts = packet.dts if packet.dts is not None else packet.pts
                packet.pts = packet.pts - start + offset
                packet.dts = dts - start + offset
                packet.duration = ticks
                packet.time_base = time_base
                packet.stream = self._stream
                self._container.mux(packet)
                self.bytes += packet.size
                count += 1
        segment = Segment(self.path, self.frames, count)
        self.frames += count
        return segment

    def close(self) -> None:
        self._container.close()

    def __enter__(self) -> VideoFile:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
