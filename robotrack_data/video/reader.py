"""Frame-accurate reading of H.264 videos (sequential and random access).

Frame ``i`` is the ``i``-th frame in presentation order, whose pts (in the stream's time base) is
``start + i * ticks`` with ``ticks = 1 / (fps * time_base)``; the reader maps pts to indices exactly.

Random access: a seek lands on the keyframe at or before the target, then frames are decoded forward until
the one whose pts is the target's (the frame after a seek is rarely the target). The open container and
the decode position are kept, so reading ``i + 1`` after ``i`` (or any later frame before the next keyframe)
decodes forward without seeking.
"""

from __future__ import annotations

import bisect
import os
from collections.abc import Iterable, Iterator
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import Any

import av
import cv2
import numpy as np
from av.video.reformatter import ColorRange

from robotrack_data.video.errors import VideoError

# Without a full sample index, decode forward instead of seeking when the target is at most this far ahead.
_FORWARD_LIMIT = 32
# AVColorSpace values (frame.colorspace) decoded with the BT.601 matrix: unspecified, bt470bg, smpte170m
_BT601_COLORSPACES = (2, 5, 6)


def _decode(container: Any, stream: Any) -> Iterator[av.VideoFrame]:
    """The frames of ``stream`` from the container's position on. A function, not a method: a generator that
    held the reader would make a reference cycle, and a reader dropped unclosed would then wait for the
    garbage collector (in a forked DataLoader worker, forever) instead of being freed at once."""
    for packet in container.demux(stream):
        yield from packet.decode()


