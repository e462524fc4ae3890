"""Stereo pairing by header stamp.

Left and right images are paired when their header stamps differ by at most the tolerance.
Images arrive per topic in (roughly) stamp order; the pairer keeps the unpaired heads of both streams
and decides as soon as it can: if the heads match they pair; otherwise the older head can no longer
find a partner (every later image of the other stream is newer still) and is counted as unmatched.
Nothing is ever shifted to another frame's time.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any, Literal

Side = Literal["left", "right"]


@dataclass(frozen=True)
class PendingImage:
    """An image message waiting for its partner (``msg`` is the deserialised message)."""

    stamp_ns: int
    receive_ns: int
    message_index: int
    msg: Any


class StereoPairer:
    """Pairs left and right images whose stamps agree within ``tolerance_ns``."""

    def __init__(self, tolerance_ns: int, *, max_pending: int = 64) -> None:
        self.tolerance_ns = int(tolerance_ns)
        self.max_pending = max_pending
        self._queues: dict[Side, deque[PendingImage]] = {"left": deque(), "right": deque()}
        self.unmatched: dict[Side, int] = {"left": 0, "right": 0}
        self.out_of_order: dict[Side, int] = {"left": 0, "right": 0}
        self._last: dict[Side, int | None] = {"left": None, "right": None}

    def push(self, side: Side, image: PendingImage) -> list[tuple[PendingImage, PendingImage]]:
        """Add an image; returns the pairs that became complete (in stamp order)."""
        last = self._last[side]
        if last is not None and image.stamp_ns <= last:
            # a stamp that goes backwards (or repeats) cannot be paired reliably
            self.out_of_order[side] += 1
            self.unmatched[side] += 1
            return []
        self._last[side] = image.stamp_ns
        queue = self._queues[side]
        queue.append(image)
        if len(queue) > self.max_pending:  # the other camera has stopped: these can never pair
            queue.popleft()
            self.unmatched[side] += 1
        return self._drain()

    def _drain(self) -> list[tuple[PendingImage, PendingImage]]:
        left, right = self._queues["left"], self._queues["right"]
        pairs = []
        while left and right:
            dt = right[0].stamp_ns - left[0].stamp_ns
            if abs(dt) <= self.tolerance_ns:
                pairs.append((left.popleft(), right.popleft()))
            elif dt > 0:
                left.popleft()
                self.unmatched["left"] += 1
            else:
                right.popleft()
                self.unmatched["right"] += 1
        return pairs

    def finish(self) -> None:
        """End of the bag: whatever is still waiting is unmatched."""
        for side in ("left", "right"):
            self.unmatched[side] += len(self._queues[side])
            self._queues[side].clear()


class Decimator:
    """Keeps every ``every``-th pair, and/or at most ``fps`` pairs per second (by stamp)."""

    def __init__(self, every: int = 1, fps: float | None = None) -> None:
        self.every = max(1, int(every))
        self.period_ns = None if fps is None else round(1e9 / fps)
        self._seen = 0
        self._next_ns: int | None = None
        self.dropped = 0

    def keep(self, stamp_ns: int) -> bool:
        index = self._seen
        self._seen += 1
        if index % self.every:
            self.dropped += 1
            return False
        if self.period_ns is not None:
            # keep the frame closest to each tick of a steady clock at rate F (10 % slack for jitter)
            slack = self.period_ns // 10
            if self._next_ns is not None and stamp_ns < self._next_ns - slack:
                self.dropped += 1
                return False
            if self._next_ns is None or stamp_ns > self._next_ns + self.period_ns:
                self._next_ns = stamp_ns + self.period_ns
            else:
                self._next_ns += self.period_ns
        return True
