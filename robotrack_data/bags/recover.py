"""Reading what is left of a truncated or damaged ROS 2 bag (``rtd ingest --recover``).

rosbags' ``AnyReader`` needs an MCAP file's summary and footer, and stops at the first damaged chunk or
sqlite3 page. :func:`open_recovered` instead reads each storage file of the bag in a first pass that keeps
everything still whole: MCAP record by record up to the last whole record, skipping a chunk that fails its
checks (:mod:`robotrack_data.bags.recover_mcap`); sqlite3 row by row, skipping rows that can no longer be
read (:mod:`robotrack_data.bags.recover_sqlite`). The reader it yields, :class:`RecoveredBag`, has the part
of ``AnyReader``'s interface that ingest uses (``connections`` with ``topic``, ``msgtype`` and
``msgcount``, ``start_time``, ``duration``, ``messages(connections)`` yielding ``(connection, timestamp,
rawdata)`` in timestamp order, ``deserialize``), and a :class:`RecoveryReport` of what was kept and dropped.

Messages are deserialised with the bag's own message definitions (the MCAP schema records, the sqlite3
``message_definitions`` table) over the ROS 2 Humble types.
"""

from __future__ import annotations

import contextlib
import heapq
import os
from collections.abc import Callable, Collection, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robotrack_data.bags.reader import BagError, is_bag, not_a_bag, storage_files

__all__ = [
    "FileRecovery",
    "FileScan",
    "RecoveredBag",
    "RecoveredConnection",
    "RecoveryReport",
    "Segment",
    "SkippedChunk",
    "open_recovered",
]

Key = tuple[str, str]  # (topic, message type)


@dataclass(frozen=True)
class RecoveredConnection:
    """One topic of a recovered bag, with the fields ingest reads from rosbags' ``Connection``."""

    id: int
    topic: str
    msgtype: str
    msgcount: int


@dataclass(frozen=True)
class SkippedChunk:
    """An MCAP chunk that failed its checks and was left out: where it is, its size, and why."""

    offset: int
    bytes: int
    reason: str


@dataclass
class FileRecovery:
    """What the first pass found in one storage file.

    ``bytes_read``: MCAP, the end of the last whole record (the file's size when it was read to its end);
    ``None`` for sqlite3, which is read by rows. ``end_reason``: why reading stopped before the file's end
    (``None``: it did not). Rows are sqlite3's: ``rows_skipped`` have an id but can no longer be read.
    """

    path: Path
    storage: str  # "mcap" | "sqlite3"
    bytes_total: int
    bytes_read: int | None = None
    end_reason: str | None = None
    chunks_read: int = 0
    chunks_skipped: list[SkippedChunk] = field(default_factory=list)
    rows_read: int = 0
    rows_skipped: int = 0
    messages: int = 0  # whole messages on known topics
    messages_unknown_channel: int = 0  # whole messages whose channel (or its schema) was lost
    messages_expected: int | None = None  # what the file's own statistics say it holds (MCAP summary)

    @property
    def complete(self) -> bool:
        return (
            self.end_reason is None
            and not self.chunks_skipped
            and not self.rows_skipped
            and not self.messages_unknown_channel
        )

    def to_meta(self, root: Path) -> dict[str, Any]:
        name = self.path.name if self.path == root else str(self.path.relative_to(root))
        return {
            "path": name,
            "storage": self.storage,
            "complete": self.complete,
            "bytes_total": self.bytes_total,
            "bytes_read": self.bytes_read,
            "end_reason": self.end_reason,
            "chunks_read": self.chunks_read if self.storage == "mcap" else None,
            "chunks_skipped": [{"offset": c.offset, "bytes": c.bytes, "reason": c.reason} for c in self.chunks_skipped],
            "rows_read": self.rows_read if self.storage == "sqlite3" else None,
            "rows_skipped": self.rows_skipped if self.storage == "sqlite3" else None,
            "messages": self.messages,
            "messages_unknown_channel": self.messages_unknown_channel,
            "messages_expected": self.messages_expected,
        }


@dataclass(frozen=True)
class Segment:
    """A run of a file's messages: none earlier than ``start_ns``; ``load()`` gives them as ``(key,
    timestamp, data)`` in timestamp order (called only when the merge reaches ``start_ns``)."""

    start_ns: int
    load: Callable[[], Iterable[tuple[Key, int, bytes]]]