class VideoReader:
    """An open video file: ``n_frames``, ``fps``, ``width``, ``height``; frames as ``(H, W, 3)`` uint8 BGR.

        with VideoReader("left.mp4") as video:
            for index, pts, frame in video:  # sequential decode, one frame in memory at a time
                ...
            frame = video.read(17)  # frame-accurate random access

    ``threads``: the decoder's threads (``None``: FFmpeg's choice, one per core). A pipelined tracker gives
    decoding one, so that it does not take the cores of the stages beside it.

    Raises :class:`VideoError` for a missing file, a file that is not a video or is truncated, and an
    out-of-range index.
    """

    def __init__(self, path: str | os.PathLike[str], *, threads: int | None = None) -> None:
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise VideoError(f"decoder threads must be a positive int or None, got {threads!r}")
        self.threads = threads
        self.path = Path(path)
        if not self.path.is_file():
            raise VideoError(f"video {self.path} does not exist")
        try:
            self._container = av.open(str(self.path), "r")
        except (av.error.FFmpegError, OSError) as err:
            raise VideoError(f"cannot open {self.path} as a video (not a video, or a truncated file): {err}") from err
        try:
            self._init_stream()
        except BaseException:
            self._container.close()
            raise

    def _init_stream(self) -> None:
        if not self._container.streams.video:
            raise VideoError(f"{self.path} has no video stream")
        stream = self._stream = self._container.streams.video[0]
        stream.codec_context.thread_type = "AUTO"
        if self.threads is not None:
            stream.codec_context.thread_count = self.threads
        fps = stream.average_rate or stream.guessed_rate or stream.base_rate
        if not fps or stream.time_base is None:
            raise VideoError(f"{self.path} has no frame rate or time base")
        self.fps: Fraction = Fraction(fps)
        self.time_base: Fraction = Fraction(stream.time_base)
        self.width: int = stream.codec_context.width
        self.height: int = stream.codec_context.height
        self.ticks_per_frame: Fraction = 1 / (self.fps * self.time_base)
        self.start_pts: int = stream.start_time or 0
        entries = [e for e in stream.index_entries if not e.is_discard]
        size = self._container.size
        if entries and size is not None and size > 0:
            end = max(e.pos + e.size for e in entries)
            if end > size:
                raise VideoError(f"{self.path} is truncated: its frames need {end} bytes, the file has {size}")
        header = stream.frames
        if header > 0 and header == len(entries):
            self.n_frames: int = header
            # every sample is indexed (decode order); closed-GOP keyframes sit at their display index
            self._keyframes: list[int] | None = [i for i, e in enumerate(entries) if e.is_keyframe]
        else:
            self.n_frames = self._count_packets()
            self._keyframes = None
        if self.n_frames == 0:
            raise VideoError(f"{self.path} has no frames")
        self._frames: Iterator[av.VideoFrame] | None = None
        self._next: int | None = None  # index the decoder yields next (None: unknown, e.g. before any read)
        self._last: tuple[int, av.VideoFrame] | None = None
        self.seeks = 0  # seeks done so far (sequential reads do none)
        self._closed = False

    def _count_packets(self) -> int:
        """Count the stream's packets (the header's frame count is missing or disagrees with the index)."""
        try:
            return sum(1 for packet in self._container.demux(self._stream) if packet.size > 0)
        except av.error.FFmpegError as err:
            raise VideoError(f"{self.path} is unreadable (truncated or corrupt?): {err}") from err

    # -- public API -------------------------------------------------------------------------------
    def read(self, index: int) -> np.ndarray:
        """Frame ``index`` (0-based, presentation order) as a new ``(height, width, 3)`` uint8 BGR array."""
        return self._to_bgr(self._frame(index))

    def read_many(self, indices: Iterable[int]) -> list[np.ndarray]:
        """Frames at ``indices`` (any order, repeats allowed), returned in that order.

        Decodes each distinct frame once, in ascending order, so sorted or clustered indices cost one seek per
        keyframe interval at most. Memory: the returned frames.
        """
        wanted = list(indices)
        for i in wanted:
            self._check_index(i)
        wanted = [int(i) for i in wanted]
        frames = {i: self.read(i) for i in sorted(set(wanted))}
        seen: set[int] = set()
        out = []
        for i in wanted:
            out.append(frames[i] if i not in seen else frames[i].copy())
            seen.add(i)
        return out

    def __iter__(self) -> Iterator[tuple[int, int, np.ndarray]]:
        """Yield ``(index, pts, frame_bgr)`` for every frame in order; pts in ``time_base`` units."""
        for i in range(self.n_frames):
            frame = self._frame(i)
            assert frame.pts is not None  # _decode_next rejects frames without timestamps
            yield i, frame.pts, self._to_bgr(frame)

    def __len__(self) -> int:
        return self.n_frames

    def index_of(self, pts: int) -> int:
        """The frame index of a pts in the stream's time base."""
        return round((pts - self.start_pts) / self.ticks_per_frame)

    def pts_of(self, index: int) -> int:
        """The pts (stream time base) of frame ``index``."""
        return self.start_pts + round(index * self.ticks_per_frame)

    def close(self) -> None:
        """Close the file (idempotent)."""
        self._closed = True
        self._frames = None
        self._last = None
        self._container.close()

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # -- decoding ---------------------------------------------------------------------------------
    def _check_index(self, index: int) -> None:
        if self._closed:
            raise VideoError(f"{self.path} is closed")
        if not isinstance(index, (int, np.integer)) or not 0 <= index < self.n_frames:
            raise VideoError(f"frame index {index!r} out of range for {self.path} ({self.n_frames} frames)")

    def _frame(self, index: int) -> av.VideoFrame:
        self._check_index(index)
        index = int(index)
        if self._last is not None and self._last[0] == index:
            return self._last[1]
        frame = self._decode_next() if self._can_decode_forward_to(index) else self._seek(index)
        while (i := self._position()) < index:
            frame = self._decode_next()
        if i != index:
            raise VideoError(f"{self.path}: frame {index} is missing (decoding jumped to frame {i})")
        return frame

    def _position(self) -> int:
        assert self._last is not None
        return self._last[0]

    def _can_decode_forward_to(self, index: int) -> bool:
        if self._frames is None or self._next is None or index < self._next:
            return False
        if self._keyframes is None:
            return index - self._next <= _FORWARD_LIMIT
        # no keyframe in (next, index]: a seek would restart at or before the current position
        return bisect.bisect_right(self._keyframes, index) == bisect.bisect_right(self._keyframes, self._next)

    def _seek(self, index: int) -> av.VideoFrame:
        """Seek to the keyframe at or before frame ``index``; return the first frame decoded from there."""
        back = 0
        while True:
            start = max(index - back, 0)
            try:
                self._container.seek(self.pts_of(start), stream=self._stream, backward=True)
                self.seeks += 1
            except av.error.FFmpegError as err:
                raise VideoError(f"{self.path}: seeking to frame {start} failed: {err}") from err
            self._frames = _decode(self._container, self._stream)
            self._next, self._last = None, None
            frame = self._decode_next()
            if self._position() <= index or start == 0:
                return frame
            back = max(2 * back, 30)  # landed after the target (an index whose timestamps lie): go further back

    def _decode_next(self) -> av.VideoFrame:
        assert self._frames is not None
        try:
            frame = next(self._frames)
        except StopIteration:
            self._frames = None
            last = self._last[0] if self._last is not None else None
            raise VideoError(
                f"{self.path} ended after frame {last} although it has {self.n_frames} frames (truncated?)"
            ) from None
        except av.error.FFmpegError as err:
            self._frames = None
            raise VideoError(f"{self.path} cannot be decoded (truncated or corrupt?): {err}") from err
        if frame.pts is None:
            raise VideoError(f"{self.path} has frames without timestamps")
        index = self.index_of(frame.pts)
        self._last = (index, frame)
        self._next = index + 1
        return frame

    def _to_bgr(self, frame: av.VideoFrame) -> np.ndarray:
        """``(H, W, 3)`` uint8 BGR; BT.601 tv-range yuv420p via OpenCV (faster and closer than swscale)."""
        if (
            frame.format.name == "yuv420p"
            and frame.colorspace in _BT601_COLORSPACES
            and frame.color_range != ColorRange.JPEG
            and frame.width % 2 == 0
            and frame.height % 2 == 0
        ):
            return cv2.cvtColor(frame.to_ndarray(), cv2.COLOR_YUV2BGR_I420)
        return frame.to_ndarray(format="bgr24")
