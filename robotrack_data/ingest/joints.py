"""Joint states: every sample as recorded, and the joint positions at each frame stamp."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robotrack_data.bags.reader import BagError, header_stamp_ns


@dataclass
class JointRecorder:
    """Collects joint-state messages, refusing changing joint names and non-finite positions."""

    topic: str
    names: tuple[str, ...] | None = None
    stamp_ns: list[int] = field(default_factory=list)
    receive_ns: list[int] = field(default_factory=list)
    position: list[np.ndarray] = field(default_factory=list)
    velocity: list[np.ndarray] = field(default_factory=list)
    effort: list[np.ndarray] = field(default_factory=list)

    def add(self, msg: Any, receive_ns: int) -> None:
        names = tuple(msg.name)
        stamp = header_stamp_ns(msg) or receive_ns
        k = len(self.stamp_ns)
        if self.names is None:
            if not names:
                raise BagError(f"{self.topic}: joint state message without joint names")
            self.names = names
        elif names != self.names:
            raise BagError(
                f"{self.topic}: joint names changed at message {k} (stamp {stamp} ns): "
                f"{list(self.names)} -> {list(names)}; split the bag or choose another `joints` topic",
                param="joints",
            )
        position = np.asarray(msg.position, dtype=np.float64)
        if position.shape != (len(names),):
            raise BagError(f"{self.topic}: message {k} has {position.size} positions for {len(names)} joints")
        if not np.all(np.isfinite(position)):
            bad = [n for n, p in zip(names, position, strict=True) if not np.isfinite(p)]
            raise BagError(f"{self.topic}: non-finite joint position at message {k} (stamp {stamp} ns) for {bad}")
        self.stamp_ns.append(stamp)
        self.receive_ns.append(int(receive_ns))
        self.position.append(position)
        self.velocity.append(np.asarray(msg.velocity, dtype=np.float64))
        self.effort.append(np.asarray(msg.effort, dtype=np.float64))

    def __len__(self) -> int:
        return len(self.stamp_ns)

    def table_columns(self) -> dict[str, Any]:
        """Columns of ``joints.parquet``."""
        n = len(self)
        return {
            "stamp_ns": np.asarray(self.stamp_ns, dtype=np.int64),
            "receive_ns": np.asarray(self.receive_ns, dtype=np.int64),
            "name": [list(self.names or ())] * n,
            "position": [p.tolist() for p in self.position],
            "velocity": [v.tolist() for v in self.velocity],
            "effort": [e.tolist() for e in self.effort],
        }


@dataclass(frozen=True)
class FrameJoints:
    """Joint positions at frame stamps: ``position`` (N, J) and the gaps to the samples used."""

    names: tuple[str, ...]
    position: np.ndarray
    gap_before_ns: list[int | None]
    gap_after_ns: list[int | None]


def joints_at(stamps_ns: np.ndarray, recorder: JointRecorder) -> FrameJoints:
    """Linear interpolation of joint positions at ``stamps_ns`` (N,); held from the nearest sample
    before the first and after the last joint sample."""
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    n = len(stamps_ns)
    if not len(recorder):
        return FrameJoints((), np.zeros((n, 0)), [None] * n, [None] * n)
    t = np.asarray(recorder.stamp_ns, dtype=np.int64)
    q = np.asarray(recorder.position)
    order = np.argsort(t, kind="stable")
    t, q = t[order], q[order]
    after = np.searchsorted(t, stamps_ns, side="left")  # first sample at or after the stamp
    position = np.empty((n, q.shape[1]))
    gap_before: list[int | None] = []
    gap_after: list[int | None] = []
    for i, (stamp, k) in enumerate(zip(stamps_ns, after, strict=True)):
        exact = k < len(t) and t[k] == stamp
        lo = k if exact else k - 1
        hi = k
        gap_before.append(int(stamp - t[lo]) if lo >= 0 else None)
        gap_after.append(int(t[hi] - stamp) if hi < len(t) else None)
        if exact or hi >= len(t):
            position[i] = q[lo]
        elif lo < 0:
            position[i] = q[hi]
        else:
            w = (stamp - t[lo]) / (t[hi] - t[lo])
            position[i] = (1 - w) * q[lo] + w * q[hi]
    return FrameJoints(recorder.names or (), position, gap_before, gap_after)
