"""The depth images ``rtd ingest --keep-depth`` keeps: one 16-bit PNG per stereo frame.

Each message of the bag's depth topic is decoded (:func:`robotrack_data.bags.images.decode_depth`, metres)
and stored as millimetres in a 16-bit PNG, 0 where invalid (the ``16UC1`` convention of ROS REP 118: a
``16UC1`` source is kept exactly, ``32FC1`` / ``64FC1`` metres are rounded to the millimetre, and depths
beyond 65.535 m become invalid). A background thread encodes the PNGs while the pass goes on. After the pass
each stereo frame takes the depth image nearest its stamp within the sync tolerance, as
``depth/NNNNNN.png`` (NNNNNN = ``frame_index``) with a row of ``depth.parquet``; depth images no frame took
are deleted. The image stays in its own optical frame (``frame_id``; a registered depth topic's is the left
camera's) and at its own size.
"""

from __future__ import annotations

import shutil
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from robotrack_data.bags import BagError, header_stamp_ns
from robotrack_data.bags.images import decode_depth, depth_to_mm

DEPTH_DIR = "depth"
_PENDING = 8  # PNGs queued for encoding at most (each holds its image)


def _write_png(path: Path, mm: np.ndarray) -> None:
    if not cv2.imwrite(str(path), mm, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise BagError(f"cannot write the depth image {path}")


class DepthRecorder:
    """Collects a depth topic's messages into ``folder`` during the bag pass (see the module docstring)."""

    def __init__(self, folder: Path, topic: str) -> None:
        self.folder = folder
        self.topic = topic
        self.raw = folder / "_received"
        self.raw.mkdir(parents=True)
        self.rows: dict[str, list[Any]] = {k: [] for k in ("stamp_ns", "width", "height", "encoding", "frame_id")}
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rtd-depth")
        self._pending: deque[Future] = deque()

    def __len__(self) -> int:
        return len(self.rows["stamp_ns"])

    def add(self, msg: Any, receive_ns: int) -> None:
        stamp = header_stamp_ns(msg)
        mm = depth_to_mm(decode_depth(msg))
        while len(self._pending) >= _PENDING:
            self._pending.popleft().result()
        self._pending.append(self._pool.submit(_write_png, self.raw / f"{len(self):06d}.png", mm))
        self.rows["stamp_ns"].append(stamp or receive_ns)
        self.rows["width"].append(int(msg.width))
        self.rows["height"].append(int(msg.height))
        self.rows["encoding"].append(str(msg.encoding))
        self.rows["frame_id"].append(str(msg.header.frame_id))

    def close(self) -> None:
        """Wait for the PNGs (raising a failed write) and stop the encoder thread."""
        try:
            while self._pending:
                self._pending.popleft().result()
        finally:
            self._pool.shutdown(wait=True)

    def abort(self) -> None:
        """Stop the encoder thread without waiting for what is queued (the pass failed; nothing is kept)."""
        self._pending.clear()
        self._pool.shutdown(wait=True, cancel_futures=True)

    def finish(self, frame_stamps_ns: np.ndarray, tolerance_ns: int) -> dict[str, Any]:
        """Give each frame (``frame_index`` = position in ``frame_stamps_ns``) its nearest depth image within
        ``tolerance_ns``; returns the columns of ``depth.parquet``."""
        self.close()
        stamps = np.asarray(self.rows["stamp_ns"], dtype=np.int64)
        order = np.argsort(stamps, kind="stable")
        sorted_stamps = stamps[order]
        cols: dict[str, list[Any]] = {
            k: []
            for k in (
                "frame_index",
                "stamp_ns",
                "depth_stamp_ns",
                "offset_ns",
                "width",
                "height",
                "encoding",
                "frame_id",
                "file",
            )
        }
        taken: dict[int, str] = {}  # depth image -> the file of the frame that took it
        for i, t in enumerate(np.asarray(frame_stamps_ns, dtype=np.int64) if len(stamps) else ()):
            j = int(np.searchsorted(sorted_stamps, t))
            near = [c for c in (j - 1, j) if 0 <= c < len(stamps)]
            c = min(near, key=lambda c: abs(int(sorted_stamps[c]) - int(t)))
            k = int(order[c])
            offset = int(stamps[k]) - int(t)
            if abs(offset) > tolerance_ns:
                continue
            name = f"{i:06d}.png"
            source = self.raw / f"{k:06d}.png"
            if k in taken:  # two frames closer than the tolerance share a depth image
                shutil.copyfile(self.folder / taken[k], self.folder / name)
            else:
                source.replace(self.folder / name)
                taken[k] = name
            cols["frame_index"].append(i)
            cols["stamp_ns"].append(int(t))
            cols["depth_stamp_ns"].append(int(stamps[k]))
            cols["offset_ns"].append(offset)
            for key in ("width", "height", "encoding", "frame_id"):
                cols[key].append(self.rows[key][k])
            cols["file"].append(f"{DEPTH_DIR}/{name}")
        shutil.rmtree(self.raw)
        return cols
