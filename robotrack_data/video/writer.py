"""Stream BGR frames into an H.264 mp4, written atomically.

Timestamps: the encoder's time base is exactly ``1 / fps`` (a :class:`~fractions.Fraction`) and frame ``i``
has ``pts = i`` in it; :meth:`VideoWriter.write` returns that pts, which is the 0-based frame index. The mp4
muxer stores the same instants in a finer integer time base of its choosing (e.g. 1/11988 s for 29.97 fps,
1/10240 s for 10 fps, so frame ``i`` is stored as ``i * 400`` or ``i * 1024`` ticks);
:class:`~robotrack_data.video.VideoReader` reports those stored pts and maps them back to indices exactly.

Per frame the writer does only what a bare PyAV loop must do: wrap the caller's array without copying
(``VideoFrame.from_numpy_buffer``), convert it to YUV (``EncoderSettings.conversion``: by default one reused
swscale context, BT.601 tv range, area chroma filter with accurate rounding; or ``cv2.cvtColor``), encode,
mux. ``bench/video_presets.py`` measured it as fast as a bare PyAV loop that hands ``bgr24`` frames to the
encoder, with 1.9 dB higher PSNR at the same size.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import Any, cast

import av
import cv2
import numpy as np
from av.video.reformatter import ColorRange, Colorspace, Interpolation, VideoReformatter

from robotrack_data.atomic import atomic_path
from robotrack_data.video.errors import VideoError
from robotrack_data.video.settings import CONTAINER, EncoderSettings

#: swscale flags of the BGR -> YUV conversion (see the module docstring).
CONVERSION_FLAGS = Interpolation.AREA | Interpolation.ACCURATE_RND
_MAX_FPS_DENOMINATOR = 1_000_000
_AVCOL_SPC_SMPTE170M = 6  # FFmpeg's AVColorSpace (swscale's Colorspace enum numbers differ)


def exact_fps(fps: float | int | Fraction | str) -> Fraction:
    """``fps`` as an exact positive fraction: 29.97 -> 2997/100, 30000/1001 (or its float) -> 30000/1001."""
    try:
        value = Fraction(fps)
    except (TypeError, ValueError) as err:
        raise VideoError(f"fps must be a positive number, got {fps!r}") from err
    if isinstance(fps, float):
        value = value.limit_denominator(_MAX_FPS_DENOMINATOR)
    if value <= 0 or value.denominator > _MAX_FPS_DENOMINATOR:
        raise VideoError(f"fps must be positive with a denominator of at most {_MAX_FPS_DENOMINATOR}, got {fps!r}")
    return value


@dataclass(frozen=True)
class VideoInfo:
    """What :meth:`VideoWriter.close` wrote.

    Attributes:
        path: the final mp4.
        frames: number of frames (pts 0 .. frames - 1 in the time base ``1 / fps``).
        width, height: frame size in pixels.
        fps: exact frame rate in frames per second.
        settings: ``EncoderSettings.to_dict()`` (every value that reached the encoder).
        bytes: file size in bytes.
    """

    path: Path
    frames: int
    width: int
    height: int
    fps: Fraction
    settings: dict[str, Any]
    bytes: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form; ``fps`` as ``"num/den"`` (exact) and ``fps_float``."""
        return {
            "path": str(self.path),
            "frames": self.frames,
            "width": self.width,
            "height": self.height,
            "fps": f"{self.fps.numerator}/{self.fps.denominator}",
            "fps_float": float(self.fps),
            "settings": self.settings,
            "bytes": self.bytes,
        }


