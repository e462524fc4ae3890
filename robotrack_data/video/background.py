"""Encoding in a worker thread, so that a producer's work (reading, decoding) overlaps the encoder.

PyAV releases the GIL while x264 encodes, so one :class:`BackgroundWriter` per video lets the caller
read and decode the next frame meanwhile. The queue is bounded (``depth`` frames), so memory stays
bounded; an error in the worker is raised again in the caller at its next call.
"""

from __future__ import annotations

import queue
import threading
from types import TracebackType

import numpy as np

from robotrack_data.video.writer import VideoInfo, VideoWriter

_STOP = object()


class BackgroundWriter:
    """Wraps a :class:`VideoWriter`; ``write`` returns the frame's pts (its index) at once."""

    def __init__(self, writer: VideoWriter, *, depth: int = 2) -> None:
        self._writer = writer
        self._queue: queue.Queue[object] = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._count = 0
        self._thread = threading.Thread(target=self._run, name=f"encode-{writer.path.name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            if self._error is None:
                try:
                    self._writer.write(item)  # type: ignore[arg-type]
                except BaseException as err:  # re-raised in the caller's thread
                    self._error = err

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error

    def write(self, frame: np.ndarray) -> int:
        """Queue ``frame`` ``(H, W, 3)`` uint8 BGR (the caller must not modify it afterwards)."""
        self._raise()
        self._queue.put(frame)
        pts = self._count
        self._count += 1
        return pts

    def _join(self) -> None:
        self._queue.put(_STOP)
        self._thread.join()

    def close(self) -> VideoInfo:
        """Wait for the queue to drain, then close the video (atomic rename); returns its info."""
        self._join()
        if self._error is not None:
            self._writer.abort()
            raise self._error
        return self._writer.close()

    def abort(self) -> None:
        """Stop and remove the partial video."""
        if self._thread.is_alive():
            self._join()
        self._writer.abort()

    def __enter__(self) -> BackgroundWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is not None:
            self.abort()
        elif self._thread.is_alive() or self._writer.info is None:
            self.close()
