"""Opening ROS bags with rosbags' ``AnyReader`` (ROS 2 sqlite3 and MCAP, ROS 1), with clear errors.

A ROS 2 bag is a directory with ``metadata.yaml`` (or a single ``.mcap`` file); a ROS 1 bag is a
``.bag`` file. Messages are deserialised with the ROS 2 Humble typestore unless the bag carries its
own message definitions.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robotrack_data.errors import RtdError


class BagError(RtdError):
    """A bag that cannot be read, or that lacks what a stage needs."""


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag."""

    topic: str
    msgtype: str
    count: int


def header_stamp_ns(msg: Any) -> int:
    """``msg.header.stamp`` (a message, or a tf transform) in int64 nanoseconds; 0 for an unset stamp."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def is_bag(path: Path) -> bool:
    """True for a rosbag2 directory (``metadata.yaml``), an ``.mcap`` file or a ROS 1 ``.bag`` file."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.is_file() and path.suffix in (".mcap", ".bag")


def find_bags(folder: Path) -> list[Path]:
    """The bags directly inside ``folder`` (sorted by name)."""
    return sorted(p for p in Path(folder).iterdir() if not p.name.startswith(".") and is_bag(p))


def bag_name(path: Path) -> str:
    """The bag's name: its directory name, or its file name without suffix."""
    path = Path(path)
    return path.stem if path.is_file() else path.name


def _bag_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    return sorted(p for p in path.iterdir() if p.is_file())


def bag_fingerprint(path: Path, *, samples: int = 16, sample_bytes: int = 1 << 20) -> str:
    """A content fingerprint of a bag: sha256 over every file's name and size and ``samples`` evenly
    spaced chunks of ``sample_bytes`` (the whole file when it is smaller than that). Cheap on many-GB
    bags; it changes whenever a file is added, removed, resized, or any sampled chunk changes."""
    digest = hashlib.sha256()
    for file in _bag_files(Path(path)):
        size = file.stat().st_size
        digest.update(f"{file.name}\0{size}\0".encode())
        with file.open("rb") as fh:
            if size <= samples * sample_bytes:
                digest.update(fh.read())
                continue
            for k in range(samples):
                fh.seek(k * (size - sample_bytes) // (samples - 1))
                digest.update(fh.read(sample_bytes))
    return f"sha256-sampled:{digest.hexdigest()}"


def bag_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in _bag_files(Path(path)))


@contextlib.contextmanager
def open_bag(path: str | os.PathLike[str]) -> Iterator[object]:
    """Open a bag with ``AnyReader``; errors become one-line :class:`BagError` messages."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if not is_bag(path):
        hint = " (a folder of bags? give it with --out DATASET)" if path.is_dir() else ""
        raise BagError(f"{path}: not a ROS bag (expected a rosbag2 folder with metadata.yaml, .mcap or .bag){hint}")
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except (AnyReaderError, OSError, ValueError, KeyError) as err:
        raise BagError(f"{path}: cannot read bag ({err})") from err
    try:
        yield reader
    finally:
        reader.close()


def list_topics(path: str | os.PathLike[str]) -> list[TopicInfo]:
    """Topics of a bag with their message types and counts, sorted by topic."""
    with open_bag(path) as reader:
        return topic_infos(reader.connections)  # type: ignore[attr-defined]


def topic_infos(connections: Iterable[Any]) -> list[TopicInfo]:
    """One entry per topic, sorted (a topic may have several connections, e.g. publishers with other QoS)."""
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    for c in connections:
        counts[c.topic] = counts.get(c.topic, 0) + int(c.msgcount)
        types.setdefault(c.topic, c.msgtype)
    return [TopicInfo(t, types[t], counts[t]) for t in sorted(counts)]