class VideoWriter:
    """Context manager that encodes ``(height, width, 3)`` uint8 BGR frames one at a time into ``path``.

    Frames are streamed to the encoder, never kept. The mp4 is written to a hidden ``.partial`` sibling and
    renamed onto ``path`` by :meth:`close` (an existing ``path`` is replaced only then); an exception inside
    the ``with`` block (KeyboardInterrupt included) or :meth:`abort` removes it, leaving nothing.

        with VideoWriter(out / "left.mp4", 1920, 1080, fps=10.0) as writer:
            for image in images:
                writer.write(image)
        info = writer.info
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        width: int,
        height: int,
        fps: float | int | Fraction | str,
        settings: EncoderSettings | None = None,
    ) -> None:
        self.path = Path(path)
        self.settings = settings if settings is not None else EncoderSettings()
        self.fps = exact_fps(fps)
        _check_size(width, height, self.settings.pix_fmt)
        self.width, self.height = width, height
        self._shape = (height, width, 3)
        self._frames = 0
        self._closed = False
        self.info: VideoInfo | None = None
        self._opencv = self.settings.is_yuv and self.settings.conversion == "opencv"
        self._reformatter = VideoReformatter() if self.settings.is_yuv and not self._opencv else None
        self._atomic = atomic_path(self.path)
        self._tmp = self._atomic.__enter__()
        try:
            self._container = av.open(str(self._tmp), "w", format=CONTAINER)
            self._stream = cast(
                av.VideoStream,
                self._container.add_stream(self.settings.codec, rate=self.fps, options=self.settings.codec_options()),
            )
            ctx = self._stream.codec_context
            ctx.width, ctx.height, ctx.pix_fmt = width, height, self.settings.pix_fmt
            ctx.thread_count = self.settings.threads
            ctx.thread_type = self.settings.thread_type.upper()
            if self.settings.is_yuv:
                ctx.colorspace = _AVCOL_SPC_SMPTE170M
                ctx.color_range = ColorRange.MPEG
            ctx.open()
        except av.error.FFmpegError as err:
            self.abort()
            raise VideoError(f"cannot start encoding {self.path} with {self.settings.codec_options()}: {err}") from err
        except BaseException:
            self.abort()
            raise

    @property
    def frames(self) -> int:
        """Number of frames written so far."""
        return self._frames

    def write(self, frame: np.ndarray) -> int:
        """Encode one ``(height, width, 3)`` uint8 BGR frame; return its pts (= its 0-based index).

        The array is not kept: it may be reused by the caller as soon as this returns.
        """
        if self._closed:
            raise VideoError(f"write() after close() of {self.path}")
        if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.shape != self._shape:
            got = f"{frame.shape} {frame.dtype}" if isinstance(frame, np.ndarray) else type(frame).__name__
            raise VideoError(f"{self.path}: a frame must be a {self._shape} uint8 BGR array, got {got}")
        if frame.strides[1:] != (3, 1):
            frame = np.ascontiguousarray(frame)  # e.g. a bgra[..., :3] view
        if self._opencv:
            vframe = av.VideoFrame.from_numpy_buffer(
                cast(np.ndarray, cv2.cvtColor(frame, cv2.COLOR_BGR2YUV_I420)), format="yuv420p"
            )
        else:
            vframe = av.VideoFrame.from_numpy_buffer(frame, format="bgr24")
            if self._reformatter is not None:
                vframe = self._reformatter.reformat(
                    vframe,
                    format=self.settings.pix_fmt,
                    interpolation=CONVERSION_FLAGS,
                    dst_colorspace=Colorspace.ITU601,
                    dst_color_range=ColorRange.MPEG,
                )
        pts = self._frames
        vframe.pts = pts
        try:
            self._container.mux(self._stream.encode(vframe))
        except av.error.FFmpegError as err:
            self.abort()
            raise VideoError(f"encoding frame {pts} of {self.path} failed: {err}") from err
        except BaseException:
            self.abort()
            raise
        self._frames += 1
        return pts

    def close(self) -> VideoInfo:
        """Flush the encoder, finish the mp4 and rename it onto ``path``; return what was written.

        Closing twice returns the same :class:`VideoInfo`. A writer without frames writes nothing and raises.
        """
        if self.info is not None:
            return self.info
        if self._closed:
            raise VideoError(f"{self.path} was aborted; nothing was written")
        if self._frames == 0:
            self.abort()
            raise VideoError(f"no frames were written to {self.path}; nothing was saved")
        try:
            self._container.mux(self._stream.encode(None))
            self._container.close()
        except av.error.FFmpegError as err:
            self.abort()
            raise VideoError(f"finishing {self.path} failed: {err}") from err
        except BaseException:
            self.abort()
            raise
        self._closed = True
        self._atomic.__exit__(None, None, None)  # rename into place
        self.info = VideoInfo(
            path=self.path,
            frames=self._frames,
            width=self.width,
            height=self.height,
            fps=self.fps,
            settings=self.settings.to_dict(),
            bytes=self.path.stat().st_size,
        )
        return self.info

    def abort(self) -> None:
        """Stop without writing: close the encoder and remove the partial file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        container = getattr(self, "_container", None)
        if container is not None:
            with contextlib.suppress(Exception):  # the file is deleted anyway
                container.close()
        cancel = VideoError("aborted")
        self._atomic.__exit__(VideoError, cancel, None)  # removes the temporary file

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is not None:
            self.abort()
        elif not self._closed:  # (an explicit close() or abort() inside the block stands)
            self.close()


def _check_size(width: int, height: int, pix_fmt: str) -> None:
    if not all(isinstance(v, (int, np.integer)) and v > 0 for v in (width, height)):
        raise VideoError(f"frame size must be positive integers, got {width!r}x{height!r}")
    if pix_fmt == "yuv420p" and (width % 2 or height % 2):
        raise VideoError(
            f"yuv420p needs an even width and height, got {width}x{height}; crop or pad the frames to an even size "
            "or use EncoderSettings.lossless_rgb()"
        )