@dataclass
class FileScan:
    """One storage file after the first pass: its report, its whole messages' counts and time span, its
    message definitions ``(msgtype, encoding, text)``, and its segments to read them from."""

    report: FileRecovery
    counts: dict[Key, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None  # the latest timestamp
    definitions: list[tuple[str, str, str]] = field(default_factory=list)
    segments: list[Segment] = field(default_factory=list)
    close: Callable[[], None] = lambda: None

    def add(self, key: Key, n: int, earliest_ns: int, latest_ns: int) -> None:
        """Count ``n`` whole messages on ``key`` with timestamps in ``[earliest_ns, latest_ns]``."""
        self.counts[key] = self.counts.get(key, 0) + n
        self.report.messages += n
        self.start_ns = earliest_ns if self.start_ns is None else min(self.start_ns, earliest_ns)
        self.end_ns = latest_ns if self.end_ns is None else max(self.end_ns, latest_ns)


@dataclass
class RecoveryReport:
    """What recovery kept and dropped, bag-wide and per storage file (``meta.json``'s ``recovery``)."""

    bag: Path
    files: list[FileRecovery]
    messages_expected: int | None = None  # metadata.yaml's count, else the files' own statistics
    messages_undecodable: int = 0  # whole messages that did not deserialise (set by the reader's user)

    @property
    def messages_recovered(self) -> int:
        return sum(f.messages for f in self.files)

    @property
    def complete(self) -> bool:
        return all(f.complete for f in self.files) and not self.messages_undecodable

    @property
    def reason(self) -> str | None:
        """The first thing that was wrong, in one line (``None`` for a bag read whole)."""
        for f in self.files:
            for problem in (f.end_reason, *(c.reason for c in f.chunks_skipped)):
                if problem:
                    return f"{f.path.name}: {problem}"
            if f.rows_skipped:
                return f"{f.path.name}: {_count(f.rows_skipped, 'row')} could not be read"
            if f.messages_unknown_channel:
                lost = _count(f.messages_unknown_channel, "message")
                return f"{f.path.name}: {lost} on channels whose records were lost"
        if self.messages_undecodable:
            return f"{_count(self.messages_undecodable, 'message')} did not deserialise"
        return None

    def summary(self) -> str:
        """One line for the user: how much was recovered and the first problem."""
        expected = f" of {self.messages_expected}" if self.messages_expected is not None else ""
        parts = []
        mcap = [f for f in self.files if f.bytes_read is not None]
        if mcap:
            parts.append(f"{sum(f.bytes_read or 0 for f in mcap)} of {sum(f.bytes_total for f in mcap)} bytes read")
            parts.append(_count(sum(len(f.chunks_skipped) for f in mcap), "damaged chunk") + " skipped")
        if any(f.storage == "sqlite3" for f in self.files):
            parts.append(_count(sum(f.rows_skipped for f in self.files), "unreadable row") + " skipped")
        if self.messages_undecodable:
            parts.append(_count(self.messages_undecodable, "undecodable message") + " dropped")
        reason = self.reason
        return f"recovered {self.messages_recovered}{expected} messages ({', '.join(parts)})" + (
            f": {reason}" if reason else ""
        )

    def to_meta(self) -> dict[str, Any]:
        mcap = [f for f in self.files if f.bytes_read is not None]
        sqlite = [f for f in self.files if f.storage == "sqlite3"]
        return {
            "complete": self.complete,
            "reason": self.reason,
            "messages_recovered": self.messages_recovered,
            "messages_expected": self.messages_expected,
            "messages_unknown_channel": sum(f.messages_unknown_channel for f in self.files),
            "messages_undecodable": self.messages_undecodable,
            "bytes_total": sum(f.bytes_total for f in self.files),
            "bytes_read": sum(f.bytes_read or 0 for f in mcap) if mcap else None,
            "chunks_read": sum(f.chunks_read for f in mcap) if mcap else None,
            "chunks_skipped": sum(len(f.chunks_skipped) for f in mcap) if mcap else None,
            "rows_read": sum(f.rows_read for f in sqlite) if sqlite else None,
            "rows_skipped": sum(f.rows_skipped for f in sqlite) if sqlite else None,
            "files": [f.to_meta(self.bag) for f in self.files],
        }


def _count(n: int, thing: str) -> str:
    return f"{n} {thing}{'' if n == 1 else 's'}"


def _typestore(definitions: Iterable[tuple[str, str, str]]) -> Any:
    """The ROS 2 Humble types, with the bag's own definitions over them (those that parse)."""
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    types = dict(get_typestore(Stores.ROS2_HUMBLE).fielddefs)
    separator = "=" * 80 + "\n"
    for msgtype, encoding, text in definitions:
        with contextlib.suppress(Exception):  # a definition that does not parse: Humble's stands
            if encoding == "ros2msg":
                types.update(get_types_from_msg(text, msgtype))
            elif encoding in ("ros2idl", "omgidl"):
                parts = text.split(separator)[1:] if text.startswith(f"{separator}IDL: ") else [text]
                for part in parts:
                    types.update(get_types_from_idl(part.split("\n", 1)[1] if part.startswith("IDL: ") else part))
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    return store


class RecoveredBag:
    """The whole messages of a damaged bag, read like rosbags' ``AnyReader`` (see the module docstring)."""

    def __init__(self, path: Path, scans: list[FileScan], messages_expected: int | None) -> None:
        self.path = path
        self._scans = scans
        counts: dict[Key, int] = {}
        for scan in scans:
            for key, n in scan.counts.items():
                counts[key] = counts.get(key, 0) + n
        self.connections = [
            RecoveredConnection(i + 1, topic, msgtype, n)
            for i, ((topic, msgtype), n) in enumerate(sorted(counts.items()))
        ]
        starts = [s.start_ns for s in scans if s.start_ns is not None]
        ends = [s.end_ns for s in scans if s.end_ns is not None]
        self.start_time = min(starts) if starts else 0
        self.end_time = max(ends) + 1 if ends else 0
        self.message_count = sum(counts.values())
        expected = [s.report.messages_expected for s in scans]
        if messages_expected is None and expected and None not in expected:
            messages_expected = sum(e or 0 for e in expected)
        self.report = RecoveryReport(path, [s.report for s in scans], messages_expected)
        self.typestore = _typestore(d for s in scans for d in s.definitions)

    @property
    def duration(self) -> int:
        """Nanoseconds from the earliest whole message to just after the latest (as ``AnyReader``)."""
        return self.end_time - self.start_time

    def messages(
        self, connections: Collection[RecoveredConnection] = ()
    ) -> Iterator[tuple[RecoveredConnection, int, bytes]]:
        """``(connection, timestamp, rawdata)`` of the whole messages on ``connections`` (all if empty), in
        timestamp order across chunks and files; a segment is read only when the merge reaches it."""
        by_key = {(c.topic, c.msgtype): c for c in (connections or self.connections)}
        segments = [seg for scan in self._scans for seg in scan.segments]

        def source(order: int, segment: Segment) -> Iterator[tuple[int, int, Key | None, bytes]]:
            yield segment.start_ns, order, None, b""  # a marker: the segment is loaded only after it
            for key, stamp, data in segment.load():
                if key in by_key:
                    yield stamp, order, key, data

        merged = heapq.merge(*(source(k, s) for k, s in enumerate(segments)), key=lambda m: (m[0], m[1]))
        for stamp, _, key, data in merged:
            if key is not None:
                yield by_key[key], stamp, data

    def deserialize(self, rawdata: bytes, msgtype: str) -> Any:
        return self.typestore.deserialize_cdr(rawdata, msgtype)

    def close(self) -> None:
        for scan in self._scans:
            scan.close()


def _expected_messages(path: Path) -> int | None:
    """metadata.yaml's message count of a rosbag2 folder (``None`` without one, or if it does not parse)."""
    if not path.is_dir():
        return None
    with contextlib.suppress(Exception):
        import yaml

        return int(yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["message_count"])
    return None


@contextlib.contextmanager
def open_recovered(path: str | os.PathLike[str]) -> Iterator[RecoveredBag]:
    """Read the whole messages of the ROS 2 bag ``path`` (a rosbag2 folder of MCAP or sqlite3 files, or an
    ``.mcap`` file), however truncated or damaged; see the module docstring."""
    from robotrack_data.bags.recover_mcap import scan_mcap
    from robotrack_data.bags.recover_sqlite import scan_sqlite

    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if not is_bag(path):
        raise not_a_bag(path)
    files = storage_files(path)
    if not files:
        raise BagError(f"{path}: recovery reads ROS 2 bags (MCAP or sqlite3), not ROS 1 bags")
    scans: list[FileScan] = []
    try:
        for file in files:
            scans.append(scan_mcap(file) if file.suffix == ".mcap" else scan_sqlite(file))
        bag = RecoveredBag(path, scans, _expected_messages(path))
        if not bag.connections:
            raise BagError(f"{path}: nothing can be recovered ({bag.report.reason or 'no messages'})")
        yield bag
    finally:
        for scan in scans:
            scan.close()
